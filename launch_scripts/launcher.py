"""Start, supervise and stop a FLORA node graph described in one YAML file.

PyPI has no ``ros2 launch``, so this is ours. A graph file lists the nodes::

    name: sim_lockstep
    nodes:
      - name: sim_franka                  # ROS node name, and the prefix of its log lines
        module: flora_nodes.sim_franka    # started as `python -m <module>`
        parameters: {task: box_open, clock_mode: lockstep}
        remappings: {/flora/action: /flora/action_safe}
        required: true                    # its death stops the graph (default)
        main: false                       # true: its exit with code 0 means the graph's job is done

Every node runs with loopback-only discovery and the graph's private ``ROS_DOMAIN_ID``
(:mod:`launch_scripts.environment`). Output of each node is prefixed with its name and kept in
``<log_dir>/<node>.log``. When a required node dies the launcher says which one, with its exit
code and last lines, and stops the rest; Ctrl-C or SIGTERM stops all nodes (SIGINT, then
SIGTERM, then SIGKILL after grace periods).
"""

from __future__ import annotations

import collections
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from launch_scripts.environment import claim_domain_id, release_domain_id, ros_environment
from launch_scripts.fastdds_shm import remove_stale_segments

STOP_GRACE_S = 5.0
TAIL_LINES = 20


class GraphError(ValueError):
    """A graph file that cannot be run, with the file and the problem in the message."""


@dataclass(frozen=True)
class NodeSpec:
    name: str
    module: str
    parameters: Mapping[str, Any] = field(default_factory=dict)
    remappings: Mapping[str, str] = field(default_factory=dict)
    required: bool = True
    main: bool = False  # the graph's job: when it exits with code 0 the graph is done

    def command(self, params_file: Path) -> list[str]:
        cmd = [sys.executable, "-m", self.module, "--ros-args", "-r", f"__node:={self.name}"]
        if self.parameters:
            cmd += ["--params-file", str(params_file)]
        for source, target in self.remappings.items():
            cmd += ["-r", f"{source}:={target}"]
        return cmd


