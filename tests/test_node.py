"""The node runtime and the in-memory bus, in one process: joining by tick, cached answers on
a re-sent tick, companions and late inputs, realtime triggering, latched state, malformed
input, step errors reported as error events; the memory bus's Zenoh-like semantics."""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from collections.abc import Iterator, Sequence

import msgspec
import pytest

from mazebot.common import topics as T
from mazebot.common.bus import StopFlag
from mazebot.common.membus import MemoryBus, MemoryRouter, key_matches
from mazebot.common.messages import (
    Event,
    LaserScan,
    Odometry,
    Plan,
    VelocityCommand,
    WallMap,
    decode,
    encode,
)
from mazebot.common.node import Joiner, Node, NodeSpec, ServiceCore, Tick
from tests.harness import NS, Harness
from tests.helpers import get_from

TICK_NS = 100_000_000


def odom(k: int, x: float = 0.5) -> Odometry:
    return Odometry(stamp_ns=k * TICK_NS, x_m=x, y_m=0.5, yaw_rad=0.0, v_mps=0.0, w_radps=0.0)


def plan(k: int) -> Plan:
    return Plan(stamp_ns=k * TICK_NS, status="exploring", cell=(0, 0), arrived=(0, 0),
                path=[(0, 0), (1, 0)], next_x_m=1.5, next_y_m=0.5, planner="seed")


def scan(k: int) -> LaserScan:
    return LaserScan(stamp_ns=k * TICK_NS, angle_min_rad=0.0, angle_increment_rad=1.0,
                     range_min_m=0.1, range_max_m=3.5, ranges_m=[1.0, 2.0])


class Echo(ServiceCore):
    """Answers tick k with a command whose linear speed counts the steps taken; records
    what each step saw."""

    spec = NodeSpec(name="echo", trigger=T.ODOM, joined=(T.PLANNER,), companions=(T.SCAN,),
                    outputs=(T.CMD_VEL,), serves=(T.MAP,), fetches=(T.MAP,))

    def __init__(self, *, fail_at: set[int] = frozenset(), safe: bool = False) -> None:
        self.seen: list[Tick] = []
        self.fail_at = set(fail_at)
        self.safe = safe
        self.restored: list[WallMap] = []

    def step(self, tick: Tick) -> Sequence[msgspec.Struct]:
        self.seen.append(tick)
        if tick.stamp_ns // TICK_NS in self.fail_at:
            raise ZeroDivisionError("a bug in the step")
        return [VelocityCommand(stamp_ns=tick.stamp_ns, linear_mps=float(len(self.seen)),
                                angular_radps=0.0)]

    def on_error(self, tick: Tick, exc: Exception) -> Sequence[msgspec.Struct]:
        if not self.safe:
            return ()
        return [VelocityCommand(stamp_ns=tick.stamp_ns, linear_mps=0.0, angular_radps=0.0)]

    def state(self, q: T.Queryable) -> msgspec.Struct | None:
        return self.restored[-1] if self.restored else None

    def restore(self, q: T.Queryable, msg: object) -> None:
        assert isinstance(msg, WallMap)
        self.restored.append(msg)


# ----- joining -------------------------------------------------------------------------------
def test_lockstep_waits_for_every_joined_input_of_the_tick_in_any_order() -> None:
    h = Harness(Echo())
    assert h.feed(odom(0)) == []
    assert h.feed(plan(1)) == []  # another tick's plan completes nothing
    [cmd] = h.feed(plan(0))
    assert isinstance(cmd, VelocityCommand) and cmd.stamp_ns == 0
    [cmd] = h.feed(odom(1))  # its plan came first
    assert cmd.stamp_ns == TICK_NS
    assert [t.stamp_ns for t in h.node.service.seen] == [0, TICK_NS]


def test_a_resent_tick_gets_the_cached_answer_byte_for_byte() -> None:
    h = Harness(Echo())
    [first] = h.feed(odom(0), plan(0))
    [again] = h.feed(odom(0))
    assert again == first and h.node.counters.repeats == 1
    assert len(h.node.service.seen) == 1, "a re-sent tick is not computed again"


def test_companions_join_their_own_tick_and_late_ones_go_to_the_next_step() -> None:
    svc = Echo()
    h = Harness(svc)
    h.feed(scan(0), odom(0), plan(0))
    assert svc.seen[0].get("scan") == scan(0)
    h.feed(odom(1), plan(1), scan(1))  # scan after its tick was answered: late
    assert svc.seen[1].get("scan") is None
    h.feed(scan(1))  # a re-sent copy of the late scan is not passed on twice
    h.feed(odom(2), plan(2))
    assert svc.seen[2].late == (scan(1),) and svc.seen[2].get("scan") is None
    assert h.node.counters.late == 1


