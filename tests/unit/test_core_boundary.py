"""The core library never imports rclpy: every ``flora`` module imports in a process without it."""

from __future__ import annotations

import subprocess
import sys

PROBE = """
import importlib, pkgutil, sys
import flora
failed = []
for info in pkgutil.walk_packages(flora.__path__, "flora."):
    try:
        importlib.import_module(info.name)
    except Exception as exc:
        failed.append(f"{info.name}: {type(exc).__name__}: {exc}")
leaked = sorted(m for m in sys.modules if m == "rclpy" or m.startswith("rclpy.") or m.startswith("flora_nodes"))
print("FAILED", failed)
print("LEAKED", leaked)
sys.exit(1 if failed or leaked else 0)
"""


def test_every_core_module_imports_without_rclpy() -> None:
    result = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
