"""A battery logbook: a pack's health state carried from one flight to the next, in time order.

The state is the health filter's state file (``core/health.py``: ``HealthEKF.save_state`` /
``load_state``, schema in the README, "Health state file"): capacity and R_int with their
standard deviations, the observability gates' progress, the SoC at the end of the flight.
``batch`` runs the flights of a pack in time order, each one as ``replay --health-in PREV
--health-out NEXT`` would (the health filter, ``ekf_health``), so the pack's capacity and
resistance sharpen over its flights (between two flights their sigmas widen by a random walk:
aging, and the resistance's spread with the temperature, :func:`between_flights`); the SoC is
carried where the next flight's first voltage agrees with it (``HealthEKF.load_state``).  ``DIR/logbook/<pack>.json`` is each pack's last
state: the same file the ``battery_estimator`` node reads at start (parameter
``estimator.health_state_file``), so a live flight can start from the logbook.
"""
from __future__ import annotations

import hashlib
import json
import math
import re

#: relative sigma the capacity may drift between two flights: per flight and per square-root day (aging)
CAPACITY_WALK_PER_FLIGHT = 0.005
CAPACITY_WALK_PER_SQRT_DAY = 0.002
#: relative sigma of the resistance from one flight to the next (it moves with the temperature and aging)
RESISTANCE_WALK_PER_FLIGHT = 0.05


def between_flights(state: dict | None, t_start_s: float, t_start_is_epoch: bool) -> dict | None:
    """The state the next flight starts from: the last one's, its capacity and R_int sigmas widened by
    the random walk between flights (the filter's own process noise covers only the time in flight)."""
    if not state:
        return None
    days = 0.0
    if state.get("t_end_is_epoch") and t_start_is_epoch and state.get("t_end_s") is not None:
        days = max(float(t_start_s) - float(state["t_end_s"]), 0.0) / 86400.0
    d = dict(state)
    cap, r = float(state["capacity_ah"]), float(state["r_int_ohm"])
    walk_c = cap * (CAPACITY_WALK_PER_FLIGHT + CAPACITY_WALK_PER_SQRT_DAY * math.sqrt(days))
    d["capacity_std_ah"] = math.hypot(float(state["capacity_std_ah"]), walk_c)
    d["r_int_std_ohm"] = math.hypot(float(state["r_int_std_ohm"]), r * RESISTANCE_WALK_PER_FLIGHT)
    if state.get("r_scale") is not None and r > 0:
        d["r_scale_std"] = float(state["r_scale"]) * d["r_int_std_ohm"] / r
    return d


def state_digest(state: dict | None) -> str | None:
    """A fingerprint of the state a flight started from (a rerun redoes a flight whose prior changed)."""
    if state is None:
        return None
    return hashlib.sha256(json.dumps(state, sort_keys=True).encode()).hexdigest()[:16]


def pack_file_name(pack_id: str) -> str:
    """``<pack>.json`` with the characters a file name should not hold replaced."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(pack_id)) + ".json"


def read_state(path) -> dict:
    from .core.health import read_state_file
    return read_state_file(path)


def write_state(path, state: dict) -> None:
    import pathlib

    from .core.health import write_state_file
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_state_file(path, state)