@dataclass(frozen=True)
class Graph:
    name: str
    nodes: tuple[NodeSpec, ...]

    @staticmethod
    def load(path: str | Path, overrides: Mapping[str, Mapping[str, Any]] | None = None,
             robot: str | Path | None = None) -> Graph:
        """``robot``: a robot config (config/robots/*.yaml) whose parameters and extra nodes apply first."""
        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise GraphError(f"{path}: cannot read graph file: {exc}") from exc
        if robot is not None and isinstance(raw, dict):
            from flora.robot.config import RobotConfig, RobotConfigError

            try:
                raw = RobotConfig.load(robot).apply_to_graph(raw)
            except RobotConfigError as exc:
                raise GraphError(str(exc)) from exc
        return Graph.from_dict(raw, str(path), overrides)

    @staticmethod
    def from_dict(raw: Any, source: str = "<graph>", overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Graph:
        if not isinstance(raw, dict) or not isinstance(raw.get("nodes"), list) or not raw["nodes"]:
            raise GraphError(f"{source}: a graph needs a non-empty 'nodes' list")
        nodes, seen = [], set()
        overrides = dict(overrides or {})
        for i, entry in enumerate(raw["nodes"]):
            if not isinstance(entry, dict) or not entry.get("name") or not entry.get("module"):
                raise GraphError(f"{source}: node #{i} needs 'name' and 'module'")
            unknown = set(entry) - {"name", "module", "parameters", "remappings", "required", "main"}
            if unknown:
                raise GraphError(f"{source}: node {entry['name']!r} has unknown keys {sorted(unknown)}")
            if entry["name"] in seen:
                raise GraphError(f"{source}: two nodes are named {entry['name']!r}")
            seen.add(entry["name"])
            params = dict(entry.get("parameters") or {})
            params.update(overrides.pop(entry["name"], {}))
            nodes.append(NodeSpec(entry["name"], entry["module"], params, dict(entry.get("remappings") or {}),
                                  bool(entry.get("required", True)), bool(entry.get("main", False))))
        if overrides:
            raise GraphError(f"{source}: parameter overrides for nodes not in the graph: {sorted(overrides)}")
        return Graph(str(raw.get("name", Path(source).stem)), tuple(nodes))


class _RunningNode:
    def __init__(self, spec: NodeSpec, process: subprocess.Popen, log: TextIO, echo: bool) -> None:
        self.spec = spec
        self.process = process
        self.tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
        self._thread = threading.Thread(target=self._pump, args=(log, echo), daemon=True)
        self._thread.start()

    def _pump(self, log: TextIO, echo: bool) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.tail.append(line.rstrip("\n"))
            log.write(line)
            log.flush()
            if echo:
                sys.stdout.write(f"[{self.spec.name}] {line}")
                sys.stdout.flush()
        log.close()

    def join_output(self, timeout: float = 2.0) -> None:
        self._thread.join(timeout)


class GraphLauncher:
    """Runs a :class:`Graph`; use as a context manager so every node is stopped on the way out."""

    def __init__(self, graph: Graph, log_dir: str | Path, domain_id: int | None = None, echo: bool = True,
                 extra_env: Mapping[str, str] | None = None) -> None:
        self.graph = graph
        self.log_dir = Path(log_dir)
        self._claimed_domain = domain_id is None  # given back at stop()
        self.domain_id = claim_domain_id() if domain_id is None else domain_id
        self.env = ros_environment(self.domain_id)
        self.env.update(extra_env or {})
        self.echo = echo
        self.nodes: list[_RunningNode] = []
        self.failure: str | None = None
        self.finished = False  # a main node completed its job
        self.stopping = False  # nodes exiting after stop() are not failures

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for spec in self.graph.nodes:
            params_file = self.log_dir / f"{spec.name}.params.yaml"
            params_file.write_text(yaml.safe_dump({spec.name: {"ros__parameters": dict(spec.parameters)}}))
            process = subprocess.Popen(
                spec.command(params_file), env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                text=True, bufsize=1, start_new_session=True,
            )
            log = (self.log_dir / f"{spec.name}.log").open("w")
            self.nodes.append(_RunningNode(spec, process, log, self.echo))
        self._say(f"started {len(self.nodes)} nodes on ROS_DOMAIN_ID={self.domain_id} (loopback only); "
                  f"logs in {self.log_dir}")

    def poll(self) -> str | None:
        """None while every required node runs; otherwise what went wrong (also kept in ``failure``)."""
        for node in self.nodes:
            code = node.process.poll()
            if code == 0 and node.spec.main:
                self.finished = True
                continue
            if code is not None and node.spec.required and self.failure is None and not self.stopping:
                node.join_output()
                tail = "\n    ".join(node.tail) or "(no output)"
                self.failure = f"node '{node.spec.name}' exited with code {code}; its last lines:\n    {tail}"
        return self.failure

    def wait(self, timeout_s: float | None = None, poll_s: float = 0.1) -> str | None:
        """Block until a required node dies or ``timeout_s`` passes; returns :meth:`poll`'s answer."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.poll() is None and not self.finished and (deadline is None or time.monotonic() < deadline):
            time.sleep(poll_s)
        return self.failure

    def stop(self) -> None:
        self.stopping = True
        alive = [n for n in self.nodes if n.process.poll() is None]
        for sig, grace in ((signal.SIGINT, STOP_GRACE_S), (signal.SIGTERM, STOP_GRACE_S), (signal.SIGKILL, 2.0)):
            for node in alive:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(node.process.pid, sig)
            deadline = time.monotonic() + grace
            while any(n.process.poll() is None for n in alive) and time.monotonic() < deadline:
                time.sleep(0.05)
            alive = [n for n in alive if n.process.poll() is None]
            if not alive:
                break
        for node in self.nodes:
            node.join_output()
        if self._claimed_domain:
            release_domain_id(self.domain_id)
        # A node killed on the way down leaves its shared-memory segment behind (memory, until removed).
        freed = remove_stale_segments()
        if freed.count:
            self._say(f"removed {freed.count} stale Fast DDS segments ({freed.bytes / 1e6:.0f} MB) from /dev/shm")

    def node(self, name: str) -> subprocess.Popen:
        for n in self.nodes:
            if n.spec.name == name:
                return n.process
        raise KeyError(name)

    def _say(self, text: str) -> None:
        if self.echo:
            print(f"[launcher] {text}", flush=True)

    def __enter__(self) -> GraphLauncher:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run_graph(path: str | Path, log_dir: str | Path, domain_id: int | None = None,
              overrides: Mapping[str, Mapping[str, Any]] | None = None, timeout_s: float | None = None,
              robot: str | Path | None = None) -> int:
    """Run a graph file until a required node dies, ``timeout_s`` passes, Ctrl-C or SIGTERM. Exit code."""
    graph = Graph.load(path, overrides, robot)
    launcher = GraphLauncher(graph, log_dir, domain_id)
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        launcher.start()
        failure = launcher.wait(timeout_s)
    except KeyboardInterrupt:
        launcher._say("stopping (interrupted)")
        failure = None
    finally:
        launcher.stop()
        signal.signal(signal.SIGTERM, previous)
    if failure:
        print(f"[launcher] {failure}", file=sys.stderr, flush=True)
        return 1
    return 0
