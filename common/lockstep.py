"""Joining a service's inputs by tick.

In **lockstep** every service answers tick k (stamp k) exactly once, when all its required
inputs stamped k have arrived; when an input for an already answered tick arrives again (the
simulator re-sends a tick nobody answered, e.g. after a service restart), the cached answer
is published again instead of computing a second, different one.

In **realtime** the service answers each ``trigger`` message with the latest of the others.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Ready:
    """Inputs complete for one tick. ``repeat`` is True when this tick was answered before:
    publish :meth:`TickJoiner.cached` again."""

    stamp_ns: int
    inputs: dict[str, Any]
    repeat: bool = False


class TickJoiner:
    """Collects messages (each with ``stamp_ns``) of the ``required`` topics."""

    def __init__(self, required: Sequence[str], *, lockstep: bool = True,
                 trigger: str | None = None, optional: Sequence[str] = (),
                 keep: int = 16) -> None:
        self.required = tuple(required)
        self.optional = tuple(optional)
        self.lockstep = lockstep
        self.trigger = trigger or self.required[0]
        self.keep = keep
        self._pending: OrderedDict[int, dict[str, Any]] = OrderedDict()
        self._answers: OrderedDict[int, Any] = OrderedDict()
        self.latest: dict[str, Any] = {}

    def add(self, name: str, msg: Any) -> Ready | None:
        """Feed one message; returns the tick that became ready, if any."""
        self.latest[name] = msg
        stamp = int(msg.stamp_ns)
        if not self.lockstep:
            if name != self.trigger or any(r not in self.latest for r in self.required):
                return None
            return Ready(stamp, {k: self.latest[k] for k in (*self.required, *self.optional)
                                 if k in self.latest})
        if name not in self.required:
            return None
        if stamp in self._answers:
            return Ready(stamp, {}, repeat=True) if name == self.trigger else None
        slot = self._pending.setdefault(stamp, {})
        slot[name] = msg
        while len(self._pending) > self.keep:
            self._pending.popitem(last=False)
        if all(r in slot for r in self.required):
            del self._pending[stamp]
            inputs = dict(slot)
            for k in self.optional:
                if k in self.latest:
                    inputs[k] = self.latest[k]
            return Ready(stamp, inputs)
        return None

    def answered(self, stamp_ns: int, answer: Any) -> None:
        """Remember the answer published for a tick (bytes, usually)."""
        self._answers[stamp_ns] = answer
        while len(self._answers) > self.keep:
            self._answers.popitem(last=False)
        # Older pending ticks can never complete now.
        for s in [s for s in self._pending if s <= stamp_ns]:
            del self._pending[s]

    def cached(self, stamp_ns: int) -> Any:
        return self._answers[stamp_ns]
