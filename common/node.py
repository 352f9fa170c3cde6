"""The node runtime: how every service joins the pipeline, written once.

A service declares its inputs, outputs and latched state in a :class:`NodeSpec` and
implements one step: the inputs of tick k in, the messages of tick k out (a
:class:`ServiceCore`). The runtime owns everything else, the same way for every service and
on any bus (Zenoh or in memory): joining inputs by tick, caching each tick's answer and
publishing it again when the tick is re-sent, realtime triggering, fetching latched state on
start and serving it, counting malformed input (the bus drops it at the edge), liveliness,
and a clean stop. An exception in a step is logged with its traceback, counted and reported
as an ``error`` event naming the service; it is never passed off as something else.

The simulator owns the clock and runs under :class:`ClockNode`: it publishes tick k, waits for
the tick-k answer (lockstep) or steps on the wall clock (realtime). The protocol is written
down in ``docs/lockstep.md``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import traceback
from collections import Counter, OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec

from . import gcpace
from . import topics as T
from .bus import BaseBus, StopFlag, TypedPublisher
from .checks import Bounds, problem
from .messages import Event

log = logging.getLogger("mazebot.node")


@dataclass(frozen=True)
class NodeSpec:
    """What a service reads, writes and keeps.

    - ``trigger``: the input that starts a tick (odometry for every service that answers
      the simulator). In realtime, each trigger message is answered at once.
    - ``joined``: inputs a tick needs, stamped like the trigger (lockstep); in realtime the
      latest one received is passed along, if any came yet.
    - ``companions``: inputs used when one stamped like the trigger came before it (the scan
      of a scan tick), in both modes; one that comes after its tick was answered is handed to
      the next step as ``late``.
    - ``outputs``: every topic the step may publish, each message routed by its type;
      ``events`` are published but never repeated on a re-sent tick.
    - ``serves``: latched state answered on request; ``fetches``: latched state asked for
      on start (the newest version among the replies).
    """

    name: str
    trigger: T.Topic
    outputs: tuple[T.Topic, ...]
    joined: tuple[T.Topic, ...] = ()
    companions: tuple[T.Topic, ...] = ()
    serves: tuple[T.Queryable, ...] = ()
    fetches: tuple[T.Queryable, ...] = ()

    @property
    def inputs(self) -> tuple[T.Topic, ...]:
        return (*self.companions, self.trigger, *self.joined)


@dataclass(frozen=True)
class Tick:
    """The inputs of one tick, by topic name."""

    stamp_ns: int
    msgs: Mapping[str, Any]
    late: tuple[Any, ...] = ()

    def __getitem__(self, name: str) -> Any:
        return self.msgs[name]

    def get(self, name: str) -> Any | None:
        return self.msgs.get(name)


class ServiceCore:
    """A service's logic, free of any bus: subclasses set :attr:`spec` and implement
    :meth:`step`; the rest has defaults."""

    spec: NodeSpec

    def step(self, tick: Tick) -> Sequence[msgspec.Struct]:
        raise NotImplementedError

    def on_error(self, tick: Tick, exc: Exception) -> Sequence[msgspec.Struct]:
        """The safe answer after :meth:`step` raised (default none: the tick stays
        unanswered and a re-sent tick tries again)."""
        return ()

    def state(self, q: T.Queryable) -> msgspec.Struct | None:
        """The latched state served on ``q`` (None: no reply yet)."""
        return None

    def restore(self, q: T.Queryable, msg: Any) -> None:
        """Latched state fetched on start."""

    def bounds(self) -> Bounds:
        """The world incoming messages must fit (default: no maze known, speeds only)."""
        return Bounds()

    def describe(self) -> str:
        """One line for the ready message."""
        return ""

    def summary(self) -> str:
        """One line on stop."""
        return ""


@dataclass(frozen=True)
class Ready:
    """A tick whose inputs are complete. ``repeat``: answered before, publish the cached
    answer again."""

    stamp_ns: int
    msgs: dict[str, Any]
    late: tuple[Any, ...] = ()
    repeat: bool = False


class Joiner:
    """Joins a spec's inputs by tick (pure: no bus, no clock)."""

    def __init__(self, spec: NodeSpec, *, lockstep: bool, keep: int = 16) -> None:
        self.trigger = spec.trigger.name
        self.joined = tuple(t.name for t in spec.joined)
        self.companions = frozenset(t.name for t in spec.companions)
        self.lockstep = lockstep
        self.keep = keep
        self.latest: dict[str, Any] = {}
        self._pending: OrderedDict[int, dict[str, Any]] = OrderedDict()
        self._extra: OrderedDict[int, dict[str, Any]] = OrderedDict()
        self._used: OrderedDict[tuple[str, int], None] = OrderedDict()
        self._answers: OrderedDict[int, Any] = OrderedDict()
        self._late: list[Any] = []
        self.late_count = 0

    def add(self, name: str, msg: Any) -> Ready | None:
        """Feed one message; returns the tick that became ready, if any."""
        stamp = int(msg.stamp_ns)
        if name in self.companions:
            self._companion(name, stamp, msg)
            return self._complete(stamp) if self.lockstep else None
        self.latest[name] = msg
        if not self.lockstep:
            if name != self.trigger:
                return None
            msgs = {k: self.latest[k] for k in self.joined if k in self.latest}
            msgs[name] = msg
            return self._ready(stamp, msgs)
        if stamp in self._answers:
            return Ready(stamp, {}, repeat=True) if name == self.trigger else None
        self._pending.setdefault(stamp, {})[name] = msg
        _trim(self._pending, self.keep)
        return self._complete(stamp)

    def _announced_missing(self, stamp: int, trigger: Any) -> bool:
        """The trigger says a companion belongs to its tick (odometry's ``with_scan``) and it
        has not come yet: the tick waits for it, in whatever order the two arrive."""
        return bool(self.companions and getattr(trigger, "with_scan", False)
                    and not self._extra.get(stamp))

    def _complete(self, stamp: int) -> Ready | None:
        """The tick ``stamp`` if the trigger and every joined input are in, and its
        announced companion too."""
        slot = self._pending.get(stamp)
        if (slot is None or self.trigger not in slot
                or not all(k in slot for k in self.joined)):
            return None
        if self._announced_missing(stamp, slot[self.trigger]):
            return None  # its companion is on the way
        del self._pending[stamp]
        return self._ready(stamp, slot)

    def _companion(self, name: str, stamp: int, msg: Any) -> None:
        if (name, stamp) in self._used:
            return  # a re-sent copy of one already used
        if stamp in self._answers:
            self.late_count += 1
            self._late.append(msg)
            self._mark_used(name, stamp)
            return
        self._extra.setdefault(stamp, {})[name] = msg
        _trim(self._extra, self.keep)

    def _ready(self, stamp: int, msgs: dict[str, Any]) -> Ready:
        for name, m in self._extra.pop(stamp, {}).items():
            msgs[name] = m
            self._mark_used(name, stamp)
        late, self._late = tuple(self._late), []
        return Ready(stamp, msgs, late)

    def _mark_used(self, name: str, stamp: int) -> None:
        self._used[(name, stamp)] = None
        _trim(self._used, self.keep * 4)

    def answered(self, stamp_ns: int, answer: Any) -> None:
        """Remember the answer published for a tick."""
        self._answers[stamp_ns] = answer
        _trim(self._answers, self.keep)
        # Older ticks can never complete now.
        for s in [s for s in self._pending if s <= stamp_ns]:
            del self._pending[s]
        for s in [s for s in self._extra if s < stamp_ns]:
            del self._extra[s]

    def cached(self, stamp_ns: int) -> Any:
        return self._answers[stamp_ns]


