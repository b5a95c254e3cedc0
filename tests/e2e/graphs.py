"""What the end-to-end tests share: the inputs a graph needs (RoI spec, reward artifact, demos), starting
a graph file with per-test overrides, and reading the learner's episodes.csv."""

from __future__ import annotations

import csv
import dataclasses
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flora.artifact import RewardArtifact
from flora.cli import main as flora_main
from flora.potential import ParameterSpec, PotentialProgram
from launch_scripts.launcher import Graph, GraphLauncher

GRAPHS = Path(__file__).resolve().parents[2] / "launch_scripts" / "graphs"
REACH = """
def potential(o_t, o_0, theta):
    d = distance(o_t, "gripper", "handle")
    return progress(d, distance(o_0, "gripper", "handle"), theta["goal"]), 0
"""


def hand_written_artifact(path: Path) -> Path:
    """A real artifact with a simple program (learning one takes minutes; the graph is what is tested here)."""
    program = PotentialProgram("reach_handle", REACH, (ParameterSpec("goal", 0.0, 0.1, 0.02),))
    return RewardArtifact(program=program, theta={"goal": 0.02}, gamma=0.99, num_milestones=3, phi_max=1.0,
                          bonuses=0.1, roi_spec={"names": ["gripper", "handle", "box"]}).save(path)


def graph_inputs(tmp_path: Path, demos: bool = False) -> dict[str, Path]:
    """The box_open RoI spec, the hand-written artifact and (optionally) two recorded demos, made once per test."""
    spec = tmp_path / "box_open.roi.yaml"
    if not spec.exists():
        assert flora_main(["roi", "from-sim", "--task", "box_open", "--out", str(spec)]) == 0
    artifact = tmp_path / "reward.yaml"
    if not artifact.exists():
        hand_written_artifact(artifact)
    inputs = {"spec": spec, "artifact": artifact}
    if demos:
        inputs["demos"] = tmp_path / "demos"
        if not inputs["demos"].exists():
            assert flora_main(["sim", "record", "--task", "box_open", "--episodes", "2",
                               "--out", str(inputs["demos"])]) == 0
    return inputs


def realtime_overrides(tmp_path: Path, **learner: Any) -> dict[str, dict[str, Any]]:
    """Parameters of sim_realtime.yaml for a test: its inputs, a run directory, a small fast learner."""
    inputs = graph_inputs(tmp_path)
    return {
        "roi": {"roi_spec": str(inputs["spec"])},
        "tracker": {"roi_spec": str(inputs["spec"])},
        "potential": {"artifact": str(inputs["artifact"])},
        "reward": {"artifact": str(inputs["artifact"])},
        "learner": {"run_dir": str(tmp_path / "run"), "rl.learning_starts": 8, "rl.batch_size": 32,
                    "rl.hidden_dims": [64, 64], "checkpoint_every": 1000, **learner},
    }


def start_graph(graph_file: str, overrides: Mapping[str, Mapping[str, Any]], log_dir: Path,
                ros_env: dict, optional: tuple[str, ...] = ()) -> GraphLauncher:
    """Start ``launch_scripts/graphs/<graph_file>`` in the test's domain (the caller stops it).

    Nodes named in ``optional`` are not required: a test may kill them without stopping the graph."""
    graph = Graph.load(GRAPHS / graph_file, overrides)
    graph = dataclasses.replace(graph, nodes=tuple(dataclasses.replace(n, required=n.name not in optional)
                                                   for n in graph.nodes))
    launcher = GraphLauncher(graph, log_dir, domain_id=int(ros_env["ROS_DOMAIN_ID"]), echo=False)
    launcher.start()
    return launcher


def restart_node(launcher: GraphLauncher, name: str) -> subprocess.Popen:
    """Start node ``name`` of a running graph again, as the launcher started it (the caller stops it).

    Its output goes to ``<log_dir>/<name>.restarted.log``."""
    spec = next(n for n in launcher.graph.nodes if n.name == name)
    log = (launcher.log_dir / f"{name}.restarted.log").open("w")
    return subprocess.Popen(spec.command(launcher.log_dir / f"{name}.params.yaml"), env=launcher.env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


def episodes(run_dir: Path) -> list[dict]:
    """The learner's episodes.csv rows (strings, as written)."""
    with (run_dir / "episodes.csv").open() as f:
        return list(csv.DictReader(f))