def test_realtime_answers_each_trigger_with_the_latest_joined_input() -> None:
    svc = Echo()
    h = Harness(svc, lockstep=False)
    [c0] = h.feed(odom(0))  # no plan yet: answered anyway
    assert c0.stamp_ns == 0 and svc.seen[0].get("planner") is None
    h.feed(plan(0))
    [c1] = h.feed(odom(1))
    [c2] = h.feed(odom(1))  # realtime answers every trigger, even a repeated stamp
    assert svc.seen[1]["planner"] == plan(0) and c1.linear_mps == 2.0 and c2.linear_mps == 3.0


def test_joiner_forgets_ticks_older_than_the_last_answer() -> None:
    j = Joiner(Echo.spec, lockstep=True, keep=4)
    assert j.add("odom", odom(0)) is None
    ready = j.add("odom", odom(1)) or j.add("planner", plan(1))
    assert ready is not None and ready.stamp_ns == TICK_NS
    j.answered(TICK_NS, "answer")
    assert j.add("planner", plan(0)) is None, "tick 0 can never complete after tick 1"
    for k in range(2, 10):  # bounded memory
        j.add("odom", odom(k))
    assert len(j._pending) <= 4


# ----- errors, malformed input, latched state ------------------------------------------------
def test_a_step_that_raises_is_an_error_event_naming_the_service(
        caplog: pytest.LogCaptureFixture) -> None:
    h = Harness(Echo(fail_at={1}))
    h.feed(odom(0), plan(0))
    with caplog.at_level(logging.ERROR, logger="mazebot.node"):
        out = h.feed(odom(1), plan(1))
    [ev] = out
    assert isinstance(ev, Event) and ev.kind == "error" and ev.source == "echo"
    assert "ZeroDivisionError" in ev.message and ev.stamp_ns == TICK_NS
    assert "Traceback" in caplog.text and "a bug in the step" in caplog.text
    assert h.node.counters.errors == 1
    # Unanswered (no safe answer): a re-sent tick tries again, the next tick goes on.
    assert [type(m) for m in h.feed(odom(1), plan(1))] == [Event]
    [cmd] = h.feed(odom(2), plan(2))
    assert isinstance(cmd, VelocityCommand) and cmd.stamp_ns == 2 * TICK_NS


def test_a_safe_answer_after_an_error_answers_the_tick() -> None:
    h = Harness(Echo(fail_at={0}, safe=True))
    ev, cmd = h.feed(odom(0), plan(0))
    assert ev.kind == "error" and cmd.linear_mps == 0.0
    assert h.feed(odom(0)) == [cmd], "the safe answer is the tick's cached answer"


def test_malformed_input_is_counted_and_dropped_and_the_node_goes_on() -> None:
    h = Harness(Echo())
    h.probe.put_raw(T.ODOM.key(NS), b"not json")
    h.probe.put_raw(T.PLANNER.key(NS), b'{"stamp_ns": "zero"}')
    [cmd] = h.feed(odom(0), plan(0))
    assert cmd.stamp_ns == 0
    assert h.node.bus.rejected == {"odom": 1, "planner": 1}


def test_latched_state_is_fetched_on_start_and_served() -> None:
    router = MemoryRouter()
    server = MemoryBus(router, "range_detect", namespace=NS)
    old = WallMap(stamp_ns=0, width=1, height=1, cell_size_m=1.0, h_walls=[1, 1],
                  v_walls=[1, 1], version=3)
    new = msgspec.structs.replace(old, version=7)
    server.serve(T.MAP, lambda: old)
    other = MemoryBus(router, "planner", namespace=NS)
    other.serve(T.MAP, lambda: new)
    h = Harness(Echo(), router=router)
    assert h.node.service.restored == [new], "the newest version of the replies"
    server.close()
    other.close()
    assert h.probe.fetch(T.MAP) == new, "the node serves what it restored"


# ----- the memory bus ------------------------------------------------------------------------
@pytest.mark.parametrize(("expr", "key", "want"), [
    ("test/*", "test/odom", True), ("test/*", "test/state/map", False),
    ("test/**", "test/state/map", True), ("test/alive/**", "test/alive/sim", True),
    ("test/odom", "test/odom", True), ("test/odom", "test/scan", False),
    ("**", "a/b/c", True), ("test/*", "other/odom", False),
])
def test_key_expressions_match_like_zenoh(expr: str, key: str, want: bool) -> None:
    assert key_matches(expr, key) is want


