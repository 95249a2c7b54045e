"""A replayed flight as MCAP: the input signals and the estimate, predictions and events, ROS 2 typed.

``write_results_bag(path, log, cfg, run, summary)`` writes a rosbag2 folder whose one file is an
MCAP with ``ros2msg`` schemas (rosbags' writer): open the ``.mcap`` in Foxglove (with
``config/foxglove_layout.json``) or ``ros2 bag play`` the folder.  The topics are those the
nodes publish in the graph without a namespace, so the same layout scrubs a live flight and
a replayed one:

======================================  ===============================  ==================================
topic                                   type                             what
======================================  ===============================  ==================================
``/battery_state``                      sensor_msgs/BatteryState         the input (the log), as ``convert``
``/battery_estimate``                   sensor_msgs/BatteryState         ``percentage`` = SoC estimate
``/battery_estimator/soc``              std_msgs/Float64                 SoC estimate
``/battery_estimator/soc_std``          std_msgs/Float64                 its standard deviation
``/battery_estimator/voltage_model``    std_msgs/Float64                 modelled voltage [V]
``/flight_endurance``                   std_msgs/Float64                 primary accepted FE [s]
``/remaining_mission_time``             std_msgs/Float64                 primary accepted RMT [s]
``/prognosis/prediction``               std_msgs/String                  every prediction, JSON (as the node)
``/prognosis/prediction_msg``           uav_prognosis_msgs/Prediction    every prediction, typed
``/prognosis/primary_prediction``       uav_prognosis_msgs/Prediction    the default predictor's, typed
``/prognosis_event``                    std_msgs/String                  threshold events, JSON
``/prognosis_event_msg``                uav_prognosis_msgs/PrognosisEvent threshold events, typed
======================================  ===============================  ==================================

Stamps are the log's own clock (UNIX time where the log has it); the prediction and event
times ``t_s`` are seconds since the first sample, as in the summary.  The typed
``uav_prognosis_msgs`` topics need the message definitions of ``uav_prognosis_msgs/msg``
(a checkout, or the installed package's share folder); without them only the JSON topics
are written.
"""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np

BATTERY_STATE = "sensor_msgs/msg/BatteryState"
MSG_TYPES = ("Prediction", "PrognosisEvent", "Health")


def _msg_dirs():
    here = pathlib.Path(__file__).resolve()
    yield here.parents[1] / "uav_prognosis_msgs" / "msg"  # a checkout
    import sys
    yield pathlib.Path(sys.prefix) / "share" / "uav_prognosis_msgs" / "msg"


def results_typestore():
    """Jazzy's typestore plus ``uav_prognosis_msgs`` where its .msg files are found; (store, typed?)."""
    from rosbags.typesys import get_types_from_msg

    from .logs.rosbag import typestore
    ts = typestore()
    for d in _msg_dirs():
        if all((d / f"{n}.msg").exists() for n in MSG_TYPES):
            types = {}
            for n in MSG_TYPES:
                types.update(get_types_from_msg((d / f"{n}.msg").read_text(), f"uav_prognosis_msgs/msg/{n}"))
            ts.register(types)
            return ts, True
    return ts, False


def _ns(t0_s: float, t_s: float) -> int:
    return max(int(round((t0_s + t_s) * 1e9)), 1)


