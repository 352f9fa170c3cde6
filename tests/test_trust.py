"""Input nobody should trust: random and mutated payloads on every key into every service,
and forged run-ending events. In one process, on the in-memory bus (no access control
there: what the router's ACL stops is tested through a real router in test_security.py)."""

from __future__ import annotations

import json
import random
import threading
from pathlib import Path
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mazebot.common import topics as T
from mazebot.common.bus import StopFlag
from mazebot.common.config import deploy_path, load_config
from mazebot.common.mazeio import load_maze
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import Event, Plan, encode
from mazebot.common.node import Node, ServiceCore
from mazebot.services.controller.core import ControllerConfig
from mazebot.services.controller.node import ControllerService
from mazebot.services.launch.config import load_stack_config
from mazebot.services.launch.monitor import StackRun
from mazebot.services.planner.node import PlannerConfig, PlannerService
from mazebot.services.range_detect.node import RangeConfig
from mazebot.services.range_detect.node import build as build_range
from mazebot.sim.config import SimConfig
from mazebot.sim.core import Simulation
from mazebot.sim.node import clock_node
from tests.harness import NS
from tests.helpers import get_from
from tests.stackcheck import cells
from tests.test_node import odom, plan, scan

SAMPLES: dict[str, msgspec.Struct] = {
    "odom": odom(1), "scan": scan(1), "planner": plan(1),
    "obstacles": load_maze().unknown_copy().to_wallmap(stamp_ns=100_000_000, version=1),
    "cmd_vel": msgspec.convert({"stamp_ns": 100_000_000, "linear_mps": 0.1,
                                "angular_radps": 0.0}, T.CMD_VEL.type),
    "events": Event(stamp_ns=100_000_000, kind="info", source="fuzz", message="hi"),
    "recorder_ack": msgspec.convert({"stamp_ns": 0}, T.RECORDER_ACK.type),
}
EXTREMES = [0, -1, 10**30, 1.7e308, -1.7e308, 1e-320, "", "x" * 70, None, [], {}, True,
            [[1e9, -1e9]], 2**62 + 1]


def mutations(rng: random.Random, base: dict[str, Any]) -> dict[str, Any]:
    """A valid message's fields with some replaced by extreme values, removed, or joined by
    unknown ones."""
    out = dict(base)
    for _ in range(rng.randint(1, 3)):
        key = rng.choice(list(out) or ["x"])
        roll = rng.random()
        if roll < 0.6:
            out[key] = rng.choice(EXTREMES)
        elif roll < 0.8:
            out.pop(key, None)
        else:
            out[f"junk{rng.randint(0, 9)}"] = "x" * rng.choice([1, 5000])
    return out


def payloads(seed: int, n: int) -> list[tuple[str, bytes]]:
    rng = random.Random(seed)
    out: list[tuple[str, bytes]] = []
    for _ in range(n):
        name = rng.choice(list(SAMPLES))
        raw = json.loads(encode(SAMPLES[name]))
        kind = rng.random()
        if kind < 0.15:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
        elif kind < 0.25:
            data = b"[" * rng.randint(1, 2000)
        else:
            data = json.dumps(mutations(rng, raw)).encode()
        out.append((name, data))
    return out


def _services() -> dict[str, ServiceCore]:
    maze = load_maze()
    return {
        "range_detect": build_range(RangeConfig(sensing="lidar"), maze),
        "planner": PlannerService(PlannerConfig(), maze),
        "controller": ControllerService(ControllerConfig()),
    }


