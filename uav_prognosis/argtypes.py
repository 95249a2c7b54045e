"""argparse ``type=`` callables that validate a command-line flag like the parameter it sets.

A flag that sets a core parameter (``--capacity-ah`` is ``battery.capacity_ah``) or a node
parameter (``--real-time-factor`` is sim_propulsion's ``real_time_factor``) is checked by the
one validator (:func:`uav_prognosis.core.params.validate_value`) with that parameter's
metadata, so ``--config``, the flag, a ``--params-file`` and SetParameters give the same answer
and the same message.  A bad value is one ``error:`` line and exit status 2 (argparse).

Flags with no parameter behind them use :func:`number` with their own range, and ROS names
(namespaces, topics) are checked by the ROS 2 rules without importing rclpy.
"""
from __future__ import annotations

import argparse
import dataclasses
import re
from typing import Any, Callable

from .core.params import SECTIONS, ParameterError, TruthParams, field_kind, validate_value

_CLASSES = dict(SECTIONS, truth=TruthParams)


class ArgumentParser(argparse.ArgumentParser):
    """argparse, with a bad argument reported as one ``error:`` line (exit 2) like every other
    user error, naming where the usage is."""

    def error(self, message: str):
        self.exit(2, f"error: {message} (usage: {self.prog} --help)\n")


def _typed(name: str, md: dict, kind: str, anonymous: bool = False) -> Callable[[str], Any]:
    def parse(text: str):
        try:
            return validate_value(name, text, md, kind)
        except ParameterError as e:
            msg = str(e)
            if anonymous:  # argparse names the flag already ("argument --v-cut: 0.0 V is out of range")
                msg = msg[len(name):].lstrip(" :=") if msg.startswith(name) else msg
            raise argparse.ArgumentTypeError(msg) from None
    parse.__name__ = kind  # argparse names the type in some messages
    return parse


def field(path: str) -> Callable[[str], Any]:
    """The type of a flag setting the core parameter ``section.name`` (or ``truth.name``)."""
    section, _, name = path.partition(".")
    f = {x.name: x for x in dataclasses.fields(_CLASSES[section])}[name]
    return _typed(path, dict(f.metadata), field_kind(f))


def node_param(node: str, name: str) -> Callable[[str], Any]:
    """The type of a flag setting the node parameter ``name`` of ``node`` (nodes/specs.py)."""
    from .nodes.specs import NODES
    spec = next(s for s in NODES[node].specs() if s.name == name)
    return _typed(name, spec.md, spec.kind)


def number(name: str, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           hi_open: bool = False, integer: bool = False, unit: str = "") -> Callable[[str], Any]:
    """A finite number (or integer) in a range, for flags that set no parameter."""
    md = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "unit": unit}
    return _typed(name, md, "integer" if integer else "double", anonymous=True)


# ROS 2 names (rcl's rules, design article "Topic and Service name mapping"): tokens of
# alphanumerics and '_' not starting with a digit, separated by single '/'
_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_NAMESPACE = re.compile(rf"^/?(?:{_TOKEN}(?:/{_TOKEN})*)?$")
_TOPIC = re.compile(rf"^(?:~/|/)?{_TOKEN}(?:/{_TOKEN})*$")


def ros_namespace(text: str) -> str:
    """A ROS 2 namespace ('' or 'uav1' or '/fleet/uav1'); returned without the leading '/'."""
    if len(text) > 200 or not _NAMESPACE.match(text) or "__" in text:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a ROS 2 namespace: names of letters, digits and '_' (not starting with a "
            f"digit) separated by '/', e.g. uav1 or fleet/uav1")
    return text.strip("/")


def ros_topic(text: str) -> str:
    """A ROS 2 topic name (relative, absolute or ~/private)."""
    if len(text) > 200 or not _TOPIC.match(text) or "__" in text:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a ROS 2 topic name: names of letters, digits and '_' (not starting with a "
            f"digit) separated by '/', e.g. battery_state or /uav1/battery_state")
    return text