def _trim(d: OrderedDict[Any, Any], keep: int) -> None:
    while len(d) > keep:
        d.popitem(last=False)


@dataclass
class NodeCounters:
    ticks: int = 0
    repeats: int = 0
    errors: int = 0
    late: int = 0
    by_output: Counter[str] = field(default_factory=Counter)
    #: Input dropped by the runtime's checks, by (topic, reason).
    rejected: Counter[tuple[str, str]] = field(default_factory=Counter)


class _Runtime:
    """What answering services and the clock share: publishers by message type, latched
    state, liveliness, error reporting."""

    def __init__(self, service: ServiceCore, bus: BaseBus, *,
                 fetch_timeout_s: float = 2.0, announce: bool = True) -> None:
        self.announce = announce
        self.service = service
        self.fetch_timeout_s = fetch_timeout_s
        self.spec = service.spec
        self.bus = bus
        self.counters = NodeCounters()
        self.lockstep = True
        self._pubs: dict[type, TypedPublisher] = {}
        self._events: TypedPublisher | None = None
        self._bounds = service.bounds()
        #: Lockstep: the newest tick answered; input older than it, or more than
        #: ``max_ahead_ns`` newer, cannot belong to the pipeline's clock.
        self.current_ns: int | None = None
        self.max_ahead_ns = 1_000_000_000

    def _extra_inputs(self) -> tuple[T.Topic, ...]:
        return ()

    def _input_callback(self) -> Callable[[T.Topic, Any], None] | None:
        """Where the bus delivers decoded input (None: the inbox)."""
        return None

    def start(self) -> None:
        """Subscribe, declare publishers, fetch and serve latched state, declare the
        liveliness token."""
        spec, bus = self.spec, self.bus
        for t in self._extra_inputs():
            bus.subscribe(t)
        # Inputs are matched by stamp, in any order (odometry announces its scan), so each
        # key gets its own subscriber: only these keys are routed here, and a router's access
        # control can grant exactly them.
        bus.subscribe_many(spec.inputs, ordered=False, callback=self._input_callback())
        bus.lockstep = self.lockstep
        for t in (*spec.outputs, T.EVENTS):
            if t.type not in self._pubs:
                self._pubs[t.type] = bus.publisher(t)
                self._pubs[t.type].timing = bus.timing
        self._events = self._pubs[Event]
        for q in spec.fetches:
            msg = bus.fetch(q, timeout_s=self.fetch_timeout_s,
                            best=lambda m: getattr(m, "version", 0))
            if msg is not None:
                self.service.restore(q, msg)
        for q in spec.serves:
            # mypy cannot type a lambda with a default argument (the binding of q).
            bus.serve(q, lambda q=q: self.service.state(q))  # type: ignore[misc]
        bus.declare_alive()
        if self.announce:  # the line supervisord's logs and tests wait for
            print(f"{spec.name} ready: {self.service.describe()}", flush=True)

    def _publish(self, msgs: Sequence[msgspec.Struct]) -> list[tuple[TypedPublisher, bytes]]:
        """Publish a step's messages; returns the (publisher, bytes) of all but events."""
        sent = []
        for m in msgs:
            pub = self._pubs.get(type(m))
            if pub is None:  # a bug in the service: reported like any failing step
                self._report_error(getattr(m, "stamp_ns", 0), TypeError(
                    f"{self.spec.name} has no output for {type(m).__name__}"))
                continue
            data = pub.put(m)
            self.counters.by_output[pub.topic.name] += 1
            if pub is not self._events:
                sent.append((pub, data))
        return sent

    def accept(self, topic: T.Topic, msg: Any, *, lockstep: bool) -> bool:
        """Whether ``msg`` may reach the step; a rejected one is counted and logged, the
        first time for each topic and reason and then every 1000th."""
        why = problem(msg, self._bounds)
        reason = "out_of_range"
        if why is None and lockstep and self.current_ns is not None:
            if msg.stamp_ns < self.current_ns:
                reason, why = "stale", (f"stamped {msg.stamp_ns}, older than the current tick "
                                        f"{self.current_ns}")
            elif msg.stamp_ns > self.current_ns + self.max_ahead_ns:
                reason, why = "future", (f"stamped {msg.stamp_ns}, ahead of the clock at "
                                         f"{self.current_ns}")
        if why is None:
            return True
        self.counters.rejected[(topic.name, reason)] += 1
        n = self.counters.rejected[(topic.name, reason)]
        if n == 1 or n % 1000 == 0:
            log.warning("%s: dropped %s (%s, %d so far): %s", self.spec.name, topic.name,
                        reason, n, why)
        return False

    def _report_error(self, stamp_ns: int, exc: Exception) -> None:
        self.counters.errors += 1
        log.error("%s: step failed at tick %d (%d so far):\n%s", self.spec.name, stamp_ns,
                  self.counters.errors, "".join(traceback.format_exception(exc)))
        assert self._events is not None
        self._events.put(Event(
            stamp_ns=stamp_ns, kind="error", source=self.spec.name,
            message=f"{self.spec.name}: step failed at t={stamp_ns / 1e9:.1f}s: "
                    f"{type(exc).__name__}: {exc}"))

    def _finish(self) -> None:
        c = self.counters
        line = self.service.summary()
        checked = {f"{t}/{r}": n for (t, r), n in c.rejected.items()}
        log.info("%s: stopped after %d ticks (%d repeated, %d step errors, %d late inputs); "
                 "malformed input dropped: %s; out of range or out of step: %s%s",
                 self.spec.name, c.ticks, c.repeats, c.errors, c.late,
                 dict(self.bus.rejected) or "none", checked or "none",
                 f"; {line}" if line else "")
        if line and self.announce:
            print(line, flush=True)


