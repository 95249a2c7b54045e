"""Stamps on one continuous time line across a clock-source switch (pure Python, integer ns).

ArduPilot's AP_DDS stamps its messages with the time since boot until GPS time is known, then
with UTC: one forward jump of about 1.7e9 s.  Integrating that gap would drain a Coulomb
counter and break the prognosis time axis; here a forward step of ``switch_ns`` or more is a
switch and the time line continues with the last sample period instead.  Used by both nodes
(:class:`ClockSwitch`, one stamp at a time) and by the bag reader
(:func:`continue_across_switches`, a whole array), so live and replay agree.
"""
from __future__ import annotations

import numpy as np

NS_PER_S = 1_000_000_000
DEFAULT_SWITCH_S = 1.0e6  # far longer than any flight, far shorter than boot time -> 1970 epoch


class ClockSwitch:
    """One source's stamps on a continuous time line across a clock-source switch.

    ArduPilot's AP_DDS stamps are microseconds since boot until GPS time is known, then
    UTC: one forward jump of about 1.7e9 s.  A forward step of ``switch_ns`` or more is taken
    as such a switch: later stamps are shifted back so that the gap becomes the last sample
    period, and nothing integrates it.  :meth:`map` gives the continuous stamp of a raw one,
    :meth:`commit` records a raw stamp that was used.
    """

    def __init__(self, switch_ns: int, default_dt_ns: int = NS_PER_S):
        self.switch_ns = int(switch_ns)
        self.default_dt_ns = int(default_dt_ns)
        self.offset_ns = 0
        self.switches = 0
        self.last_raw: int | None = None
        self.last_dt_ns: int | None = None

    def is_switch(self, raw_ns: int) -> bool:
        return self.last_raw is not None and raw_ns - self.last_raw >= self.switch_ns

    def map(self, raw_ns: int) -> int:
        if self.is_switch(raw_ns):
            dt = self.last_dt_ns if self.last_dt_ns else self.default_dt_ns
            return self.last_raw - self.offset_ns + dt
        return raw_ns - self.offset_ns

    def commit(self, raw_ns: int) -> bool:
        """Record a used raw stamp; True if it was a clock switch (the offset moved)."""
        switched = self.is_switch(raw_ns)
        if switched:
            dt = self.last_dt_ns if self.last_dt_ns else self.default_dt_ns
            self.offset_ns += raw_ns - self.last_raw - dt
            self.switches += 1
        elif self.last_raw is not None and raw_ns > self.last_raw:
            self.last_dt_ns = raw_ns - self.last_raw
        self.last_raw = raw_ns
        return switched

    def reset(self) -> None:
        self.offset_ns, self.last_raw, self.last_dt_ns = 0, None, None


def continue_across_switches(stamps_ns: np.ndarray, switch_ns: int = int(DEFAULT_SWITCH_S * NS_PER_S)):
    """(stamps on one continuous line, number of switches): what :class:`ClockSwitch` does per sample."""
    st = np.asarray(stamps_ns, dtype=np.int64)
    if len(st) < 2:
        return st.copy(), 0
    d = np.diff(st)
    jumps = np.flatnonzero(d >= switch_ns)
    if not len(jumps):
        return st.copy(), 0
    out = st.copy()
    for j in jumps:  # the gap becomes the previous sample period (as the node does)
        prev = int(d[j - 1]) if j > 0 and 0 < d[j - 1] < switch_ns else NS_PER_S
        out[j + 1:] -= int(d[j]) - prev
    return out, len(jumps)
