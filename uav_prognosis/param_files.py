"""The documented parameter files in ``config/``, generated from the parameter metadata.

* ``config/uav_prognosis.yaml``: every core parameter (``core/params.py``: meaning, unit,
  range, default), the format ``--config`` reads;
* ``config/<node>.yaml``: every parameter of each node (``nodes/specs.py``), the format
  ``--ros-args --params-file`` reads, with the same ranges as the ParameterDescriptors.

``python -m uav_prognosis.param_files --write`` regenerates them; ``--check`` exits 1 when
one is out of date (the tests check the same).  No rclpy needed.
"""
from __future__ import annotations

import pathlib

from .core.params import SECTIONS
from .nodes.params import ParamSpec
from .nodes.specs import NODES

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[1] / "config"
CORE_FILE = "uav_prognosis.yaml"
REGENERATE = "python -m uav_prognosis.param_files --write"


def yaml_scalar(v, kind: str) -> str:
    if kind.endswith("_array"):
        return "[" + ", ".join(yaml_scalar(x, kind[:-6]) for x in v) + "]"
    if kind == "bool":
        return "true" if v else "false"
    if kind == "string":
        return '"' + str(v).replace('"', '\\"') + '"'
    if kind == "integer":
        return str(int(v))
    s = repr(float(v))
    if "e" in s and "." not in s.split("e")[0]:
        m, e = s.split("e")
        s = f"{m}.0e{e}"  # YAML 1.1 (PyYAML) needs the dot to read a float
    return s


def core_yaml() -> str:
    """config/uav_prognosis.yaml: the core defaults, documented."""
    lines = ["# uav_prognosis core configuration: the defaults, documented.",
             "# Used by `uav-prognosis simulate/replay/stack --config FILE`; any subset of keys may be given,",
             "# unknown keys are refused. Each key: meaning [unit]; allowed range.",
             f"# Generated from uav_prognosis/core/params.py: {REGENERATE}", ""]
    for name, cls in SECTIONS.items():
        lines.append(f"# --- {(cls.__doc__ or '').strip().splitlines()[0]}")
        lines.append(f"{name}:")
        for fname, unit, rng, default, fdoc in cls.doc_table():
            if isinstance(default, bool):
                val = "true" if default else "false"
            elif isinstance(default, (list, tuple)):
                val = "[" + ", ".join(repr(x) for x in default) + "]"
            elif isinstance(default, str):
                val = default or '""'
            else:
                val = repr(default)
            u = f" [{unit}]" if unit and unit != "1" else ""
            lines.append(f"  # {fdoc}{u}; range {rng}")
            lines.append(f"  {fname}: {val}")
        lines.append("")
    return "\n".join(lines)


def params_yaml(node_name: str, title: str, specs: list[ParamSpec], header: str = "") -> str:
    """A ROS 2 parameters file for one node: every parameter with its documentation comment."""
    lines = [f"# {node_name}: {title}",
             "#",
             "# Every parameter of the node with its meaning, unit, allowed range and default",
             "# (the value below). The same ranges are in the node's ParameterDescriptors, so a",
             "# bad value is refused at start-up and at run time with the reason.",
             f"#   ros2 run uav_prognosis {node_name} --ros-args --params-file config/{node_name}.yaml",
             "# Keyed /** (any node name, any namespace): it still applies under -r __ns:=/uav1 or a renamed node.",
             f"# Generated from uav_prognosis/nodes/specs.py: {REGENERATE}"]
    if header:
        lines += ["#"] + [f"# {h}" if h else "#" for h in header.splitlines()]
    lines += ["/**:", "  ros__parameters:"]
    groups: dict[str, list[ParamSpec]] = {}
    for s in specs:
        groups.setdefault(s.name.rpartition(".")[0], []).append(s)
    for sec, ss in groups.items():
        ind = "    "
        if sec:
            lines.append(f"    {sec}:")
            ind = "      "
        for s in ss:
            key = s.name.rpartition(".")[2]
            bits = [s.doc or key]
            bits.append(f"unit: {s.unit}" if s.unit and s.unit != "1" else "unit: -")
            if s.range_text():
                bits.append(f"range: {s.range_text()}")
            bits.append("default: the value below" if s.kind.endswith("_array") and len(s.default) > 3
                        else f"default: {yaml_scalar(s.default, s.kind)}")
            if s.read_only:
                bits.append("read-only at run time")
            lines.append(f"{ind}# " + "; ".join(bits))
            lines.append(f"{ind}{key}: {yaml_scalar(s.default, s.kind)}")
    return "\n".join(lines) + "\n"


def node_yaml(node_name: str) -> str:
    n = NODES[node_name]
    return params_yaml(node_name, n.title, n.specs(), n.yaml_header)


def generated() -> dict[pathlib.Path, str]:
    """Every generated file and the text it must have."""
    out = {CONFIG_DIR / CORE_FILE: core_yaml()}
    for n in NODES:
        out[CONFIG_DIR / f"{n}.yaml"] = node_yaml(n)
    return out


def stale() -> list[pathlib.Path]:
    """The generated files whose text differs from what the metadata gives."""
    return [p for p, text in generated().items() if not p.exists() or p.read_text() != text]


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m uav_prognosis.param_files",
                                 description="print, check or write the documented parameter files in config/")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help=f"write the files into {CONFIG_DIR}")
    g.add_argument("--check", action="store_true", help="exit 1 if a file is out of date")
    a = ap.parse_args(argv)
    if a.check:
        bad = stale()
        for p in bad:
            print(f"out of date: {p} (run {REGENERATE})")
        return 1 if bad else 0
    for p, text in generated().items():
        if a.write:
            p.write_text(text)
            print(f"wrote {p}")
        else:
            print(f"# ===== {p.name}\n{text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
