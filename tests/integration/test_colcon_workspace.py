"""`colcon build` in ros_ws/ builds flora_msgs and installs the flora_ros package, as on a robot PC.

Here the ROS underlay is this venv (the Jazzy wheels, prepared by `make setup`) instead of
/opt/ros/jazzy; the workspace, its package manifests and colcon are the same.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_colcon_builds_the_workspace(tmp_path: Path, ros_env: dict) -> None:
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent))
    assert colcon, "colcon is a dev dependency; run make setup"
    # The workspace's symlinks point at the repo's packages: copy both, keeping the links.
    for name in ("flora", "flora_nodes", "flora_msgs_py", "launch_scripts", "ros_ws"):
        shutil.copytree(REPO / name, tmp_path / name, symlinks=True,
                        ignore=shutil.ignore_patterns("__pycache__", "build", "install", "log"))
    bin_dir = Path(sys.executable).parent
    env = dict(ros_env, AMENT_PREFIX_PATH=sys.prefix, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    result = subprocess.run(
        [colcon, "build", "--event-handlers", "console_direct-",
         "--cmake-args", "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}"],
        cwd=tmp_path / "ros_ws", env=env, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    install = tmp_path / "ros_ws" / "install"
    assert (install / "flora_msgs" / "share" / "flora_msgs" / "msg" / "FlowState.msg").is_file()
    assert (install / "flora_ros" / "lib" / "flora_ros" / "flora").is_file()  # `ros2 run flora_ros flora`
    site = next((install / "flora_ros" / "lib").glob("python3*/site-packages"))
    assert (site / "flora" / "__init__.py").is_file() and (site / "flora_msgs_py" / "convert.py").is_file()
    # The built messages import from the workspace install.
    probe = subprocess.run(
        [sys.executable, "-c", "import flora_msgs.msg as m, flora_msgs; m.FlowState(); print(flora_msgs.__file__)"],
        env=dict(env, PYTHONPATH=str(next((install / "flora_msgs" / "lib").glob("python3*/site-packages")))),
        capture_output=True, text=True, timeout=60,
    )
    assert probe.returncode == 0, probe.stderr
    assert str(install) in probe.stdout