class Node(_Runtime):
    """Runs a service that answers the simulator's ticks.

    :meth:`run` handles each input in the bus's thread that delivered it, one at a time
    (``inline``, the default): the step starts as soon as its tick's last input is decoded,
    with no hand-off to another thread, and on the in-memory bus a whole tick runs in the
    simulator's thread. Until :meth:`start` has fetched the latched state, input waits in the
    inbox. ``inline=False``: one thread takes input from the inbox and steps."""

    def __init__(self, service: ServiceCore, bus: BaseBus, *, lockstep: bool,
                 keep: int = 16, fetch_timeout_s: float = 2.0, announce: bool = True,
                 inline: bool = True) -> None:
        super().__init__(service, bus, fetch_timeout_s=fetch_timeout_s, announce=announce)
        self.lockstep = lockstep
        self.joiner = Joiner(service.spec, lockstep=lockstep, keep=keep)
        self.inline = inline
        self._running_inline = False  # run() with inline: the bus calls _on_input
        self._live = False  # start() is done: _on_input handles instead of queueing
        self._lock = threading.Lock()
        self._failure: BaseException | None = None

    def _input_callback(self) -> Callable[[T.Topic, Any], None] | None:
        return self._on_input if self._running_inline else None

    def _on_input(self, topic: T.Topic, msg: Any) -> None:
        """One decoded input, in the bus's thread: handled at once, or queued until the
        node is started."""
        with self._lock:
            if not self._live:
                self.bus.inbox.put((topic, msg))
                return
            try:
                self.handle(topic, msg)
            except BaseException as e:  # noqa: BLE001 - ends run(), as in the thread loop
                self._failure = e
                self._live = False

    def handle(self, topic: T.Topic, msg: Any) -> None:
        """One received message: check it, join it and, when a tick is ready, answer it."""
        if not self.accept(topic, msg, lockstep=self.lockstep):
            return
        ready = self.joiner.add(topic.name, msg)
        self.counters.late = self.joiner.late_count
        if ready is None:
            return
        if ready.repeat:
            for pub, data in self.joiner.cached(ready.stamp_ns):
                pub.put_raw(data)
            self.counters.repeats += 1
            return
        tick = Tick(ready.stamp_ns, ready.msgs, ready.late)
        tm = self.bus.timing
        if tm is not None:
            tm.mark("ready", self.spec.name, tick.stamp_ns, time.time_ns())
            t0 = time.perf_counter()
        try:
            out = self.service.step(tick)
        except Exception as e:  # noqa: BLE001 - any bug in a step: reported, never hidden
            self._report_error(tick.stamp_ns, e)
            try:
                out = self.service.on_error(tick, e)
            except Exception as e2:  # noqa: BLE001
                self._report_error(tick.stamp_ns, e2)
                out = ()
        if tm is not None:
            tm.add("step", time.perf_counter() - t0)
        sent = self._publish(out)
        if sent:
            self.joiner.answered(tick.stamp_ns, sent)
            self.counters.ticks += 1
            self.current_ns = max(self.current_ns or 0, tick.stamp_ns)

    def drain(self) -> int:
        """Handle every message already received, in this thread; how many (tests and
        single-threaded drivers use it instead of :meth:`run`)."""
        n = 0
        while True:
            try:
                topic, msg = self.bus.inbox.get_nowait()
            except queue.Empty:
                return n
            self.handle(topic, msg)
            n += 1

    def run(self, stop: StopFlag) -> int:
        """Answer ticks until ``stop``; exit code 0. What a step's handling raises outside
        the step (a bug of the runtime's) ends it."""
        with gcpace.steady():
            return self._serve(stop)

    def _serve(self, stop: StopFlag) -> int:
        self._running_inline = self.inline
        self.start()
        try:
            if not self.inline:
                for topic, msg in self.bus.messages(stop):
                    self.handle(topic, msg)
                return 0
            with self._lock:
                self.drain()  # what came while starting
                self._live = True
            while not stop.wait(0.1):
                if self._failure is not None:
                    raise self._failure
        finally:
            with self._lock:
                self._live = False  # from here on input waits in the inbox, unhandled
            self._finish()
        return 0