@pytest.mark.parametrize("name", ["range_detect", "planner", "controller"])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_random_and_mutated_payloads_never_crash_a_service_and_are_all_counted(
        name: str, seed: int) -> None:
    print(f"fuzz seed {seed}")
    router = MemoryRouter()
    service = _services()[name]
    node = Node(service, MemoryBus(router, name, namespace=NS), lockstep=True, announce=False)
    node.start()
    fuzzer = MemoryBus(router, "fuzz", namespace=NS)
    sent: dict[str, int] = {}
    for topic_name, data in payloads(seed, 40):
        topic = T.BY_NAME[topic_name]
        fuzzer.put_raw(topic.publish_key(NS, "fuzz"), data)
        sent[topic_name] = sent.get(topic_name, 0) + 1
        node.drain()  # no exception may escape a service
    bus = node.bus
    for t in service.spec.inputs:
        got = bus.received[t.name] + bus.rejected[t.name]
        assert got == sent.get(t.name, 0), (t.name, got, sent)
    # Every accepted input was either stepped, joined or dropped by a counted check.
    assert node.counters.errors == 0 or name == "controller", node.counters


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_random_and_mutated_commands_never_crash_the_simulator(seed: int) -> None:
    print(f"fuzz seed {seed}")
    router = MemoryRouter()
    cfg = load_config(deploy_path("sim.toml"), SimConfig)
    stop = StopFlag()
    with Simulation(load_maze(), cfg) as sim:
        node = clock_node(sim, MemoryBus(router, "sim", namespace=NS), announce=False)
        node.resend_s = 0.05
        errors: list[BaseException] = []

        def run() -> None:
            try:
                node.run(stop)
            except BaseException as e:  # noqa: BLE001 - the test's verdict
                errors.append(e)

        t = threading.Thread(target=run)
        t.start()
        fuzzer = MemoryBus(router, "fuzz", namespace=NS)
        fuzzer.subscribe(T.ODOM)
        assert fuzzer.wait_alive(["sim"], timeout_s=20) == set(), "the simulator's token"
        batch = [(n, d) for n, d in payloads(seed, 60) if n in ("cmd_vel", "recorder_ack")]
        for topic_name, data in batch:
            fuzzer.put_raw(T.BY_NAME[topic_name].publish_key(NS, "fuzz"), data)
        # A valid command for the current tick still steps the simulator afterwards.
        now = sim.stamp_ns
        fuzzer.publisher(T.CMD_VEL).put(msgspec.structs.replace(SAMPLES["cmd_vel"],
                                                                stamp_ns=now))
        stepped = False
        for _ in range(1000):
            _, o = get_from(fuzzer.inbox, timeout_s=10, what="odometry after the fuzzing")
            if o.stamp_ns > now:
                stepped = True
                break
        stop.set()
        t.join(10)
    assert not errors, errors
    assert stepped, "a valid command after the fuzzing did not step the simulator"
    bus = node.bus
    n_cmd = sum(1 for n, _ in batch if n == "cmd_vel") + 1
    assert bus.received["cmd_vel"] + bus.rejected["cmd_vel"] == n_cmd


# ----- forged run-ending events --------------------------------------------------------------
class _Forger:
    """Sends forged events once the run is a few cells in."""

    def __init__(self, router: MemoryRouter) -> None:
        self.rogue = MemoryBus(router, "rogue", namespace="bot")
        self.as_planner = MemoryBus(router, "planner", namespace="bot")
        self.done = False

    def maybe_forge(self, stamp_ns: int) -> None:
        if self.done or stamp_ns < 5_000_000_000:
            return
        self.done = True
        ev = Event(stamp_ns=stamp_ns, kind="goal_reached", source="rogue", message="forged")
        self.rogue.publisher(T.EVENTS).put(ev)  # not the owner's: ignored
        self.rogue.publisher(T.EVENTS).put(msgspec.structs.replace(ev, source="planner"))
        # On the planner's own key (possible here, no ACL in memory): the robot is not at
        # the goal, which the simulator's pose shows.
        self.as_planner.publisher(T.EVENTS).put(msgspec.structs.replace(ev, source="planner"))
        collision = Event(stamp_ns=stamp_ns, kind="collision", source="planner",
                          message="forged collision")
        self.as_planner.publisher(T.EVENTS).put(collision)  # only the simulator's count


