"""A battery logbook: a pack's health state carried from one flight to the next (pure Python).

After each flight of a pack the logbook updates the pack's *health state* -- capacity and
R_int with their sigmas, R_d, the SoC at the end -- and the next flight of that pack, in time
order, starts from it instead of the configured new pack:

- the flight's health filter (``ekf_health``) starts from the logbook's capacity and
  resistances (``battery.capacity_ah`` with ``soh`` 1, ``r_int_ohm``, ``r_d_ohm``) with the
  configured prior width, so it can still learn from this flight;
- what the flight itself says about the pack is taken out of the filter's posterior
  (Gaussian information form: the posterior's information minus the prior's) and fused into
  the logbook by a scalar Kalman filter over flights, whose random walk between flights is
  the aging allowance (``AGING_STD_PER_DAY``) and, for the resistance, its spread with the
  temperature (``RESISTANCE_STD_PER_FLIGHT``): a flight that cannot tell (the filter did not
  move) adds nothing, an informative one sharpens the pack's estimate;
- the SoC is carried too (``estimator`` initial SoC and its sigma) when the next flight
  starts within ``CARRY_SOC_GAP_S`` of the last one's end and its first resting voltage
  does not say the pack was charged in between (``CHARGED_SOC_JUMP``): right after a
  flight the voltage has not relaxed and reads too low a SoC.

The state is a small JSON-able dict (``STATE_KEYS``, ``version`` 1): what ``batch`` keeps per
pack (``DIR/logbook/<pack>.json``) and what the ``battery_estimator`` node reads at start
(parameter ``health_state_file``).
"""
from __future__ import annotations

import hashlib
import json
import math
import pathlib
import re

STATE_VERSION = 1
STATE_KEYS = ("version", "pack_id", "flights", "t_end_s", "t_end_is_epoch", "capacity_ah", "capacity_std_ah",
              "r_int_ohm", "r_int_std_ohm", "r_d_ohm", "soc", "soc_std", "source")
#: carry the SoC into the next flight when it starts within this time of the last one's end [s]
CARRY_SOC_GAP_S = 900.0
#: ... unless the resting voltage reads this much more SoC than carried (the pack was charged)
CHARGED_SOC_JUMP = 0.1
#: relative sigma the capacity and resistance may drift per day between flights (aging)
AGING_STD_PER_DAY = 0.002
#: relative sigma of the capacity from one flight to the next (temperature, depth of discharge)
CAPACITY_STD_PER_FLIGHT = 0.005
#: relative sigma of the resistance from one flight to the next (it moves with the temperature)
RESISTANCE_STD_PER_FLIGHT = 0.05
#: a flight informs the logbook only when its posterior sigma is below this fraction of its prior's
INFORMATIVE = 0.98


def _fuse(prev_mu, prev_sd, days, walk_rel, prior_mu, prior_sd, post_mu, post_sd):
    """(mu, sd) of the logbook after a flight: the flight's own information fused into the previous state."""
    vals = (prior_mu, prior_sd, post_mu, post_sd)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals) or post_sd <= 0 or prior_sd <= 0:
        return prev_mu, prev_sd
    if prev_mu is None:  # the first flight: its posterior (the configured prior included) starts the logbook
        return post_mu, post_sd
    var = prev_sd ** 2 + (prev_mu * (walk_rel + AGING_STD_PER_DAY * math.sqrt(max(days, 0.0)))) ** 2
    if post_sd >= INFORMATIVE * prior_sd:
        return prev_mu, math.sqrt(var)
    info = 1.0 / post_sd ** 2 - 1.0 / prior_sd ** 2
    z = (post_mu / post_sd ** 2 - prior_mu / prior_sd ** 2) / info
    k = var / (var + 1.0 / info)
    return prev_mu + k * (z - prev_mu), math.sqrt((1.0 - k) * var)


