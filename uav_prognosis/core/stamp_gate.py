"""The stamp gate both nodes put in front of their stage: duplicate, out-of-order, jump back.

Stamps are integer nanoseconds (``builtin_interfaces/Time`` as ``sec * 10**9 + nanosec``), so
differences are exact.  :meth:`StampGate.check` classifies a stamp against the last accepted
one without changing anything; :meth:`StampGate.accept` records it (the first accepted stamp
is the stage's time origin, ``t0_ns``); :meth:`StampGate.restart` forgets both.
"""
from __future__ import annotations

OK = "ok"
STALE = "stale"  # equal to or older than the last accepted stamp, by less than the jump threshold
JUMP_BACK = "jump_back"  # older by the jump threshold or more: the source restarted (a bag replayed)


class StampGate:
    def __init__(self, jump_back_ns: int):
        self.jump_back_ns = int(jump_back_ns)
        self.t0_ns: int | None = None
        self.last_ns: int | None = None

    def check(self, stamp_ns: int) -> str:
        last = self.last_ns
        if last is None or stamp_ns > last:
            return OK
        return JUMP_BACK if last - stamp_ns >= self.jump_back_ns else STALE

    def back_s(self, stamp_ns: int) -> float:
        """How far a stamp lies before the last accepted one [s]."""
        return (self.last_ns - stamp_ns) / 1e9 if self.last_ns is not None else 0.0

    def origin(self, stamp_ns: int) -> int:
        """The time origin, set by the first stamp it is asked for."""
        if self.t0_ns is None:
            self.t0_ns = stamp_ns
        return self.t0_ns

    def rel_s(self, stamp_ns: int) -> float:
        """Seconds since the origin (exact integer difference, then one division)."""
        return (stamp_ns - self.origin(stamp_ns)) / 1e9

    def accept(self, stamp_ns: int) -> None:
        self.last_ns = stamp_ns

    def restart(self) -> None:
        self.t0_ns = None
        self.last_ns = None