@pytest.mark.timeout(120)
def test_forged_run_ending_events_change_nothing(tmp_path: Path) -> None:
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o---o---o\n| S           G |\no---o---o---o---o\n")
    cfg = msgspec.structs.replace(load_stack_config(None), timeout_s=120, maze=str(maze))
    stack = StackRun(cfg, tmp_path / "forged", quiet=True, bus="memory")
    forger = _Forger(stack.launcher.router)
    watcher = MemoryBus(stack.launcher.router, "watcher", namespace="bot")
    watcher.subscribe_raw("bot/planner", lambda k, d, ts: forger.maybe_forge(
        json.loads(d)["stamp_ns"]))
    outcome = stack.execute()
    s = stack.finish(figures=False).as_dict()
    assert forger.done, "the forger never sent its events"
    assert outcome == "reached" and s["collisions"] == 0, s["message"]
    assert cells(s["traversed"]) == [(0, 0), (1, 0), (2, 0), (3, 0)]
    assert s["ignored_events"] == 3, s  # not the owner's twice, not at the goal once


@pytest.mark.timeout(60)
def test_the_simulator_stops_stepping_at_its_simulated_time_limit_and_says_so(
        tmp_path: Path) -> None:
    """A stack left running does not tick and record for ever."""
    from mazebot.services.launch.summary import read_run

    cfg = msgspec.structs.replace(load_stack_config(None), timeout_s=60, max_sim_s=3.0)
    stack = StackRun(cfg, tmp_path / "limit", quiet=True, bus="memory")
    outcome = stack.execute()
    assert outcome == "timeout" and "simulated-time limit 3s" in stack.progress.message
    rec = read_run([tmp_path / "limit" / "run.mcap"], "bot")
    assert max(o.stamp_ns for o in rec.odoms) == 3_000_000_000, "stepped past the limit"
    said = [e for e in rec.events if e.kind == "info" and e.source == "sim"]
    assert said and "stopped stepping" in said[0].message, rec.events


class _FuturePlanner:
    """Puts, once the run is a few cells in, one plan stamped far in the future on the
    planner's own key (what a valid credential could send)."""

    def __init__(self, router: MemoryRouter) -> None:
        self.as_planner = MemoryBus(router, "planner", namespace="bot")
        self.done = False

    def maybe_forge(self, plan: dict[str, object]) -> None:
        if self.done or int(plan["stamp_ns"]) < 5_000_000_000:  # type: ignore[call-overload]
            return
        self.done = True
        forged = msgspec.convert(plan, Plan)
        self.as_planner.publisher(T.PLANNER).put(msgspec.structs.replace(
            forged, stamp_ns=10**15, arrived=(0, 0), status="reached"))


@pytest.mark.timeout(120)
def test_a_plan_stamped_in_the_future_changes_neither_outcome_nor_time(tmp_path: Path) -> None:
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o---o---o\n| S           G |\no---o---o---o---o\n")
    cfg = msgspec.structs.replace(load_stack_config(None), timeout_s=120, maze=str(maze))
    results = []
    for name in ("plain", "forged"):
        stack = StackRun(cfg, tmp_path / name, quiet=True, bus="memory")
        forger = _FuturePlanner(stack.launcher.router)
        if name == "forged":
            watcher = MemoryBus(stack.launcher.router, "watcher", namespace="bot")
            watcher.subscribe_raw("bot/planner", lambda k, d, ts, f=forger: f.maybe_forge(
                json.loads(d)))
        assert stack.execute() == "reached", stack.progress.message
        results.append((stack.finish(figures=False), stack.progress.ignored_messages,
                        forger.done))
    (plain, none_ignored, _), (forged, ignored, sent) = results
    assert sent, "the forger never sent its plan"
    assert (forged.outcome, forged.sim_time_s, forged.traversed) == \
        (plain.outcome, plain.sim_time_s, plain.traversed)
    assert (none_ignored, ignored) == (0, 1)
