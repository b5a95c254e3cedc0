"""Robot configs: the shipped ones load, bad ones name the problem, and they set the graph's parameters."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from flora.robot.config import RobotConfig, RobotConfigError
from launch_scripts.launcher import Graph, GraphError

ROOT = Path(__file__).resolve().parents[3]
ROBOTS = sorted((ROOT / "config" / "robots").glob("*.yaml"))
GRAPH = ROOT / "launch_scripts" / "graphs" / "robot_realtime.yaml"


@pytest.mark.parametrize("path", ROBOTS, ids=[p.stem for p in ROBOTS])
def test_shipped_configs_load_and_build_the_realtime_graph(path: Path) -> None:
    config = RobotConfig.load(path)
    assert config.clock_mode == "realtime" and config.name == path.stem
    graph = Graph.load(GRAPH, robot=path)
    bridge = next(n for n in graph.nodes if n.name == "franka_bridge")
    assert bridge.parameters["profile"] == config.profile
    assert bridge.parameters["limits.workspace_high"] == [float(v) for v in config.limits.workspace_high]
    learner = next(n for n in graph.nodes if n.name == "learner")
    assert learner.parameters["reset_mode"] == config.reset.mode and learner.parameters["clock_mode"] == "realtime"
    assert learner.parameters["proprio_slop_s"] == config.driver.pose_stamp_tolerance_s
    success = next(n for n in graph.nodes if n.name == "success")
    assert success.parameters["source"] == config.success.source


def test_sim_stand_in_adds_the_sim_and_overrides_win() -> None:
    path = ROOT / "config" / "robots" / "sim_realtime.yaml"
    graph = Graph.load(GRAPH, {"franka_bridge": {"limits.watchdog_timeout_s": 0.3}}, robot=path)
    names = [n.name for n in graph.nodes]
    assert "sim_franka" in names
    sim = next(n for n in graph.nodes if n.name == "sim_franka")
    assert sim.parameters["publish_success"] is False and sim.parameters["clock_mode"] == "realtime"
    bridge = next(n for n in graph.nodes if n.name == "franka_bridge")
    assert bridge.parameters["limits.watchdog_timeout_s"] == 0.3  # --set beats the robot config (0.5)
    learner = next(n for n in graph.nodes if n.name == "learner")
    assert learner.parameters["proprio_slop_s"] == 0.0  # the sim stamps poses with the frame's stamp
    real = Graph.load(GRAPH, robot=ROOT / "config" / "robots" / "fr3_realsense_d435.yaml")
    assert next(n for n in real.nodes if n.name == "learner").parameters["proprio_slop_s"] > 0  # a real arm's stamps


def test_parameters_are_typed_as_the_nodes_declare_them(tmp_path: Path) -> None:
    raw = yaml.safe_load((ROOT / "config" / "robots" / "sim_realtime.yaml").read_text())
    raw["limits"].update(workspace_low=[0, -1, 0], table_height=0, watchdog_timeout_s=1)  # YAML ints
    raw["reward"] = {"artifact": "reward.yaml", "roi_spec": "task.roi.yaml"}
    params = RobotConfig.from_dict(raw).node_parameters()
    bridge = params["franka_bridge"]
    assert bridge["limits.workspace_low"] == [0.0, -1.0, 0.0] and all(
        isinstance(v, float) for v in bridge["limits.workspace_low"])
    assert isinstance(bridge["limits.table_height"], float) and isinstance(bridge["limits.watchdog_timeout_s"], float)
    assert params["potential"]["artifact"] == params["reward"]["artifact"] == "reward.yaml"
    assert params["tracker"]["roi_spec"] == "task.roi.yaml"
    assert params["reward"]["confirm_success"] is False
    raw["reward"]["confirm_success"] = True
    assert RobotConfig.from_dict(raw).node_parameters()["reward"]["confirm_success"] is True


@pytest.mark.parametrize(("change", "problem"), [
    ({"speed": 3}, "unknown keys ['speed']"),
    ({"limits": {"workspace_low": [0.8, 0.0, 0.0]}}, "limits: workspace_low"),
    ({"limits": {"max_step_transl": 0.01}}, "limits: unknown keys"),
    ({"limits": {"table_height": 0.5}}, "below the table"),
    ({"home": {"position": [2.0, 0.0, 0.3]}}, "home.position"),
    ({"profile": "ur5"}, "profile must be one of"),
    ({"gripper": "franka_action"}, "sim profile"),
    ({"camera": {"intrinsics": "guess"}}, "calibrate in the camera driver"),
    ({"success": {"source": "potential_dwell"}}, "needs the reward artifact"),
    ({"reset": {"mode": "magic"}}, "reset: mode"),
    ({"reward": {"confirm_success": "yes"}}, "reward.confirm_success must be true or false"),
    ({"extra_nodes": [{"module": "x"}]}, "extra_nodes"),
])
def test_bad_configs_name_the_file_section_and_problem(change: dict, problem: str) -> None:
    raw = yaml.safe_load((ROOT / "config" / "robots" / "sim_realtime.yaml").read_text())
    for key, value in change.items():
        raw[key] = {**raw[key], **value} if isinstance(value, dict) and isinstance(raw.get(key), dict) else value
    with pytest.raises(RobotConfigError, match=r"robot\.yaml") as err:
        RobotConfig.from_dict(raw, "robot.yaml")
    assert problem in str(err.value)


def test_a_broken_robot_config_is_a_graph_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nlimits: {max_step_translation: -1}\n")
    with pytest.raises(GraphError, match="max_step_translation"):
        Graph.load(GRAPH, robot=bad)
