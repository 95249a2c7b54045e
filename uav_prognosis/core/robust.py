"""Robust admission of samples: plausibility limits, debounced conditions, a time base that cannot be fooled.

One bad sample must never change the answer.  The pieces here are shared by the
estimators (:mod:`.estimators`), the prognosis (:mod:`.prognosis`), the offline
pipeline (:mod:`.pipeline`) and both nodes:

- :class:`Plausibility`: pack voltage and current limits derived from the configured
  pack (volts per cell, C-rate).  A finite sample outside them (3.4e38 V, a 0.01 V
  dropout, 1e6 A) is not a measurement of this pack: skipped and counted.
- :class:`Debouncer`: a condition becomes true only after it has held for ``hold_s``
  and at least ``min_samples`` samples; a single sample that contradicts it neither
  raises nor clears it (the run is cleared only after the contrary held as long).
- :class:`StampGate`: integer-nanosecond stamps in, seconds on a continuous time base
  out (both nodes).  Duplicates and small steps back are skipped; a forward jump beyond
  ``forward_s`` (ArduPilot's switch from time since boot to GPS time, a long gap) re-anchors
  the time base at once, taken back if the next samples continue the old one; a jump back
  is believed only once the next samples confirm it: gaps are never integrated and a lone
  bad stamp changes nothing.
- :func:`check_time_units`: a log's ``time_s`` in ns, us or ms is recognised from the
  sample interval and the duration (and converted with a warning, or refused).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

NS_PER_S = 1_000_000_000


def _sentinels() -> frozenset:
    """Magnitudes drivers and loggers put in a field for "unknown" or "overflow": the integer
    limits UINT16 (65535), INT16 (32767 / -32768) and UINT32 / INT32 scaled to a physical unit (mV or mA
    -> 65.535, cA -> 655.35, dA -> 6553.5, raw), and float32's largest number.  As float64 (a text
    log) and as the float32 a ROS message carries (65.535 -> 65.53500366...)."""
    import struct
    raw = (65535.0, 32767.0, 32768.0, 4294967295.0, 2147483647.0)
    vals = {r / d for r in raw for d in (1.0, 10.0, 100.0, 1000.0)} | {3.4028234663852886e38}
    vals |= {struct.unpack("f", struct.pack("f", x))[0] for x in vals if x < 3.4e38}
    return frozenset(vals)


#: |value| of a sample that is a driver's marker, not a measurement (see :func:`_sentinels`)
SENTINELS = _sentinels()


@dataclass(frozen=True)
class Plausibility:
    """Limits of a physically possible sample of the configured pack."""

    v_min: float
    v_max: float
    i_max: float  # |I| above this many amperes is not this pack's current

    @classmethod
    def of(cls, battery, est) -> "Plausibility":
        cells = battery.cells
        return cls(cells * est.min_v_per_cell, cells * (battery.v_full_per_cell + est.max_v_above_full_per_cell),
                   est.max_c_rate * battery.capacity_ah)

    def why_not(self, v: float, i: float) -> str | None:
        """None if (v, i) is plausible, else the skip reason (finite values assumed)."""
        if not (self.v_min <= v <= self.v_max):
            return "implausible_voltage"
        if not (-self.i_max <= i <= self.i_max):
            return "implausible_current"
        return sentinel(v, i)

    def describe(self, cells: int, capacity_ah: float) -> str:
        return (f"plausible: {self.v_min:.2f}-{self.v_max:.2f} V ({self.v_min / cells:.2f}-{self.v_max / cells:.2f} "
                f"V/cell for {cells}S), |I| <= {self.i_max:.0f} A ({self.i_max / capacity_ah:.0f}C of "
                f"{capacity_ah:g} Ah)")


#: weight of the newest current change in :func:`current_step_var` (about the last 8 readings)
CURRENT_STEP_WEIGHT = 0.125


def current_step_var(var: float, di: float) -> float:
    """The running mean square of the current's changes between readings, updated with ``di`` [A].

    The innovation gate's uncertainty of the current at the voltage's instant: voltage and
    current are read at different instants or through different filters (a DJI log holds each
    1 Hz battery reading for ten 10 Hz rows and updates V and I in different rows), so at a
    load step the voltage can already show a current that the current reading does not yet.
    Only readings that changed count (held rows are not new readings); accepted samples only,
    so a glitch that the gate refused does not widen it for the next.
    """
    return var + CURRENT_STEP_WEIGHT * (di * di - var)


def sentinel(v: float, i: float) -> str | None:
    """"sentinel_voltage" / "sentinel_current" if the value is a driver's marker (:data:`SENTINELS`:
    65.535 A is 6C of an 11 Ah pack, inside the C-rate limit, but UINT16_MAX mA), else None.  A
    real reading of exactly such a number is rare and losing it costs one sample."""
    if (v if v >= 0.0 else -v) in SENTINELS:
        return "sentinel_voltage"
    if (i if i >= 0.0 else -i) in SENTINELS:
        return "sentinel_current"
    return None


class SpikeHold:
    """A one-sample current spike that reverts is undone; every other sample is untouched.

    A plausible current can be wrong for one sample (a 0 A dropout, a sign flip, half the value): at
    1 Hz, or while the SoC is still uncertain, its innovation passes the chi-square gate and one
    correction learns from it.  A current that jumps from the last accepted one by more than ``REL``
    of it, ``SIGMAS`` typical steps (:func:`current_step_var`) and ``ABS_C`` C while the voltage does
    not follow (it moves the way the jump drives it by less than half of ``dv_di`` x the jump,
    ``dv_di`` the resistance the gate last used; SoC and V_d cancel in one sample) is a suspect: folded
    in, but the state from before it kept and no estimate returned for it (so nothing downstream,
    the load average included, sees it).  The next usable sample decides: its current back within
    half the jump of the old one, the suspect was a spike: the state is rolled back to before it
    (``current_spike``); else a genuine step whose voltage lags (``current_unconfirmed``: its state
    stays, only its own estimate was not returned).  A load step the voltage shows (the 1 Hz Phantom 3
    logs have many) is not a suspect: no latency, nothing lost.  A pending check is not carried across
    a rebuild (state()/restore()): the suspect then stays folded in.
    """

    REL = 0.15
    SIGMAS = 3.0
    ABS_C = 0.05

    __slots__ = ("pending", "v_last")

    def __init__(self):
        self.pending = None  # (state before the suspect, its t, i; the current before it)
        self.v_last = math.nan  # the voltage of the last sample folded in

    def __deepcopy__(self, memo):  # (state(): the pending snapshot is never changed, shared)
        c = SpikeHold()
        c.pending, c.v_last = self.pending, self.v_last
        return c

    def __eq__(self, other):  # (a restored estimator's state equals the original's)
        return (isinstance(other, SpikeHold) and self.pending == other.pending
                and (self.v_last == other.v_last or (self.v_last != self.v_last and other.v_last != other.v_last)))

    __hash__ = None

    def _suspect(self, est, v: float, i: float) -> bool:
        d = i - est.i_last
        a = est.i_last if est.i_last >= 0.0 else -est.i_last
        ad = d if d >= 0.0 else -d
        if not (ad > self.REL * a and ad * ad > self.SIGMAS * self.SIGMAS * est._i_step_var
                and ad > self.ABS_C * est.battery.capacity_ah):
            return False
        if self.v_last != self.v_last:
            return False  # (no voltage yet to compare with)
        sag = (self.v_last - v) if d > 0.0 else (v - self.v_last)  # the voltage's move the way the jump drives it
        return not sag > 0.5 * est._dv_di * ad

    def update(self, est, t_s: float, v: float, i: float):
        pend = self.pending
        if pend is not None and t_s > pend[1] and math.isfinite(v) and math.isfinite(i) and \
                est.plausible(v, i) is None:
            self.pending = None
            before, th, ih, i0, v0 = pend
            if abs(i - i0) < 0.5 * abs(ih - i0):
                skipped, notices = est.skipped, est.notices
                est.restore(before)
                est.skipped, est.notices, est._spike = skipped, notices, self  # the counts since stay
                skipped["current_spike"] += 1
                self.v_last = v0
                if skipped["current_spike"] == 1:
                    est._notice(th, "current_spike", f"current {ih:.4g} A for one sample between {i0:.4g} and "
                                                     f"{i:.4g} A, the voltage did not follow: undone")
            else:
                est.skipped["current_unconfirmed"] += 1
        suspect = est.t_last is not None and math.isfinite(i) and math.isfinite(v) and self._suspect(est, v, i)
        before = est.state() if suspect else None
        v0 = self.v_last
        out = est._step(t_s, v, i)
        if out is not None:
            self.v_last = v
            if suspect:
                self.pending = (before, t_s, i, before["values"]["i_last"], v0)
                return None
        return out


class Debouncer:
    """A condition that must hold ``hold_s`` (and ``min_samples`` samples) to count; once fired it latches.

    ``update(t, cond)`` returns True at the one sample where the condition is confirmed.
    A pending run survives contrary samples until the contrary has itself held for
    ``hold_s`` (hysteresis in time): one glitch neither raises nor clears it.  ``strict``:
    the condition must hold in a row (a pack swap, a restart: one normal sample clears it).
    """

    __slots__ = ("hold_s", "min_samples", "strict", "since", "n", "off_since", "fired")

    def __init__(self, hold_s: float, min_samples: int, strict: bool = False):
        self.hold_s = float(hold_s)
        self.min_samples = int(min_samples)
        self.strict = strict  # one contrary sample clears a pending run (a change that must last in a row)
        self.reset()

    def reset(self) -> None:
        self.since: float | None = None
        self.n = 0
        self.off_since: float | None = None
        self.fired = False

    def update(self, t: float, cond: bool) -> bool:
        if self.fired:
            return False
        if cond:
            if self.since is None:
                self.since, self.n = t, 0
            self.n += 1
            self.off_since = None
            if self.n >= self.min_samples and t - self.since >= self.hold_s:
                self.fired = True
                return True
        elif self.since is not None:
            if self.strict:
                self.since, self.n, self.off_since = None, 0, None
            elif self.off_since is None:
                self.off_since = t
            elif t - self.off_since >= self.hold_s:
                self.since, self.n, self.off_since = None, 0, None
        return False

    @property
    def pending(self) -> bool:
        return self.since is not None and not self.fired


@dataclass
class StampDecision:
    """What :meth:`StampGate.admit` made of a stamp."""
    t_s: float | None  # seconds on the continuous time base; None: the sample is skipped
    reason: str = ""  # skip reason, or the kind of re-anchoring ("" for a plain sample)
    text: str = ""  # a sentence for the console and the diagnostics (re-anchoring, first skip)


class StampGate:
    """Stamps (integer ns) -> seconds on a time base that a bad stamp cannot fool.

    - ``None`` (an unset 0/0 stamp) or a stamp before ``min_ns`` (negative): skipped
      (``unset_stamp``, ``impossible_stamp``); the caller may substitute a clock.
    - a duplicate or a step back smaller than ``back_s``: skipped (``non_increasing_time``).
    - a step forward of more than ``forward_s`` (ArduPilot's switch from time since boot to
      GPS time, ~1.7e9 s; a long gap; one stamp far ahead): the time base is re-anchored at
      once (``time_jump_forward``) so that the sample follows the last one by one typical
      interval: the gap is never integrated and a clock switch loses no sample.  If one of
      the next ``confirm`` samples continues the old base instead, the jump was a lone bad
      stamp: the old base is taken back (``bad_stamp``; the sample in between kept its
      plausible re-anchored time); else the ``confirm``-th sample says ``clock_switch``.
    - a step back of ``back_s`` or more: held as a candidate and skipped
      (``time_jump_pending``) until ``confirm`` more samples follow on from it; then the
      time base restarts there (``restart``: a bag played again; the caller restarts what
      it estimates) or, with ``restart_back=False``, is re-anchored (``time_jump_back``).
      A sample that continues the old base drops the candidate (``bad_stamp``: "sec = 1").

    Every skip and re-anchoring is counted in :attr:`counts`; :attr:`missing` estimates the
    messages lost upstream from steps of several typical intervals.
    """

    def __init__(self, back_s: float = 1.0, forward_s: float = 60.0, confirm: int = 3,
                 restart_back: bool = True, min_ns: int = 0):
        self.back_ns = int(round(back_s * NS_PER_S))
        self.forward_ns = int(round(forward_s * NS_PER_S))
        self.confirm = int(confirm)
        self.restart_back = restart_back
        self.min_ns = int(min_ns)
        self.counts: dict[str, int] = {}
        #: messages estimated missing from gaps in the stamps (several typical intervals)
        self.missing = 0
        self.restart()

    def configure(self, back_s: float, forward_s: float, confirm: int) -> None:
        """New thresholds (a parameter change); the time base goes on."""
        self.back_ns = int(round(back_s * NS_PER_S))
        self.forward_ns = int(round(forward_s * NS_PER_S))
        self.confirm = int(confirm)

    def restart(self) -> None:
        """Forget the time base (the next stamp starts it at 0 s)."""
        self.origin_ns: int | None = None  # stamp that maps to offset_s
        self.offset_s = 0.0
        self.last_ns: int | None = None
        self.last_t_s: float | None = None
        self.dt_typ_s = 0.0  # typical sample interval (for the re-anchoring)
        self._cand: list[int] = []
        self._prev: tuple | None = None  # the base before a forward re-anchoring, while unconfirmed
        self._prev_n = 0

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def _t(self, ns: int) -> float:
        return self.offset_s + (ns - self.origin_ns) / NS_PER_S

    def _accept(self, ns: int) -> float:
        t = self._t(ns)
        if self.last_t_s is not None:
            dt = t - self.last_t_s
            typ = self.dt_typ_s
            if typ == 0.0:
                self.dt_typ_s = dt
            elif dt <= 1.5 * typ:  # the typical interval learns from regular steps only
                self.dt_typ_s = typ + 0.05 * (dt - typ)
            else:  # messages missing in between (a queue overflowed, a link dropped them)
                self.missing += int(dt / typ + 0.5) - 1
        self.last_ns, self.last_t_s = ns, t
        return t

    def plain(self, ns: int) -> float | None:
        """:meth:`admit`'s time for the plain case -- a stamp after the last one by at most ``forward_s``,
        nothing pending -- else None (nothing changed: call :meth:`admit`).  The same time and state as
        ``admit(ns).t_s`` there, without the decision object (once per message in the nodes)."""
        last = self.last_ns
        if last is not None and 0 < ns - last <= self.forward_ns and self._prev is None and not self._cand \
                and ns >= self.min_ns:
            return self._accept(ns)
        return None

    def admit(self, ns: int | None) -> StampDecision:
        if ns is None:
            self._count("unset_stamp")
            return StampDecision(None, "unset_stamp", "header stamp not set (0/0): skipped")
        if ns < self.min_ns:
            self._count("impossible_stamp")
            return StampDecision(None, "impossible_stamp", f"stamp {ns / NS_PER_S:.9g} s is impossible: skipped")
        if self.origin_ns is None:
            self.origin_ns = ns
            return StampDecision(self._accept(ns))
        d = ns - self.last_ns
        if 0 < d <= self.forward_ns:
            if self._cand:  # the old base goes on: the candidate was a lone outlier
                self._cand.clear()
                self._count("bad_stamp")
            if self._prev is not None:
                self._prev_n += 1
                if self._prev_n >= self.confirm:  # the forward jump is confirmed
                    self._prev = None
                    self._count("clock_switch")
                    return StampDecision(self._accept(ns), "clock_switch",
                                         f"the time base re-anchored {self.confirm} samples ago holds: "
                                         "a clock-source switch (or a gap)")
            return StampDecision(self._accept(ns))
        if self._prev is not None:
            origin, offset, last_ns = self._prev
            if 0 < ns - last_ns <= self.forward_ns:
                # the forward jump was one bad stamp: the old base goes on
                self._prev = None
                self._count("bad_stamp")
                t_prov = self.last_t_s
                self.origin_ns, self.offset_s = origin, offset
                t = self._t(ns)
                if t <= t_prov:
                    self.last_ns = last_ns
                    self._count("non_increasing_time")
                    return StampDecision(None, "non_increasing_time", "stamp back on the old base, not after the "
                                                                      "re-anchored one: skipped")
                self.last_ns, self.last_t_s = ns, t
                return StampDecision(t, "bad_stamp", "the stamp before was a lone jump forward: old time base "
                                                     "taken back")
        if -self.back_ns < d <= 0:
            self._count("non_increasing_time")
            return StampDecision(None, "non_increasing_time", "duplicate or out-of-order stamp: skipped")
        if d > 0:  # forward beyond forward_s: re-anchor now, keep the old base in case it was one bad stamp
            self._prev, self._prev_n = (self.origin_ns, self.offset_s, self.last_ns), 0
            t_first = self.last_t_s + (self.dt_typ_s or 0.0)
            self.origin_ns, self.offset_s = ns, t_first
            self.last_ns, self.last_t_s = ns, t_first
            self._cand.clear()
            self._count("time_jump_forward")
            return StampDecision(t_first, "time_jump_forward",
                                 f"stamp jumped forward {d / NS_PER_S:.6g} s (clock source switched, or a gap): "
                                 "time base re-anchored, the gap is not integrated")
        # back by back_s or more: believe it only when the following stamps go on from it
        c = self._cand
        if c and 0 < ns - c[-1] <= self.forward_ns:
            c.append(ns)
        else:
            if c:
                self._count("bad_stamp")
            c[:] = [ns]
        if len(c) <= self.confirm:
            self._count("time_jump_pending")
            return StampDecision(None, "time_jump_pending",
                                 f"stamp jumped back {-d / NS_PER_S:.6g} s: held until the next samples confirm it")
        jump_s = (c[0] - self.last_ns) / NS_PER_S
        cand = list(c)
        if self.restart_back:
            self.restart()
            self.origin_ns = cand[0]
            for x in cand:
                self._accept(x)
            self._count("restart")
            return StampDecision(self.last_t_s, "restart",
                                 f"stamp jumped back {-jump_s:.6g} s and stayed (bag restarted?): restarted")
        t_first = self.last_t_s + (self.dt_typ_s or 0.0)
        self.origin_ns, self.offset_s = cand[0], t_first
        self.last_ns, self.last_t_s = cand[0], t_first
        for x in cand[1:]:
            self._accept(x)
        self._cand = []
        self._count("time_jump_back")
        return StampDecision(self.last_t_s, "time_jump_back",
                             f"stamp jumped back {-jump_s:.6g} s and stayed: time base re-anchored")


#: (factor to seconds, unit name) tried by :func:`check_time_units`, most likely first
_UNITS = ((1.0, "s"), (1e-3, "ms"), (1e-6, "us"), (1e-9, "ns"))


def _percentile_sorted(t, q: float) -> float:
    """``numpy.percentile(t, q)`` (linear) of an increasing array, without sorting a copy."""
    x = q / 100.0 * (len(t) - 1)
    lo = int(x)
    hi = min(lo + 1, len(t) - 1)
    return float(t[lo] + (t[hi] - t[lo]) * (x - lo))


#: UNIX times of 2000-01-01 and 2100-01-01 [s]: a log's first stamp between them, in one unit, is epoch time in it
EPOCH_RANGE_S = (946684800.0, 4102444800.0)


def check_time_units(t, max_duration_s: float = 86400.0, min_dt_s: float = 1e-4,
                     max_dt_s: float = 60.0, t0: float = 0.0) -> tuple[float, str | None, str | None]:
    """(factor, warning, error) for a log's time column that should be in seconds (``t0``: the column's
    origin when ``t`` is relative to it, a log's ``t0_s``).

    Plausible in a unit: the median sample interval within [min_dt_s, max_dt_s] (10 kHz to
    one per minute) and the duration at most ``max_duration_s``.  Seconds if plausible; else
    the first other unit (ms, us, ns) that is, with a warning; else an error.  A log shorter than
    ``max_duration_s`` in the next unit is plausible in two (epoch ns at 100 Hz for 30 s reads as us at
    0.1 Hz for 8 h, ms as s): then the one in which the first stamp is a UNIX time (2000-2100) wins
    (an epoch ns column was divided by 1e6: every interval 1000 times too long, the charge counted with it);
    without one, seconds if plausible, else the unit at 1 Hz-1 kHz (relative ns at 100 Hz: ns, not us).
    """
    import numpy as np
    t = np.asarray(t, dtype=float)
    fin = np.isfinite(t)
    if not fin.all():
        t = t[fin]
    del fin
    if len(t) < 3:
        return 1.0, None, None
    # lean on logs of millions of rows: one scratch array of intervals, no copies of the times
    dt = np.diff(t)
    pos = dt > 0
    increasing = bool(pos.all())
    if not increasing:
        dt = dt[pos]
    del pos
    if not len(dt):
        return 1.0, None, None
    med = float(np.median(dt, overwrite_input=True))
    del dt
    span = float(_percentile_sorted(t, 99.5) - _percentile_sorted(t, 0.5)) if increasing else \
        float(np.percentile(t, 99.5) - np.percentile(t, 0.5))

    def ok(f):
        return min_dt_s <= med * f <= max_dt_s and span * f <= max_duration_s

    units = [u for u in _UNITS if ok(u[0])]
    if units:
        first, (lo, hi) = t0 + float(t[0]), EPOCH_RANGE_S
        # (not seconds: among the others the one at a flight log's 1 Hz-1 kHz, not one sample in 10 s)
        usual = units[0] if units[0][0] == 1.0 else next((u for u in units if 1e-3 <= med * u[0] <= 1.0), units[0])
        f, name = next((u for u in units if lo <= first * u[0] <= hi), usual)
        if f == 1.0:
            return 1.0, None, None
        return f, (f"time_s looks like {name}, not seconds (median interval {med:.6g}, span {span:.6g}"
                   f"{', the first stamp UNIX time in ' + name if len(units) > 1 and f != units[0][0] else ''}): "
                   f"converted to seconds"), None
    rate = 1.0 / med if med > 0 else math.inf
    return 1.0, None, (f"time_s: median interval {med:.6g} s ({rate:.6g} Hz) over {span:.6g} s is not a flight log "
                       f"in s, ms, us or ns (expected {1 / max_dt_s:g} Hz to {1 / min_dt_s:g} Hz, at most "
                       f"{max_duration_s:g} s)")


def clean_times(t, keep, forward_s: float = 60.0, confirm: int = 3):
    """A log's time column through the same rules as :class:`StampGate`, for whole arrays.

    ``t`` (float, any unit: the forward threshold is ``max(forward_s, 1000 x median
    interval)`` in the column's own unit, so ms or ns columns are judged before their unit
    is) and ``keep`` (rows still in play) in; returns ``(t, keep, dropped, notes)``:

    - a row not after the last kept one is dropped (``time_backwards``; a recording
      restarted in the same file is not spliced on);
    - a forward jump that the next ``confirm`` rows follow on from is a clock switch: the
      rest of the column is shifted so it continues one typical interval after the last
      row before the jump (the gap is never integrated), and a note says so;
    - a forward jump the next rows do not follow is a lone bad stamp: dropped (``bad_stamp``).

    Rows are never reordered.  Returns None when no kept row jumps forward (the caller's
    vectorised running-maximum rule then drops the rows going backwards); only logs with a
    forward jump take the row-by-row path.
    """
    import numpy as np
    n_all = len(t)
    if n_all < 2:
        return None
    d = np.diff(np.asarray(t, dtype=float))  # over all rows: a cheap, lean first look
    head = d[:200_000]
    pos = head[head > 0]
    med = float(np.median(pos)) if len(pos) else 0.0
    fwd = max(forward_s, 1000.0 * med)
    if not np.any(d > fwd):
        return None
    del d
    t = np.array(t, dtype=float)
    keep = np.array(keep, dtype=bool)
    dropped: dict[str, int] = {}
    notes: list[str] = []
    idx = np.flatnonzero(keep)
    if len(idx) < 2:
        return None
    tk = t[idx]
    gate_last = tk[0]
    shift = 0.0
    dt_typ = med
    k = 1
    n = len(idx)
    out_t = tk.copy()
    ok = np.ones(n, dtype=bool)
    while k < n:
        x = tk[k] + shift
        dd = x - gate_last
        if 0 < dd <= fwd:
            gate_last = x
            out_t[k] = x
            k += 1
            continue
        if dd <= 0:
            ok[k] = False
            dropped["time_backwards"] = dropped.get("time_backwards", 0) + 1
            k += 1
            continue
        # forward jump at k: do the next rows follow on from it?
        follow = tk[k + 1:k + 1 + confirm] + shift
        steps = np.diff(np.concatenate(([x], follow)))
        if len(follow) == confirm and np.all((steps > 0) & (steps <= fwd)):
            new_shift = shift - dd + dt_typ
            notes.append(f"time jumped forward {dd:.6g} (row {int(idx[k])}) and stayed: clock source switched? "
                         f"the time base continues after the gap, which is not integrated")
            shift = new_shift
            x = tk[k] + shift
            gate_last = x
            out_t[k] = x
            k += 1
            continue
        ok[k] = False
        dropped["bad_stamp"] = dropped.get("bad_stamp", 0) + 1
        k += 1
    t = t.copy()
    t[idx] = out_t
    keep[idx[~ok]] = False
    return t, keep, dropped, notes


def _cells_fitting(v: float, v_lo_cell: float, v_hi_cell: float) -> list[int]:
    return [n for n in range(1, 25) if v_lo_cell <= v / n <= v_hi_cell]


def check_log_plausibility(v, i, t, battery, est) -> tuple[list[str], str | None]:
    """(warnings, error) for a whole log against the pack's plausibility limits.

    Most samples outside them: the pack description (or the log's units) is wrong: an error
    with a hint (the cell counts the median voltage fits; the C-rate of the median current).
    A few: a warning each for voltage and current (the estimator skips and counts them).
    """
    import numpy as np
    pl = Plausibility.of(battery, est)
    v = np.asarray(v, dtype=float)
    i = np.asarray(i, dtype=float)
    n = len(v)
    bad_v = (v < pl.v_min) | (v > pl.v_max)
    bad_i = np.abs(i) > pl.i_max
    nv, ni = int(np.count_nonzero(bad_v)), int(np.count_nonzero(bad_i))
    cells = battery.cells
    if n and nv > 0.5 * n:
        vm = float(np.median(v))
        fits = _cells_fitting(vm, 3.3, battery.v_full_per_cell + 0.05) or \
            _cells_fitting(vm, pl.v_min / cells, pl.v_max / cells)
        hint = (f" (the median {vm:.2f} V fits " + " or ".join(f"{c}S at {vm / c:.2f} V/cell" for c in fits[:3])
                + ")") if fits else ""
        return [], (f"{nv} of {n} voltages are outside the plausible {pl.v_min:.2f}-{pl.v_max:.2f} V of a {cells}S "
                    f"pack (median {vm / cells:.2f} V/cell): wrong --cells?{hint}")
    if n and ni > 0.5 * n:
        im = float(np.median(np.abs(i)))
        return [], (f"{ni} of {n} currents exceed {pl.i_max:.0f} A ({est.max_c_rate:g}C of {battery.capacity_ah:g} Ah; "
                    f"median |I| {im:.6g} A = {im / battery.capacity_ah:.3g}C): wrong units (mA?) or --capacity-ah?")
    warns = []
    if nv:
        k = int(np.argmax(bad_v))
        warns.append(f"{nv} voltages outside the plausible {pl.v_min:.2f}-{pl.v_max:.2f} V of the {cells}S pack: "
                     f"skipped (first {float(v[k]):.6g} V at {float(t[k]):.1f} s)")
    if ni:
        k = int(np.argmax(bad_i))
        warns.append(f"{ni} currents beyond +-{pl.i_max:.0f} A ({est.max_c_rate:g}C): skipped "
                     f"(first {float(i[k]):.6g} A at {float(t[k]):.1f} s)")
    return warns, None
