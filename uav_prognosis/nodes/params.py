"""Node parameters: one list of specs per node, from which everything else is derived.

The model parameters come from the core dataclasses (``uav_prognosis.core.params``):
their metadata (unit, range, doc) becomes the ``ParameterDescriptor`` (with a
``FloatingPointRange``/``IntegerRange``) and the comment of the key in the node's
YAML file in ``config/``.  Node-only parameters (QoS depths, thresholds for bad
input, ...) are declared in :mod:`.specs` in the same form.  ``config/<node>.yaml`` is
generated from them by :mod:`uav_prognosis.param_files` (``python -m
uav_prognosis.param_files --write``) and a test checks the files are in sync, so the
documentation cannot drift from the descriptors.

ParameterDescriptor ranges are closed intervals; every value (core or node-only) is
checked by the one validator of the core (:func:`uav_prognosis.core.params.validate_value`,
driven by the same metadata) before rclpy sees it, so an open end (capacity > 0) and the
cross-field checks give the same message the CLI gives.

This module imports no rclpy at import time (descriptors are built lazily), so the
specs and the YAML text are available without ROS.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from ..core.params import SECTIONS, Config, config_from_dict, describe_range, field_kind, validate_value


@dataclass(frozen=True)
class ParamSpec:
    name: str  # dotted ROS parameter name
    default: Any
    kind: str  # double, integer, bool, string, double_array, integer_array
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    doc: str = ""
    choices: tuple | None = None
    read_only: bool = False  # refused at run time by rclpy, with that reason
    min_len: int | None = None  # arrays: at least this many elements

    @property
    def md(self) -> dict:
        """The same metadata as a core dataclass field's (what the validator reads)."""
        return {"unit": self.unit, "lo": self.lo, "hi": self.hi, "lo_open": self.lo_open,
                "hi_open": self.hi_open, "choices": self.choices, "min_len": self.min_len}

    def range_text(self) -> str:
        md = self.md
        if self.kind in ("bool", "string") and not self.choices:
            return ""
        if self.kind.endswith("_array"):
            return "each in " + describe_range(md) if (self.lo is not None or self.hi is not None) else ""
        return describe_range(md)

    def description(self) -> str:
        parts = [self.doc]
        if self.unit and self.unit != "1":
            parts.append(f"unit: {self.unit}")
        if self.range_text():
            parts.append(f"range: {self.range_text()}")
        if self.read_only:
            parts.append("read-only at run time")
        return "; ".join(p for p in parts if p)

    def descriptor(self):
        """The rcl_interfaces ParameterDescriptor (imports rclpy's interfaces lazily)."""
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
        types = {"double": ParameterType.PARAMETER_DOUBLE, "integer": ParameterType.PARAMETER_INTEGER,
                 "bool": ParameterType.PARAMETER_BOOL, "string": ParameterType.PARAMETER_STRING,
                 "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
                 "integer_array": ParameterType.PARAMETER_INTEGER_ARRAY}
        d = ParameterDescriptor(name=self.name, type=types[self.kind], description=self.description(),
                                read_only=self.read_only)
        if self.choices:
            d.additional_constraints = describe_range({"choices": self.choices})
        elif self.kind.endswith("_array") and self.range_text():
            d.additional_constraints = self.range_text()
        if self.lo is not None and self.hi is not None and not self.kind.endswith("_array"):
            if self.kind == "double":
                d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi),
                                                             step=0.0)]
            elif self.kind == "integer":
                d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=1)]
        return d

    def check(self, value) -> Any:
        """The value normalised, or ParameterError naming the parameter (the core's validator)."""
        if type(value).__name__ == "array":
            value = list(value)
        return validate_value(self.name, value, self.md, self.kind)


def section_specs(section: str, only: Iterable[str] | None = None, exclude: Iterable[str] = (),
                  read_only: bool = False) -> list[ParamSpec]:
    """Specs for the fields of one core dataclass section, as ``section.field`` parameters."""
    return dataclass_specs(SECTIONS[section], only, exclude, read_only)


def dataclass_specs(cls, only: Iterable[str] | None = None, exclude: Iterable[str] = (),
                    read_only: bool = False) -> list[ParamSpec]:
    """Specs for the fields of a validated core dataclass, named ``<its section>.field``."""
    section = cls._section
    only = set(only) if only is not None else None
    out = []
    for f in dataclasses.fields(cls):
        if f.name in exclude or (only is not None and f.name not in only):
            continue
        md = f.metadata
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kind = field_kind(f)
        if kind == "double_array":
            default = [float(x) for x in default]
        elif kind == "double":
            default = float(default)
        out.append(ParamSpec(f"{section}.{f.name}", default, kind, md.get("unit", ""), md.get("lo"), md.get("hi"),
                             md.get("lo_open", False), md.get("hi_open", False), md.get("doc", ""),
                             tuple(md["choices"]) if md.get("choices") else None, read_only,
                             md.get("min_len")))
    return out


def config_from_values(values: Mapping[str, Any], base: Config | None = None) -> Config:
    """Core Config from dotted parameter values (only the core sections are read)."""
    data: dict[str, dict] = {}
    fields = {sec: {f.name for f in dataclasses.fields(cls)} for sec, cls in SECTIONS.items()}
    for name, v in values.items():
        sec, _, key = name.partition(".")
        if sec in SECTIONS and key in fields[sec]:
            if isinstance(v, (list, tuple)) or type(v).__name__ == "array":
                v = [float(x) for x in v]
            data.setdefault(sec, {})[key] = v
    return config_from_dict(data, base)


def values_from_config(cfg: Config, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Parameter overrides for a node from a core Config (the stack passes these)."""
    out = {}
    fields = {sec: {f.name for f in dataclasses.fields(cls)} for sec, cls in SECTIONS.items()}
    for s in specs:
        sec, _, key = s.name.partition(".")
        if sec in SECTIONS and key in fields[sec]:
            v = getattr(getattr(cfg, sec), key)
            if s.kind == "double_array":
                v = [float(x) for x in v]
            elif s.kind == "double":
                v = float(v)
            out[s.name] = v
    return out
