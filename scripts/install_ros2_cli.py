#!/usr/bin/env python3
"""Install the ROS 2 Jazzy command line (``ros2 launch/run/topic/node/param/pkg``) and ``launch``/``launch_ros``
into this Python environment from the sources in ``../shared/vendor/ros2-jazzy/`` (``$ROS2_VENDOR_DIR``).

    python scripts/install_ros2_cli.py [--build-dir build/ros2cli]

They are pure-Python packages but not on PyPI: each folder is copied to ``BUILD_DIR/src`` (the
shared folder is read-only) and installed with ``pip install --no-deps --no-build-isolation``,
so nothing of them lands in this repository.  Their PyPI dependencies are the ``cli`` extra of
setup.py.  ``composition_interfaces`` (a message package ``launch_ros`` imports) is built by
``scripts/build_msgs.py``.  Does nothing when the installed copies are already these sources.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import pathlib
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("launch", "launch_xml", "launch_yaml", "launch_ros", "ros2launch", "ros2cli", "ros2run", "ros2pkg",
            "ros2topic", "ros2node", "ros2param", "rosidl_runtime_py")


def vendor_dir() -> pathlib.Path:
    env = os.environ.get("ROS2_VENDOR_DIR")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "vendor" / "ros2-jazzy"


def _hash(src: pathlib.Path) -> str:
    h = hashlib.sha256()
    for p in sorted(src.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(src)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def install(build_dir: pathlib.Path, quiet: bool = True) -> list[str]:
    """Install what is missing or changed; returns the packages installed now."""
    src_root = vendor_dir()
    if not src_root.is_dir():
        raise FileNotFoundError(f"ROS 2 sources not found at {src_root} (set ROS2_VENDOR_DIR)")
    stamp_dir = pathlib.Path(sys.prefix) / "share" / "uav_prognosis_vendor"
    stamp_dir.mkdir(parents=True, exist_ok=True)
    done = []
    for name in PACKAGES:
        src = src_root / name
        key = _hash(src)
        stamp = stamp_dir / name
        if stamp.exists() and stamp.read_text() == key:
            continue
        dst = build_dir / "src" / name
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "test"))
        for p in dst.rglob("*"):
            p.chmod(p.stat().st_mode | 0o200)
        r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--disable-pip-version-check", "--no-deps",
                            "--no-build-isolation", str(dst)], capture_output=quiet, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"pip install of {name} failed:\n{(r.stdout or '')[-2000:]}{(r.stderr or '')[-2000:]}")
        stamp.write_text(key)
        done.append(name)
    return done


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", type=pathlib.Path, default=ROOT / "build" / "ros2cli")
    a = ap.parse_args(argv)
    try:
        done = install(a.build_dir)
    except (RuntimeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"installed {', '.join(done)}" if done else "ROS 2 command line already installed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
