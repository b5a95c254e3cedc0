"""Build the ``flora_msgs`` interface package into the running virtual environment.

No system ROS is needed: the ROS 2 Jazzy wheels on PyPI ship ament_cmake and the rosidl
generators. Their exported CMake files hard-code the include paths of the machine that built
the wheels, so those are rewritten to this interpreter's before configuring (see NOTES.md).

Run as ``python -m flora_msgs_py.build``. A second run with unchanged sources returns at once.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE_SOURCE = REPO_ROOT / "ros_ws" / "src" / "flora_msgs"
WHEEL_BUILDER_PYTHON_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
WHEEL_BUILDER_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"
STAMP_NAME = ".flora_msgs_source_hash"


def source_hash(source: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(source.rglob("*")):
        if path.is_file():
            digest.update(str(path.relative_to(source)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def fix_wheel_cmake_paths(prefix: Path) -> int:
    """Point the wheels' exported CMake targets at this interpreter's Python and numpy headers."""
    import numpy

    replacements = {
        WHEEL_BUILDER_NUMPY_INCLUDE: numpy.get_include(),
        WHEEL_BUILDER_PYTHON_INCLUDE: sysconfig.get_paths()["include"],
    }
    changed = 0
    for cmake_file in (prefix / "share").rglob("*.cmake"):
        text = cmake_file.read_text(errors="surrogateescape")
        if "/opt/python/" not in text:
            continue
        new_text = text
        for old, new in replacements.items():
            new_text = new_text.replace(old, new)
        if new_text != text:
            cmake_file.write_text(new_text, errors="surrogateescape")
            changed += 1
    return changed


def is_importable(python: str) -> bool:
    probe = "import flora_msgs.msg, flora_msgs.srv; flora_msgs.msg.FlowState()"
    return subprocess.run([python, "-c", probe], capture_output=True).returncode == 0


def build(prefix: Path, build_dir: Path, force: bool = False) -> None:
    python = sys.executable
    wanted = source_hash(PACKAGE_SOURCE)
    stamp = prefix / "share" / "flora_msgs" / STAMP_NAME
    if not force and stamp.exists() and stamp.read_text() == wanted and is_importable(python):
        print("flora_msgs: up to date")
        return
    for tool in ("cmake", "make", "g++"):
        if shutil.which(tool) is None:
            sys.exit(f"flora_msgs: '{tool}' not found; install cmake, make and g++ (make setup does this with apt)")
    if not (prefix / "share" / "rosidl_default_generators").exists():
        sys.exit(f"flora_msgs: rosidl generators are not installed in {prefix}; run 'make setup'")
    fixed = fix_wheel_cmake_paths(prefix)
    print(f"flora_msgs: rewrote wheel include paths in {fixed} CMake files; building into {prefix}")
    env = dict(os.environ)
    env["PATH"] = f"{prefix / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["AMENT_PREFIX_PATH"] = str(prefix)
    env["CMAKE_PREFIX_PATH"] = str(prefix)
    if build_dir.exists():
        shutil.rmtree(build_dir)
    steps = [
        [
            "cmake", "-S", str(PACKAGE_SOURCE), "-B", str(build_dir),
            f"-DCMAKE_INSTALL_PREFIX={prefix}", f"-DPython3_EXECUTABLE={python}",
            "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release",
        ],
        ["cmake", "--build", str(build_dir), "--", f"-j{os.cpu_count() or 2}"],
        ["cmake", "--install", str(build_dir)],
    ]
    log_path = build_dir.parent / "flora_msgs_build.log"
    build_dir.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("w") as log:
        for step in steps:
            result = subprocess.run(step, env=env, stdout=log, stderr=subprocess.STDOUT)
            if result.returncode != 0:
                sys.exit(f"flora_msgs: '{' '.join(step[:2])}' failed; see {log_path}")
    if not is_importable(python):
        sys.exit(f"flora_msgs: built, but 'import flora_msgs.msg' fails in {python}; see {log_path}")
    stamp.write_text(wanted)
    print("flora_msgs: built and importable")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--build-dir", type=Path, default=REPO_ROOT / "build" / "flora_msgs")
    parser.add_argument("--force", action="store_true", help="rebuild even when the sources are unchanged")
    args = parser.parse_args()
    build(Path(sys.prefix), args.build_dir, force=args.force)


if __name__ == "__main__":
    main()