def _time(T, ns: int):
    return T(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _f(x) -> float:
    return float(x) if x is not None and math.isfinite(float(x)) else math.nan


def write_results_bag(path, log, cfg, run, summary: dict, fast: bool = True) -> int:
    """Write the flight (input + results) as a rosbag2 folder with one MCAP file; returns the message count.

    ``fast``: the per-sample topics as blocks of CDR records (:mod:`uav_prognosis.cdr`,
    :func:`~uav_prognosis.logs.rosbag.write_mcap_records`), every message there; else every
    message built and serialised one by one (rosbags), the same messages in the same order.
    """
    from .logs.rosbag import battery_messages, write_bag
    from .report import _clean
    ts, typed = results_typestore()
    T = ts.types["builtin_interfaces/msg/Time"]
    H = ts.types["std_msgs/msg/Header"]
    F64 = ts.types["std_msgs/msg/Float64"]
    S = ts.types["std_msgs/msg/String"]
    B = ts.types[BATTERY_STATE]
    t0 = float(log.t0_s)
    t = np.asarray(log.t_s, dtype=float)
    if fast:  # the per-sample streams below are then not read: no whole-log float64 copies
        soc = sd = vest = ok = None
    else:
        soc = np.asarray(run.soc, dtype=float)
        sd = _std(run.soc_var)
        vest = np.asarray(run.v_est, dtype=float)
        ok = np.flatnonzero(np.isfinite(soc))
    cap = cfg.battery.capacity_total_ah
    nan = math.nan
    f32 = np.array([], dtype=np.float32)

    def estimates():
        for k in ok.tolist():
            ns = _ns(t0, t[k])
            yield ns, B(header=H(stamp=_time(T, ns), frame_id="battery"), voltage=float(log.voltage_v[k]),
                        temperature=nan, current=-float(log.current_a[k]), charge=float(soc[k]) * cap,
                        capacity=cap, design_capacity=float(cfg.battery.capacity_ah), percentage=float(soc[k]),
                        power_supply_status=2, power_supply_health=0, power_supply_technology=3, present=True,
                        cell_voltage=f32, cell_temperature=f32, location="", serial_number="")

    def series(values):
        for k in ok.tolist():
            yield _ns(t0, t[k]), F64(data=float(values[k]))

    primary_order = cfg.prognosis.polynomial_order
    preds = summary.get("predictions", [])

    def is_primary(p) -> bool:
        return p.get("method") == "wls" and p.get("order") == primary_order

    def accepted_primary(key):
        for p in preds:
            if is_primary(p) and p.get("accepted") and p.get(key) is not None:
                yield _ns(t0, p["t_s"]), F64(data=float(p[key]))

    def pred_json():
        for p in preds:
            yield _ns(t0, p["t_s"]), S(data=json.dumps(_clean(dict(p, primary=is_primary(p))), allow_nan=False))

    def event_json():
        for e in summary.get("events", []):
            yield _ns(t0, e["t_s"]), S(data=json.dumps({"t_s": e["t_s"], "name": e["name"], "detail": e.get("detail", "")}))

    streams = [("/battery_state", BATTERY_STATE, battery_messages(log)),
               ("/battery_estimate", BATTERY_STATE, estimates()),
               ("/battery_estimator/soc", "std_msgs/msg/Float64", series(soc)),
               ("/battery_estimator/soc_std", "std_msgs/msg/Float64", series(sd)),
               ("/battery_estimator/voltage_model", "std_msgs/msg/Float64", series(vest)),
               ("/flight_endurance", "std_msgs/msg/Float64", accepted_primary("fe_s")),
               ("/remaining_mission_time", "std_msgs/msg/Float64", accepted_primary("rmt_s")),
               ("/prognosis/prediction", "std_msgs/msg/String", pred_json()),
               ("/prognosis_event", "std_msgs/msg/String", event_json())]
    if typed:
        P = ts.types["uav_prognosis_msgs/msg/Prediction"]
        E = ts.types["uav_prognosis_msgs/msg/PrognosisEvent"]

        def pred_msgs(primary_only: bool = False):
            for p in preds:
                if primary_only and not is_primary(p):
                    continue
                ns = _ns(t0, p["t_s"])
                acc = bool(p.get("accepted")) and p.get("fe_s") is not None
                fe = _f(p.get("fe_s")) if acc else nan
                yield ns, P(header=H(stamp=_time(T, ns), frame_id=""), t_s=float(p["t_s"]),
                            predictor=str(p.get("predictor") or f"{p.get('method')}{p.get('order') or ''}"),
                            method=str(p.get("method") or ""), order=max(0, min(255, int(p.get("order") or 0))),
                            primary=is_primary(p), accepted=bool(p.get("accepted")),
                            actionable=bool(p.get("actionable")), reason="" if acc else str(p.get("reason") or ""),
                            fe_s=fe, fe_lo_s=_f(p.get("fe_lo_s")) if acc else nan,
                            fe_hi_s=_f(p.get("fe_hi_s")) if acc else nan, rmt_s=_f(p.get("rmt_s")) if acc else nan,
                            rmt_lo_s=_f(p.get("rmt_lo_s")) if acc else nan, rmt_hi_s=_f(p.get("rmt_hi_s")) if acc else nan,
                            soc=_f(p.get("soc")), r2=_f(p.get("r2")),
                            fe_stamp=_time(T, _ns(t0, fe)) if math.isfinite(fe) else T(sec=0, nanosec=0))

        def event_msgs():
            for e in summary.get("events", []):
                ns = _ns(t0, e["t_s"])
                yield ns, E(header=H(stamp=_time(T, ns), frame_id=""), t_s=float(e["t_s"]), name=str(e["name"]),
                            detail=str(e.get("detail") or ""))

        streams += [("/prognosis/prediction_msg", "uav_prognosis_msgs/msg/Prediction", pred_msgs()),
                    ("/prognosis/primary_prediction", "uav_prognosis_msgs/msg/Prediction", pred_msgs(True)),
                    ("/prognosis_event_msg", "uav_prognosis_msgs/msg/PrognosisEvent", event_msgs())]
    if fast:
        return _write_fast(path, log, cfg, run, streams, ts, cap)
    return write_bag(path, streams, storage="mcap", store=ts)


def _std(soc_var) -> np.ndarray:
    return np.sqrt(np.maximum(np.nan_to_num(np.asarray(soc_var, dtype=float)), 0.0))


def _write_fast(path, log, cfg, run, streams, ts, cap) -> int:
    """The streams of :func:`write_results_bag` with the five per-sample topics built in blocks."""
    from . import cdr
    from .logs.rosbag import BLOCK_ROWS, battery_state_blocks, write_mcap_records
    n = len(log)
    t = np.asarray(log.t_s, dtype=float)
    t0 = float(log.t0_s)
    bs = battery_state_blocks(log)  # /battery_state as logs.rosbag.battery_messages writes it
    est = cdr.battery_state("battery", 0)
    design = float(cfg.battery.capacity_ah)
    sparse = []  # (ns, j, record) of the topics after the per-sample ones, in stream order
    import struct
    for j, (_, msgtype, msgs) in enumerate(streams[5:], start=5):
        for ns, msg in msgs:
            data = ts.serialize_cdr(msg, msgtype)
            sparse.append((ns, j, struct.pack("<BQHIQQ", 5, 22 + len(data), j + 1, 0, ns, ns) + data))
    sparse.sort(key=lambda x: (x[0], x[1]))  # stable: a stream's own order kept
    sp_ns = np.array([x[0] for x in sparse], dtype=np.int64)

    def windows():
        s0 = 0
        for a in range(0, n, BLOCK_ROWS):
            b = min(a + BLOCK_ROWS, n)
            parts = [(0, *bs(a, b, 1))]
            soc_b = np.asarray(run.soc[a:b], dtype=float)
            kk = np.isfinite(soc_b)
            k = np.flatnonzero(kk) + a
            soc = soc_b[kk]
            ns = np.maximum(np.round((t0 + t[k]) * 1e9).astype(np.int64), 1)
            parts += [(1, ns, est.records(2, ns, voltage=log.voltage_v[k], temperature=math.nan,
                                          current=-np.asarray(log.current_a[k], dtype=float), charge=soc * cap,
                                          capacity=cap, design_capacity=design, percentage=soc,
                                          power_supply_status=2, power_supply_health=0, power_supply_technology=3,
                                          present=1)),
                      (2, ns, cdr.FLOAT64.records(3, ns, data=soc)),
                      (3, ns, cdr.FLOAT64.records(4, ns, data=_std(run.soc_var[k]))),
                      (4, ns, cdr.FLOAT64.records(5, ns, data=np.asarray(run.v_est[k], dtype=float)))]
            # the sparse messages up to the next block's first stamp belong here
            if b < n:
                nxt = int(bs(b, b + 1, 1)[0][0])
                if np.isfinite(run.soc[b]):
                    nxt = min(nxt, max(int(np.round((t0 + t[b]) * 1e9)), 1))
                s1 = int(np.searchsorted(sp_ns, nxt, side="left"))
            else:
                s1 = len(sparse)
            for ns1, j, r in sparse[s0:s1]:
                parts.append((j, [ns1], [r]))
            s0 = s1
            yield parts
        if s0 < len(sparse):
            yield [(j, [ns1], [r]) for ns1, j, r in sparse[s0:]]

    return write_mcap_records(path, [(topic, msgtype) for topic, msgtype, _ in streams], windows(), store=ts)