def state_from_run(run, log, pack_id, prev: dict | None = None, cfg=None) -> dict | None:
    """The pack's health state after a replayed flight (None without a health estimate).

    ``cfg`` is the configuration the flight ran with (its priors); ``prev`` the state before it.
    """
    h = getattr(run, "health", None)
    if h is None:
        return None
    t_end = float(log.t0_s + log.duration_s)
    epoch = bool(getattr(log, "t0_is_epoch", False))
    days = 0.0
    if prev and prev.get("t_end_is_epoch") and epoch:
        days = max(float(log.t0_s) - float(prev["t_end_s"]), 0.0) / 86400.0
    cap, cap_sd = float(h.capacity_ah), float(h.capacity_std_ah)
    r, r_sd = float(h.r_int_ohm), float(h.r_int_std_ohm)
    if cfg is not None:
        b, e = cfg.battery, cfg.estimator
        c0, r0 = b.capacity_total_ah, b.r_int_ohm
        cap, cap_sd = _fuse(prev and prev["capacity_ah"], prev and prev["capacity_std_ah"], days,
                            CAPACITY_STD_PER_FLIGHT, c0, c0 * e.health_initial_capacity_std, cap, cap_sd)
        r, r_sd = _fuse(prev and prev["r_int_ohm"], prev and prev["r_int_std_ohm"], days,
                        RESISTANCE_STD_PER_FLIGHT, r0, r0 * e.health_initial_r_scale_std, r, r_sd)
    r_d = float(h.r_d_ohm) * (r / float(h.r_int_ohm)) if h.r_int_ohm > 0 else float(h.r_d_ohm)
    return {"version": STATE_VERSION, "pack_id": pack_id, "flights": int((prev or {}).get("flights", 0)) + 1,
            "t_end_s": t_end, "t_end_is_epoch": epoch, "capacity_ah": cap, "capacity_std_ah": cap_sd,
            "r_int_ohm": r, "r_int_std_ohm": r_sd, "r_d_ohm": r_d,
            "soc": float(h.soc), "soc_std": float(math.sqrt(max(h.cov[0][0], 0.0))), "source": str(log.source)}


def check_state(state: dict, where: str = "health state") -> dict:
    """Validate a state read from a file; one-line ValueError naming the key."""
    if not isinstance(state, dict):
        raise ValueError(f"{where}: expected a JSON object")
    if state.get("version") != STATE_VERSION:
        raise ValueError(f"{where}: version {state.get('version')!r}, expected {STATE_VERSION}")
    for k in ("capacity_ah", "capacity_std_ah", "r_int_ohm", "r_int_std_ohm", "r_d_ohm"):
        v = state.get(k)
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (k in ("capacity_ah", "r_d_ohm") and v <= 0):
            raise ValueError(f"{where}: {k} = {v!r} is not a positive number")
    return state


def read_state(path) -> dict:
    p = pathlib.Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as e:
        raise ValueError(f"{p}: {e.strerror or e}") from None
    except ValueError as e:
        raise ValueError(f"{p}: not JSON ({e})") from None
    return check_state(data, str(p))


def write_state(path, state: dict) -> None:
    import os
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(json.dumps(state, indent=2) + "\n")
    os.replace(tmp, p)


def state_digest(state: dict | None) -> str | None:
    """A fingerprint of the state a flight started from (a rerun redoes a flight whose prior changed)."""
    if state is None:
        return None
    return hashlib.sha256(json.dumps(state, sort_keys=True).encode()).hexdigest()[:16]


def pack_file_name(pack_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(pack_id)) + ".json"


def apply_state(cfg, soc0: float, state: dict | None, t_start_s: float, t_start_is_epoch: bool,
                soc_rest: float | None = None):
    """The flight's config and initial SoC seeded from the pack's last health state.

    Returns (cfg, initial_soc, notes).  Only the health filter (``ekf_health``) starts from the
    logbook's capacity and resistances; every estimator takes the carried SoC.
    """
    from .core.params import Config
    if not state:
        return cfg, soc0, []
    notes = []
    gap = math.nan
    if state.get("t_end_is_epoch") and t_start_is_epoch:
        gap = t_start_s - float(state["t_end_s"])
    b, e = cfg.battery, cfg.estimator
    if e.kind == "ekf_health":
        # the logbook's values with the configured prior width: the filter can still learn from this flight
        b = b.replace(capacity_ah=state["capacity_ah"], soh=1.0, r_int_ohm=state["r_int_ohm"],
                      r_d_ohm=state["r_d_ohm"])
        notes.append(f"logbook: capacity {state['capacity_ah']:.3f} +- {state['capacity_std_ah']:.3f} Ah, "
                     f"R_int {1000 * state['r_int_ohm']:.1f} mOhm from {state['flights']} earlier flight(s)")
    carried = state.get("soc")
    if carried is not None and math.isfinite(gap) and 0 <= gap <= CARRY_SOC_GAP_S:
        if soc_rest is not None and soc_rest > carried + CHARGED_SOC_JUMP:
            notes.append(f"logbook: the first voltage reads SoC {soc_rest:.2f}, above the {carried:.2f} carried: "
                         f"charged since; SoC from the voltage")
        else:
            soc0 = min(max(float(carried), 0.0), 1.0)
            e = e.replace(initial_soc_std=min(max(float(state.get("soc_std") or 0.0), 0.005), 1.0))
            notes.append(f"logbook: SoC {soc0:.3f} carried from the flight that ended {gap:.0f} s before")
    cfg = Config(battery=b, vehicle=cfg.vehicle, mission=cfg.mission, noise=cfg.noise, estimator=e,
                 prognosis=cfg.prognosis)
    return cfg, soc0, notes
