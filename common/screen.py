"""Samples of a recording a tool should not trust, though they decode: the rules every
tool that reads a recording applies (docs/lifecycle.md, "Untrusted recordings").

The recorder records what it was sent, so a well-formed recording can hold odometry of
1e308 or a command stamped 146 years on; a plot of it dies, a rate over it reads 0 Hz, a
replay of it waits forever. A :class:`Screen` says which samples to keep and counts, per
key, those it skips: a number that is not finite or past :data:`MAX_MAGNITUDE`
(:func:`plausible`), or a stamp outside the run's time span (:func:`run_span`). Pure
functions of the samples, no I/O: :mod:`.recording` builds a Screen for a recording.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import msgspec


class Recorded(Protocol):
    """What the screen reads of a recorded message (a recording's ``BagMessage``)."""

    @property
    def topic(self) -> str: ...

    @property
    def log_time_ns(self) -> int: ...


#: A number of a decoded message (its stamp aside) past this magnitude is no measurement of
#: a maze run (a million kilometres, radians or metres per second) but a forged or corrupt
#: sample; below it, squares and sums stay finite, so a plot or a metric cannot overflow.
MAX_MAGNITUDE = 1e9
#: A stamp is in the run's span when it lies within this many interquartile ranges of the
#: quartiles of the recording's distinct stamps (Tukey's "far out" fences) ...
SPAN_FENCE_IQR = 3
#: ... widened by this much (ns), so a short recording (a tiny IQR) keeps its ends.
SPAN_MARGIN_NS = 1_000_000_000
#: Stamps the quartiles are taken from, at most (an even sample of a longer recording).
_SPAN_SAMPLE = 65_536


def plausible(msg: object) -> bool:
    """Every number in a decoded message, ``stamp_ns`` aside, finite and within
    ±:data:`MAX_MAGNITUDE` (nested structs, lists and tuples included)."""
    if not isinstance(msg, msgspec.Struct):
        return _bounded(msg)
    fields = _CHECKED.get(type(msg))
    if fields is None:
        fields = _CHECKED[type(msg)] = tuple(f for f in msg.__struct_fields__
                                             if f != "stamp_ns")
    for f in fields:
        if not _bounded(getattr(msg, f)):
            return False
    return True


#: The fields :func:`plausible` looks at, per message type.
_CHECKED: dict[type, tuple[str, ...]] = {}


def _bounded(v: object) -> bool:
    t = type(v)
    if t is float or t is int:  # the common case first: one comparison, False for NaN
        return -MAX_MAGNITUDE <= v <= MAX_MAGNITUDE  # type: ignore[operator]
    if t is str or t is bool or v is None:
        return True
    if isinstance(v, (list, tuple)):
        if v and type(v[0]) in (float, int):  # a scan's ranges, a wall grid: at C speed
            try:
                return (-MAX_MAGNITUDE <= min(v) and max(v) <= MAX_MAGNITUDE
                        and not math.isnan(sum(v)))
            except TypeError:  # not numbers all through
                pass
        for x in v:
            if not _bounded(x):
                return False
        return True
    if isinstance(v, (int, float)):  # subclasses (an IntEnum, say)
        return -MAX_MAGNITUDE <= v <= MAX_MAGNITUDE
    if isinstance(v, dict):
        return all(_bounded(x) for x in v.values())
    return plausible(v) if isinstance(v, msgspec.Struct) else True


@dataclass(frozen=True)
class Span:
    """The run's span of simulation time (ns), ends included."""

    start_ns: int
    end_ns: int

    def __contains__(self, stamp_ns: object) -> bool:
        return isinstance(stamp_ns, int) and self.start_ns <= stamp_ns <= self.end_ns

    def __str__(self) -> str:
        return f"{self.start_ns / 1e9:.3f} s to {self.end_ns / 1e9:.3f} s"


def run_span(stamps_ns: Sequence[int]) -> Span | None:
    """The span of the bulk of ``stamps_ns`` (None for none): from the lower quartile of the
    distinct stamps less :data:`SPAN_FENCE_IQR` interquartile ranges, to the upper quartile
    plus as many, each widened by :data:`SPAN_MARGIN_NS`.

    Distinct stamps, because a run has one per tick, evenly spaced, however many messages
    each tick carries (a burst of messages on a few ticks moves no quartile); every one of
    them is then well inside. A forged stamp far out is far outside, and moves no fence
    unless a quarter of the distinct stamps are forged."""
    n = len(stamps_ns)
    if not n:
        return None
    sample = sorted(set(stamps_ns[::max(1, n // _SPAN_SAMPLE)]))
    q1 = sample[(len(sample) - 1) // 4]
    q3 = sample[3 * (len(sample) - 1) // 4]
    fence = SPAN_FENCE_IQR * (q3 - q1) + SPAN_MARGIN_NS
    return Span(max(0, q1 - fence), q3 + fence)


class Screen:
    """Which decoded samples a tool keeps; counts, per key, those it skips: a number not
    :func:`plausible`, or a log time or ``stamp_ns`` outside ``span`` (None: no fence)."""

    def __init__(self, span: Span | None) -> None:
        self.span = span
        self.implausible: Counter[str] = Counter()
        self.outside: Counter[str] = Counter()

    def keep(self, record: Recorded, decoded: object = None) -> bool:
        """Whether to keep ``record`` (``decoded``: its message, None if not decoded); a
        skipped one is counted under its key."""
        if decoded is not None and not plausible(decoded):
            self.implausible[record.topic] += 1
            return False
        if self.span is not None:
            stamp = getattr(decoded, "stamp_ns", record.log_time_ns)
            if record.log_time_ns not in self.span or stamp not in self.span:
                self.outside[record.topic] += 1
                return False
        return True

    @property
    def total(self) -> int:
        return sum(self.implausible.values()) + sum(self.outside.values())

    def summary(self) -> str:
        """What was skipped, for one line ("" for nothing): how many, why, on which keys."""
        parts = []
        if self.implausible:
            magnitude = f"{MAX_MAGNITUDE:.0e}".replace("e+0", "e").replace("e+", "e")
            parts.append(f"{sum(self.implausible.values())} with a number not finite or "
                         f"past ±{magnitude} on {', '.join(sorted(self.implausible))}")
        if self.outside:
            parts.append(f"{sum(self.outside.values())} stamped outside the run's time span "
                         f"({self.span}, with margins) on {', '.join(sorted(self.outside))}")
        return "; ".join(parts)