def test_memory_bus_keeps_a_publishers_order_across_keys_and_carries_bytes() -> None:
    router = MemoryRouter()
    pub_bus = MemoryBus(router, "sim", namespace=NS)
    sub = MemoryBus(router, "pytest", namespace=NS)
    sub.subscribe_many((T.ODOM, T.SCAN))
    raw: list[tuple[str, bytes]] = []
    sub.subscribe_raw(f"{NS}/*", lambda k, d, ts: raw.append((k, d)))
    po, ps = pub_bus.publisher(T.ODOM), pub_bus.publisher(T.SCAN)
    sent = []
    for k in range(50):
        sent += [(T.SCAN, scan(k)), (T.ODOM, odom(k))]
        ps.put(scan(k))
        po.put(odom(k))
    got = [sub.inbox.get_nowait() for _ in range(100)]
    assert got == sent
    assert [decode(d, Odometry) for k, d in raw if k.endswith("odom")] == \
        [odom(k) for k in range(50)]


def test_memory_liveliness_appears_and_vanishes_with_the_session() -> None:
    router = MemoryRouter()
    watcher = MemoryBus(router, "pytest", namespace=NS)
    svc = MemoryBus(router, "planner", namespace=NS)
    started = threading.Event()
    missing: list[set[str]] = []

    def wait() -> None:
        started.set()
        missing.append(watcher.wait_alive(["planner"], timeout_s=10))

    t = threading.Thread(target=wait)
    t.start()
    assert started.wait(5), "waiter thread did not start"
    svc.declare_alive()
    t.join(10)
    assert missing == [set()]
    assert watcher.alive_services() == {"planner"}
    svc.close()
    assert watcher.alive_services() == set()
    assert watcher.fetch(T.MAP) is None, "nobody serves: no reply, at once"


@contextlib.contextmanager
def running_echo() -> Iterator[VelocityCommand]:
    """An :class:`Echo` node running in a thread of its own, on a memory bus; the block runs
    once it has answered tick 0 (with that answer), and the node is stopped after it."""
    router = MemoryRouter()
    node = Node(Echo(), MemoryBus(router, "echo", namespace=NS), lockstep=True, announce=False)
    probe = MemoryBus(router, "pytest", namespace=NS)
    probe.subscribe_many((T.CMD_VEL,))
    stop = StopFlag()
    t = threading.Thread(target=node.run, args=(stop,))
    t.start()
    try:
        assert probe.wait_alive(["echo"], timeout_s=10) == set(), "echo's liveliness token"
        probe.publisher(T.ODOM).put(odom(0))
        probe.publisher(T.PLANNER).put(plan(0))
        _, cmd = get_from(probe.inbox, timeout_s=10, what="the answer of tick 0")
        yield cmd
    finally:
        stop.set()
        t.join(5)
    assert not t.is_alive(), "the node did not stop within 5 s of the stop flag"


def test_node_run_stops_on_the_stop_flag() -> None:
    with running_echo() as cmd:
        assert cmd.stamp_ns == 0


class Threaded(Echo):
    """Echo that notes the thread each step runs in."""

    def __init__(self) -> None:
        super().__init__()
        self.threads: list[int] = []

    def step(self, tick: Tick) -> Sequence[msgspec.Struct]:
        self.threads.append(threading.get_ident())
        return super().step(tick)


@pytest.mark.parametrize("inline", [True, False])
def test_a_running_node_steps_in_the_thread_that_delivered_the_tick_unless_told_not_to(
        inline: bool) -> None:
    """Inline, the in-memory bus delivers in the publisher's thread, so the whole answer is
    there when the put that completed the tick returns; otherwise the node's thread steps."""
    router = MemoryRouter()
    svc = Threaded()
    node = Node(svc, MemoryBus(router, "echo", namespace=NS), lockstep=True, announce=False,
                inline=inline)
    probe = MemoryBus(router, "pytest", namespace=NS)
    probe.subscribe_many((T.CMD_VEL,))
    stop = StopFlag()
    t = threading.Thread(target=node.run, args=(stop,))
    t.start()
    try:
        assert probe.wait_alive(["echo"], timeout_s=10) == set(), "echo's liveliness token"
        for k in range(3):
            probe.publisher(T.ODOM).put(odom(k))
            probe.publisher(T.PLANNER).put(plan(k))
            _, cmd = get_from(probe.inbox, timeout_s=10, what=f"the answer of tick {k}")
            assert cmd.stamp_ns == k * TICK_NS
    finally:
        stop.set()
        t.join(5)
    here = threading.get_ident()
    assert svc.threads == ([here] * 3 if inline else [t.ident] * 3), (svc.threads, here)


