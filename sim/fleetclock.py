"""The fleet's clock: one :class:`~.fleet.FleetSimulation` world, one lockstep clock per
robot, each under its robot's namespace (``bot1/odom``, ``bot2/odom``, ...).

Each robot's clock is the single robot's :class:`~mazebot.common.node.ClockNode` (resend,
stale commands, the awaited services of its namespace, all as for one robot). What is
shared is the world: a robot's command for tick k is handed to :class:`SharedWorld`, and
the world steps to k + 1 once every robot's command for k is in. The robot whose command
completes the tick steps the world, under the world's lock (pybullet calls never overlap),
and every clock then publishes its robot's tick k + 1.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence

import msgspec

from mazebot.common import topics as T
from mazebot.common.messages import Event, VelocityCommand
from mazebot.common.node import ClockCore, NodeSpec

from .fleet import FleetSimulation

log = logging.getLogger("mazebot.sim")

SPEC = NodeSpec(name="sim", trigger=T.CMD_VEL, outputs=(T.SCAN, T.ODOM, T.EVENTS),
                serves=(T.MAZE,))


class SharedWorld:
    """The fleet's world and the barrier of its ticks.

    A robot whose command has not come while the others waited ``absent_s`` of wall time
    for it (its controller or planner died) is **absent**: the world steps without it (its
    watchdog stops it) and waits for it no more; its robot stays in the world, and the
    coordinator's rule for a robot that does not arrive takes over."""

    def __init__(self, sim: FleetSimulation, *, absent_s: float = 5.0) -> None:
        self.sim = sim
        self.absent_s = absent_s
        self._cond = threading.Condition()
        self._commands: dict[int, VelocityCommand | None] = {}
        self.absent: set[int] = set()
        self.stopped = False
        self._ready: set[int] = set()
        #: Robot -> how to wake its clock (ClockNode.wake): a robot stepped without is
        #: told at once, so its tick goes out without waiting for its clock's next poll.
        self.wakers: dict[int, Callable[[], None]] = {}

    def ready(self, k: int, *, timeout_s: float = 60.0) -> None:
        """Robot ``k``'s clock is about to publish tick 0: wait until every robot's is (each
        clock awaits its own services first), so the robots' first ticks come together."""
        with self._cond:
            self._ready.add(k)
            self._cond.notify_all()
            self._cond.wait_for(lambda: len(self._ready) == self.sim.n or self.stopped,
                                timeout=timeout_s)

    def advance(self, k: int, command: VelocityCommand | None) -> list[Event]:
        """Robot ``k``'s command for the current tick; returns once the world has stepped
        (the collision and contact events of that step involving robot ``k``)."""
        with self._cond:
            tick = self.sim.tick
            self._commands[k] = command
            self.absent.discard(k)
            everyone = set(range(self.sim.n))
            while self.sim.tick == tick and not self.stopped:
                if set(self._commands) >= everyone - self.absent:
                    self._step()
                    break
                if self._cond.wait_for(lambda: self.sim.tick != tick or self.stopped,
                                       timeout=self.absent_s):
                    break
                gone = everyone - set(self._commands) - self.absent
                self.absent |= gone
                log.warning("no command from %s for tick %d within %.1f s: stepping "
                            "without it", ", ".join(self.sim.names[j] for j in sorted(gone)),
                            tick, self.absent_s)
            return list(self.sim.events_of[k])

    def _step(self) -> None:
        for j, cmd in sorted(self._commands.items()):
            if cmd is not None:
                self.sim.apply_command(j, cmd.linear_mps, cmd.angular_radps)
        self._commands = {}
        self.sim.step_tick()
        self._cond.notify_all()
        for j in self.absent:
            waker = self.wakers.get(j)
            if waker is not None:
                waker()

    def stop(self) -> None:
        with self._cond:
            self.stopped = True
            self._cond.notify_all()


class RobotClock(ClockCore):
    """Robot ``k``'s view of the shared world as its pipeline's clock: its scan (when one
    is due) and odometry each tick."""

    spec = SPEC

    def __init__(self, world: SharedWorld, k: int) -> None:
        self.world = world
        self.k = k
        self._info = world.sim.maze.to_info()
        #: The tick whose messages were published last.
        self._sent = -1

    @property
    def stamp_ns(self) -> int:
        return self.world.sim.stamp_ns

    @property
    def tick(self) -> int:
        return self.world.sim.tick

    def first(self) -> Sequence[msgspec.Struct]:
        sim = self.world.sim
        if sim.tick == 0:
            self.world.ready(self.k)
        with self.world._cond:
            self._sent = sim.tick
            if not sim.scan_due():
                return [sim.odometry(self.k)]
            odom = msgspec.structs.replace(sim.odometry(self.k), with_scan=True)
            return [sim.scan(self.k), odom]

    def advance(self, command: VelocityCommand | None) -> Sequence[msgspec.Struct]:
        events = self.world.advance(self.k, command)
        return [*events, *self.first()]

    def caught_up(self) -> Sequence[msgspec.Struct] | None:
        """The world stepped without this robot (absent: no command came): its tick is
        published all the same, so its sensing and the others' planners go on with it."""
        with self.world._cond:
            if self.k not in self.world.absent or self.world.sim.tick == self._sent:
                return None
        return self.first()

    def state(self, q: T.Queryable) -> msgspec.Struct | None:
        return self._info

    def describe(self) -> str:
        return f"{self.world.sim.names[self.k]} of {self.world.sim.n} in one world"