#: What :meth:`ClockNode.wake` puts in its inbox: no topic of the bus.
WAKE = T.Topic("wake", "", Event, "")


class ClockCore(ServiceCore):
    """The clock owner's logic (the simulator): the messages of the current tick, and one
    step that applies a command (or none) and returns the next tick's messages."""

    @property
    def stamp_ns(self) -> int:
        raise NotImplementedError

    @property
    def tick(self) -> int:
        raise NotImplementedError

    def first(self) -> Sequence[msgspec.Struct]:
        """The messages of the current tick (tick 0 on start)."""
        raise NotImplementedError

    def advance(self, command: Any | None) -> Sequence[msgspec.Struct]:
        """Apply ``command``, advance one tick; the events and the new tick's messages."""
        raise NotImplementedError

    def caught_up(self) -> Sequence[msgspec.Struct] | None:
        """Lockstep, when :meth:`ClockNode.wake` woke the loop: the messages of a tick the
        clock's time moved on to without its command (a fleet's world steps without a robot
        whose planner died), else None (a single robot's time moves only with its
        command)."""
        return None


@dataclass
class ClockCounters:
    resends: int = 0
    stale: int = 0
    overruns: int = 0


class ClockNode(_Runtime):
    """Runs the clock owner. Lockstep: publish tick k, wait for the trigger (the command)
    stamped k, advance; without one for ``resend_s`` of wall time, publish tick k again,
    byte for byte. Realtime: one tick per ``tick_s`` of wall time with the latest command."""

    def __init__(self, service: ClockCore, bus: BaseBus, *, lockstep: bool, tick_s: float,
                 resend_s: float, await_services: Sequence[str] = (),
                 await_timeout_s: float = 30.0, max_ticks: int = 0,
                 max_sim_s: float = 0.0, ack: T.Topic | None = None, ack_lag_s: float = 1.0,
                 announce: bool = True) -> None:
        super().__init__(service, bus, announce=announce)
        self.clock = service
        self.lockstep = lockstep
        self.tick_s = tick_s
        self.resend_s = resend_s
        self.await_services = tuple(await_services)
        self.await_timeout_s = await_timeout_s
        self.max_ticks = max_ticks
        self.max_sim_ns = round(max_sim_s * 1e9)
        #: Lockstep: tick k + 1 only once ``ack`` has acknowledged a tick at most
        #: ``ack_lag_s`` older than k (the recorder: what it has not written is bounded).
        self.ack = ack
        self.ack_lag_ns = round(ack_lag_s * 1e9)
        self.acked_ns = -1
        self.clock_counters = ClockCounters()
        self._cached: list[tuple[TypedPublisher, bytes]] = []

    def wake(self) -> None:
        """Have the lockstep loop look at its clock now (:meth:`ClockCore.caught_up`)."""
        self.bus.inbox.put((WAKE, None))

    def _done(self, stop: StopFlag) -> bool:
        if stop.is_set() or (self.max_ticks and self.clock.tick >= self.max_ticks):
            return True
        if self.max_sim_ns and self.clock.stamp_ns >= self.max_sim_ns:
            self._hold(stop)
            return True
        return False

    def _hold(self, stop: StopFlag) -> None:
        """Past the simulated-time limit: stop stepping, say so, keep serving until stopped
        (a stack left running does not tick and record for ever)."""
        msg = (f"{self.spec.name}: simulated-time limit {self.max_sim_ns / 1e9:g} s reached: "
               "stopped stepping")
        log.warning("%s", msg)
        if self.announce:
            print(msg, flush=True)
        assert self._events is not None
        self._events.put(Event(stamp_ns=self.clock.stamp_ns, kind="info",
                               source=self.spec.name, message=msg))
        stop.wait()

    def _extra_inputs(self) -> tuple[T.Topic, ...]:
        return () if self.ack is None else (self.ack,)

    def _acked(self) -> bool:
        return self.ack is None or self.acked_ns >= self.clock.stamp_ns - self.ack_lag_ns

    def _emit(self, msgs: Sequence[msgspec.Struct]) -> None:
        self._cached = self._publish(msgs)
        self.counters.ticks += 1

    def _advance(self, command: Any | None) -> None:
        tm = self.bus.timing
        t0 = time.perf_counter()
        try:
            msgs = self.clock.advance(command)
        except Exception as e:
            # The clock cannot go on without its world: report, then stop the process.
            self._report_error(self.clock.stamp_ns, e)
            raise
        if tm is not None:
            tm.add("step", time.perf_counter() - t0)
        self._emit(msgs)

    def run(self, stop: StopFlag) -> int:
        with gcpace.steady():
            return self._serve(stop)

    def _serve(self, stop: StopFlag) -> int:
        self.start()
        if self.await_services:
            missing = self.bus.wait_alive(self.await_services, timeout_s=self.await_timeout_s,
                                          stop=stop)
            if missing:
                log.warning("%s: still missing after %.1f s: %s; starting anyway",
                            self.spec.name, self.await_timeout_s, ", ".join(sorted(missing)))
        try:
            if self.lockstep:
                self._run_lockstep(stop)
            else:
                self._run_realtime(stop)
        finally:
            self._finish()
        return 0

    def _run_lockstep(self, stop: StopFlag) -> None:
        self._emit(self.clock.first())
        last_sent = time.monotonic()
        command: Any | None = None  # the current tick's, once it came
        waiting_ack = 0.0
        while not self._done(stop):
            try:
                topic, msg = self.bus.inbox.get(timeout=min(0.05, self.resend_s))
            except queue.Empty:
                if time.monotonic() - last_sent >= self.resend_s:
                    waiting = (f"the {self.ack.name} of a tick after "
                               f"{(self.clock.stamp_ns - self.ack_lag_ns) / 1e9:g} s"
                               if command is not None and self.ack is not None
                               else self.spec.trigger.name)
                    log.info("no %s for tick %d within %.1f s: publishing it again",
                             waiting, self.clock.tick, self.resend_s)
                    for pub, data in self._cached:
                        pub.put_raw(data)
                    self.clock_counters.resends += 1
                    last_sent = time.monotonic()
                continue
            if topic is WAKE:  # woken (wake()): the clock may have moved on without it
                moved_on = self.clock.caught_up()
                if moved_on:
                    self._emit(moved_on)
                    command = None
                    last_sent = time.monotonic()
                continue
            if self.ack is not None and topic is self.ack:
                self.acked_ns = max(self.acked_ns, msg.stamp_ns)
            elif not self.accept(topic, msg, lockstep=False):
                continue
            elif msg.stamp_ns != self.clock.stamp_ns:
                self.clock_counters.stale += 1
                continue
            else:
                command = msg
                waiting_ack = time.perf_counter()
            if command is not None and self._acked():
                if self.bus.timing is not None and self.ack is not None:
                    self.bus.timing.add("wait recorder_ack", time.perf_counter() - waiting_ack)
                self._advance(command)
                command = None
                last_sent = time.monotonic()

    def _run_realtime(self, stop: StopFlag) -> None:
        self._emit(self.clock.first())
        next_t = time.monotonic()
        while not self._done(stop):
            next_t += self.tick_s
            latest: Any | None = None
            while (left := next_t - time.monotonic()) > 0 and not stop.is_set():
                try:
                    topic, msg = self.bus.inbox.get(timeout=min(left, 0.1))
                except queue.Empty:
                    continue
                # Realtime steps on the wall clock, acknowledged or not.
                if topic is not self.ack and self.accept(topic, msg, lockstep=False):
                    latest = msg
            self._advance(latest)
            if time.monotonic() - next_t > self.tick_s:
                self.clock_counters.overruns += 1
                next_t = time.monotonic()
