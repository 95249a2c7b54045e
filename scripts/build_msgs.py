#!/usr/bin/env python3
"""Build ROS 2 message packages with colcon from the ``ros-jazzy-*`` PyPI wheels (no ROS install).

    python scripts/build_msgs.py [--out build/msgs] [px4_msgs] [uav_prognosis_msgs] [composition_interfaces]

* ``px4_msgs``: PX4's message definitions (``../shared/data/px4/px4_msgs/msg/*.msg``, BSD-3;
  ``$PX4_MSGS_DIR`` overrides) come without a build description, so a minimal
  ``package.xml``/``CMakeLists.txt`` is written next to a copy of them.
* ``uav_prognosis_msgs``: this repository's interface package (``uav_prognosis_msgs/``).
* ``composition_interfaces``: the services ``launch_ros`` imports (``ros2 launch``), from
  ``../shared/vendor/ros2-jazzy/`` (``$ROS2_VENDOR_DIR``).

The sources are copied into ``OUT/src`` (the shared data is read-only), built with
``colcon build --merge-install`` into ``OUT/install``, and the build is reused while the
sources are unchanged (a content hash in ``OUT/.stamp-NAME``).  The wheels' exported CMake
targets name the include folder of the machine that built them; the CMake file passed as
``CMAKE_PROJECT_INCLUDE`` drops the folders that do not exist before generation (see
``../shared/notes/ros2-cli-and-launch-from-source.md``).

:func:`env_for` gives the environment a process needs to import the built packages.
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
DEFAULT_OUT = ROOT / "build" / "msgs"

CMAKE_FIX = r"""# Drop include folders that do not exist from every imported target before generation:
# the ros-jazzy wheels export the include folder of the machine that built them.
function(_uavp_drop_missing_includes)
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_t IN LISTS _targets)
    get_target_property(_inc ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(_inc)
      set(_keep "")
      foreach(_d IN LISTS _inc)
        if(_d MATCHES "^\\$<" OR EXISTS "${_d}")
          list(APPEND _keep "${_d}")
        endif()
      endforeach()
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_keep}")
    endif()
  endforeach()
