"""What a ROS reviewer checks first: licence, maintainer, rosdep keys, package.xml vs setup.py."""
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: rosdep keys checked by hand against ros/rosdistro (rosdep/python.yaml, commit 662921b9 of
#: 2026-08-22): the key must exist there; pip-only packages have "-pip" keys where rosdistro has one
ROSDEP_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "matplotlib": "python3-matplotlib",
    "pyyaml": "python3-yaml", "filterpy": "python3-filterpy-pip", "rosbags": "python3-rosbags-pip",
    "pymavlink": "python3-pymavlink-pip", "mcap-ros2-support": "mcap-ros2-support",
    "pytest": "python3-pytest", "hypothesis": "python3-hypothesis",
}
#: released ROS 2 Jazzy packages (jazzy/distribution.yaml)
ROS_PACKAGES = {"rclpy", "sensor_msgs", "std_msgs", "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces",
                "rcl_interfaces", "launch", "launch_ros", "ament_index_python"}
#: pip requirements with no rosdep key at all (documented in package.xml); dask, distributed, pyarrow and
#: plotly (the fleet extra) re-checked at rosdistro 8468e88c (2026-08-22): no key in python.yaml or base.yaml
NO_ROSDEP_KEY = {"pyulog", "mcap", "dask", "distributed", "pyarrow", "plotly"}


@pytest.fixture(scope="module")
def package():
    catkin_pkg = pytest.importorskip("catkin_pkg.package")
    return catkin_pkg.parse_package(str(ROOT / "package.xml"))


def _setup_requirements() -> dict[str, list[str]]:
    import ast
    tree = ast.parse((ROOT / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords
          if k.arg in ("install_requires", "extras_require", "license", "maintainer_email")}
    return kw


def test_package_xml_is_valid_and_not_a_placeholder(package):
    package.validate()  # catkin_pkg: format, names, e-mail syntax
    (m,) = package.maintainers
    assert re.fullmatch(r"[^@\s]+@[A-Za-z0-9-]+(\.[A-Za-z0-9-]+)+", m.email)
    assert not re.search(r"example\.(invalid|com|org)|localhost|\.invalid$|\.test$", m.email), m.email
    kw = _setup_requirements()
    assert kw["maintainer_email"] == m.email and kw["license"] == package.licenses[0] == "Apache-2.0"


def test_license_file_matches_package_xml(package):
    text = (ROOT / "LICENSE").read_text()
    assert package.licenses == ["Apache-2.0"]
    assert "Apache License" in text and "Version 2.0, January 2004" in text
    assert "TERMS AND CONDITIONS FOR USE, REPRODUCTION, AND DISTRIBUTION" in text
    assert len(text) > 10000, "the whole licence text, not a stub"


def test_every_dependency_has_a_valid_rosdep_key(package):
    deps = {d.name for d in package.exec_depends + package.test_depends + package.build_depends}
    known = set(ROSDEP_KEYS.values()) | ROS_PACKAGES
    assert deps <= known, f"keys not verified against rosdistro: {sorted(deps - known)}"
    kw = _setup_requirements()
    reqs = list(kw["install_requires"]) + list(kw["extras_require"]["logs"]) + list(kw["extras_require"]["fleet"])
    reqs += [r for r in kw["extras_require"]["test"] if r in ROSDEP_KEYS]
    for r in reqs:
        name = re.split(r"[<>=!~\[ ]", r)[0].lower()
        if name in NO_ROSDEP_KEY:
            continue
        assert name in ROSDEP_KEYS, f"setup.py requires {name}: add its rosdep key to package.xml"
        assert ROSDEP_KEYS[name] in deps, f"package.xml lacks {ROSDEP_KEYS[name]} (setup.py requires {name})"