def test_input_that_comes_while_a_node_starts_waits_until_its_state_is_restored() -> None:
    """The tick's inputs arrive while the node is still fetching its latched state (the
    server publishes them before it answers): the step runs once start is done, with the
    state restored."""
    class Restoring(Echo):
        def step(self, tick: Tick) -> Sequence[msgspec.Struct]:
            restored_at_step.append(len(self.restored))
            return super().step(tick)

    router = MemoryRouter()
    restored_at_step: list[int] = []
    svc = Restoring()
    node = Node(svc, MemoryBus(router, "echo", namespace=NS), lockstep=True, announce=False)
    probe = MemoryBus(router, "pytest", namespace=NS)
    probe.subscribe_many((T.CMD_VEL,))
    wall_map = WallMap(stamp_ns=0, width=1, height=1, cell_size_m=1.0, version=3,
                       h_walls=[1, 1], v_walls=[1, 1])

    def serve_map() -> WallMap:
        probe.publisher(T.ODOM).put(odom(0))
        probe.publisher(T.PLANNER).put(plan(0))
        return wall_map

    probe.serve(T.MAP, serve_map)
    stop = StopFlag()
    t = threading.Thread(target=node.run, args=(stop,))
    t.start()
    try:
        _, cmd = get_from(probe.inbox, timeout_s=10, what="the answer of tick 0")
    finally:
        stop.set()
        t.join(5)
    assert cmd.stamp_ns == 0
    assert restored_at_step == [1], "the step ran before the latched state was restored"


def test_a_controller_step_that_raises_stops_the_robot_and_blames_itself() -> None:
    """A waypoint 1e308 m away overflows the distance error to infinity: the controller's
    step raises. The runtime reports an error event naming the controller (never a watchdog
    timeout blaming stale inputs) and the controller answers the tick with a stop."""
    from mazebot.services.controller.core import ControllerConfig
    from mazebot.services.controller.node import ControllerService

    h = Harness(ControllerService(ControllerConfig()))
    [ok] = h.feed(odom(0), plan(0))
    assert isinstance(ok, VelocityCommand) and ok.linear_mps > 0
    far = msgspec.structs.replace(plan(1), next_x_m=1.7e308, next_y_m=-1.7e308)
    out = h.feed(odom(1), far)
    kinds = [(type(m).__name__, getattr(m, "kind", None)) for m in out]
    assert kinds == [("Event", "error"), ("VelocityCommand", None)], kinds
    ev, cmd = out
    assert ev.source == "controller" and "finite" in ev.message, ev.message
    assert (cmd.linear_mps, cmd.angular_radps) == (0.0, 0.0) and cmd.stamp_ns == TICK_NS
    [nxt] = h.feed(odom(2), plan(2))
    assert isinstance(nxt, VelocityCommand) and nxt.linear_mps > 0, "it goes on afterwards"


def test_lockstep_drops_input_older_than_the_current_tick_or_far_ahead_of_it() -> None:
    h = Harness(Echo())
    for k in range(6):
        h.feed(odom(k), plan(k))
    assert h.feed(odom(3), plan(3)) == [], "older than the current tick"
    assert h.feed(odom(60), plan(60)) == [], "5 s ahead of a clock that steps 0.1 s at a time"
    assert h.node.counters.rejected == {("odom", "stale"): 1, ("planner", "stale"): 1,
                                        ("odom", "future"): 1, ("planner", "future"): 1}
    [again] = h.feed(odom(5))
    assert again.stamp_ns == 5 * TICK_NS, "a re-sent current tick is still answered"
    [cmd] = h.feed(odom(6), plan(6))
    assert cmd.stamp_ns == 6 * TICK_NS


def test_speeds_no_robot_has_are_dropped_before_the_step() -> None:
    svc = Echo()
    h = Harness(svc)
    wild = msgspec.structs.replace(odom(0), v_mps=50.0)
    assert h.feed(wild, plan(0)) == []
    assert h.node.counters.rejected == {("odom", "out_of_range"): 1} and svc.seen == []


def test_a_tick_whose_odometry_announces_a_scan_waits_for_it_in_any_order() -> None:
    svc = Echo()
    h = Harness(svc)
    announced = msgspec.structs.replace(odom(0), with_scan=True)
    assert h.feed(announced, plan(0)) == [], "the announced scan has not come yet"
    [cmd] = h.feed(scan(0))
    assert cmd.stamp_ns == 0 and svc.seen[0].get("scan") == scan(0) and svc.seen[0].late == ()
    # Scan first works as before.
    [cmd] = h.feed(scan(1), msgspec.structs.replace(odom(1), with_scan=True), plan(1))
    assert svc.seen[1].get("scan") == scan(1)


def test_a_payload_over_its_topics_size_limit_is_dropped_before_decoding() -> None:
    h = Harness(Echo())
    padded = json.dumps({**json.loads(encode(plan(0))), "junk": "x" * 2_000_000}).encode()
    h.probe.put_raw(T.PLANNER.key(NS), padded)
    assert h.feed(odom(0)) == []
    assert h.node.bus.rejected_by == {(T.PLANNER.key(NS), "too_large"): 1}
    [cmd] = h.feed(plan(0))
    assert cmd.stamp_ns == 0