endfunction()
cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _uavp_drop_missing_includes)
"""

PX4_PACKAGE_XML = """<?xml version="1.0"?>
<package format="3">
  <name>px4_msgs</name>
  <version>0.0.0</version>
  <description>PX4 uORB messages for ROS 2 (BatteryStatus only, built by uav_prognosis' scripts/build_msgs.py)</description>
  <maintainer email="uav-prognosis@example.com">uav_prognosis developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
"""

PX4_CMAKE = """cmake_minimum_required(VERSION 3.8)
project(px4_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
file(GLOB _msgs RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/msg/*.msg")
rosidl_generate_interfaces(${PROJECT_NAME} ${_msgs})
ament_export_dependencies(rosidl_default_runtime)
ament_package()
"""


def px4_source() -> pathlib.Path:
    env = os.environ.get("PX4_MSGS_DIR")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "data" / "px4" / "px4_msgs"


def vendor_source(name: str) -> pathlib.Path:
    env = os.environ.get("ROS2_VENDOR_DIR")
    return (pathlib.Path(env) if env else ROOT.parent / "shared" / "vendor" / "ros2-jazzy") / name


SOURCES = {"px4_msgs": px4_source, "uav_prognosis_msgs": lambda: ROOT / "uav_prognosis_msgs",
           # launch_ros imports its services (ros2 launch); from ../shared/vendor/ros2-jazzy
           "composition_interfaces": lambda: vendor_source("composition_interfaces")}
ALL = tuple(SOURCES)


def missing_tools() -> list[str]:
    """What the build needs and this machine lacks (empty: the build can run)."""
    bindir = pathlib.Path(sys.executable).parent
    out = [t for t in ("cmake", "make", "c++", "cc") if shutil.which(t) is None]
    if not (bindir / "colcon").exists() and shutil.which("colcon") is None:
        out.append("colcon")
    share = pathlib.Path(sys.prefix) / "share"
    for pkg in ("ament_cmake", "rosidl_default_generators", "rosidl_generator_py"):
        if not (share / pkg).is_dir():
            out.append(f"ros-jazzy-{pkg.replace('_', '-')} (pip)")
    return out


def _tree_hash(paths: list[pathlib.Path]) -> str:
    h = hashlib.sha256(CMAKE_FIX.encode() + PX4_CMAKE.encode() + PX4_PACKAGE_XML.encode())
    for base in paths:
        for p in sorted(base.rglob("*")):
            if p.is_file() and "__pycache__" not in p.parts:
                h.update(str(p.relative_to(base)).encode())
                h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _stage(name: str, src: pathlib.Path, dst: pathlib.Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    if name == "px4_msgs":
        dst.mkdir(parents=True)
        shutil.copytree(src / "msg", dst / "msg")
        if (src / "LICENSE").exists():
            shutil.copy2(src / "LICENSE", dst / "LICENSE")
        (dst / "package.xml").write_text(PX4_PACKAGE_XML)
        (dst / "CMakeLists.txt").write_text(PX4_CMAKE)
    else:
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "build", "install", "log"))
    for p in dst.rglob("*"):  # copies of read-only shared data stay writable for the next rebuild
        p.chmod(p.stat().st_mode | 0o200)


def build(names=("px4_msgs",), out: pathlib.Path = DEFAULT_OUT, quiet: bool = True) -> pathlib.Path:
    """Build (or reuse) the named message packages; returns the merged install prefix."""
    import fcntl
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as lock:  # two test sessions at once build one after the other
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _build_locked(names, out, quiet)


def _build_locked(names, out: pathlib.Path, quiet: bool) -> pathlib.Path:
    srcs = {n: SOURCES[n]() for n in names}
    for n, s in srcs.items():
        if not s.is_dir():
            raise FileNotFoundError(f"{n}: sources not found at {s}")
    key = _tree_hash(list(srcs.values()))
    stamp = out / f".stamp-{'+'.join(sorted(names))}"
    install = out / "install"
    if stamp.exists() and stamp.read_text() == key and all((install / "share" / n).is_dir() for n in names):
        return install
    missing = missing_tools()
    if missing:
        raise RuntimeError("cannot build message packages, missing: " + ", ".join(missing))
    out.mkdir(parents=True, exist_ok=True)
    for n, s in srcs.items():
        _stage(n, s, out / "src" / n)
    fix = out / "drop_missing_includes.cmake"
    fix.write_text(CMAKE_FIX)
    bindir = pathlib.Path(sys.executable).parent
    colcon = str(bindir / "colcon") if (bindir / "colcon").exists() else "colcon"
    env = dict(os.environ, PATH=f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}",
               AMENT_PREFIX_PATH=os.pathsep.join(filter(None, [sys.prefix, os.environ.get("AMENT_PREFIX_PATH")])),
               CMAKE_PREFIX_PATH=os.pathsep.join(filter(None, [sys.prefix, os.environ.get("CMAKE_PREFIX_PATH")])))
    cmd = [colcon, "build", "--merge-install", "--base-paths", "src", "--packages-select", *names,
           "--cmake-args", f"-DCMAKE_PROJECT_INCLUDE={fix}", f"-DPython3_EXECUTABLE={sys.executable}",
           "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release"]
    r = subprocess.run(cmd, cwd=out, env=env, capture_output=quiet, text=True, timeout=900)
    if r.returncode != 0:
        tail = ((r.stdout or "") + (r.stderr or ""))[-4000:] if quiet else ""
        raise RuntimeError(f"colcon build of {', '.join(names)} failed (exit {r.returncode}):\n{tail}")
    stamp.write_text(key)
    return install


def env_for(install: pathlib.Path, base: dict | None = None) -> dict:
    """Environment in which ``import px4_msgs`` (and the other built packages) works."""
    env = dict(os.environ if base is None else base)
    install = pathlib.Path(install)
    site = next(iter(sorted((install / "lib").glob("python3*/site-packages"))), None)

    def pre(k, v):
        env[k] = os.pathsep.join(filter(None, [str(v), env.get(k, "")]))

    pre("AMENT_PREFIX_PATH", install)
    pre("LD_LIBRARY_PATH", install / "lib")
    if site is not None:
        pre("PYTHONPATH", site)
    if sys.prefix not in env["AMENT_PREFIX_PATH"].split(os.pathsep):
        env["AMENT_PREFIX_PATH"] += os.pathsep + sys.prefix
    return env


def load_in_process(install: pathlib.Path) -> None:
    """Make the built packages importable in this (already running) interpreter.

    ``PYTHONPATH``/``LD_LIBRARY_PATH`` are read at start-up only, so the site folder goes on
    ``sys.path``, the libraries are loaded with ``RTLD_GLOBAL`` (the Python extensions link to
    them) and ``LD_LIBRARY_PATH`` is extended for the type support rcpputils looks up by name.
    """
    import ctypes
    install = pathlib.Path(install)
    site = next(iter(sorted((install / "lib").glob("python3*/site-packages"))))
    if str(site) not in sys.path:
        sys.path.insert(0, str(site))
    import importlib
    for name in [n for n in sys.modules if n.split(".")[0] in SOURCES]:
        if getattr(sys.modules[name], "__file__", None) is None:  # a source folder seen as a namespace package
            del sys.modules[name]
    importlib.invalidate_caches()
    lib = str(install / "lib")
    if lib not in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep):
        os.environ["LD_LIBRARY_PATH"] = os.pathsep.join(filter(None, [lib, os.environ.get("LD_LIBRARY_PATH")]))
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(install), os.environ.get("AMENT_PREFIX_PATH")]))
    pending = sorted((install / "lib").glob("*.so"))
    for _ in range(len(pending)):  # dependency order is not known: retry what failed
        failed = []
        for so in pending:
            try:
                ctypes.CDLL(str(so), mode=ctypes.RTLD_GLOBAL)
            except OSError:
                failed.append(so)
        if not failed:
            break
        pending = failed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=["px4_msgs"], choices=sorted(SOURCES))
    ap.add_argument("--out", type=pathlib.Path, default=DEFAULT_OUT)
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    try:
        install = build(tuple(a.names), a.out, quiet=not a.verbose)
    except (RuntimeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(install)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
