"""The graph launcher with real rclpy processes: parameters reach nodes, a dead node is named, stop is clean."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from launch_scripts.launcher import Graph, GraphError, GraphLauncher

PEERS = Path(__file__).parent / "peers"


def launcher_for(graph: dict, tmp_path: Path, ros_env: dict) -> GraphLauncher:
    env = {"PYTHONPATH": f"{PEERS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    return GraphLauncher(Graph.from_dict(graph), tmp_path / "logs", domain_id=int(ros_env["ROS_DOMAIN_ID"]),
                         echo=False, extra_env=env)


def test_dead_node_is_named_with_its_exit_code_and_the_rest_stop(tmp_path: Path, ros_env: dict) -> None:
    graph = {"nodes": [
        {"name": "steady", "module": "spinning_node"},
        {"name": "doomed", "module": "spinning_node", "parameters": {"exit_after_s": 1.0, "exit_code": 3}},
    ]}
    with launcher_for(graph, tmp_path, ros_env) as launcher:
        failure = launcher.wait(timeout_s=60)
        assert failure is not None
        assert "node 'doomed' exited with code 3" in failure and "exiting on purpose" in failure
        assert launcher.node("steady").poll() is None  # still up until stop()
    assert launcher.node("steady").returncode == 0  # SIGINT → clean shutdown
    log = (tmp_path / "logs" / "steady.log").read_text()
    assert "node steady up" in log and "stopping cleanly" in log  # remapped node name, clean stop


def test_optional_node_may_exit_without_stopping_the_graph(tmp_path: Path, ros_env: dict) -> None:
    graph = {"nodes": [
        {"name": "steady", "module": "spinning_node"},
        {"name": "oneshot", "module": "spinning_node", "required": False,
         "parameters": {"exit_after_s": 0.2, "exit_code": 0}},
    ]}
    with launcher_for(graph, tmp_path, ros_env) as launcher:
        deadline = time.monotonic() + 60
        while launcher.node("oneshot").poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert launcher.node("oneshot").returncode == 0
        assert launcher.poll() is None


@pytest.mark.parametrize(("graph", "problem"), [
    ({}, "non-empty 'nodes'"),
    ({"nodes": [{"name": "a"}]}, "needs 'name' and 'module'"),
    ({"nodes": [{"name": "a", "module": "m"}, {"name": "a", "module": "m"}]}, "two nodes are named 'a'"),
    ({"nodes": [{"name": "a", "module": "m", "params": {}}]}, "unknown keys \\['params'\\]"),
])
def test_bad_graphs_are_rejected(graph: dict, problem: str) -> None:
    with pytest.raises(GraphError, match=problem):
        Graph.from_dict(graph)


def test_overrides_must_name_graph_nodes() -> None:
    graph = Graph.from_dict({"nodes": [{"name": "a", "module": "m", "parameters": {"x": 1}}]},
                            overrides={"a": {"x": 2}})
    assert graph.nodes[0].parameters == {"x": 2}
    with pytest.raises(GraphError, match="not in the graph"):
        Graph.from_dict({"nodes": [{"name": "a", "module": "m"}]}, overrides={"b": {"x": 1}})
