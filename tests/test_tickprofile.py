"""The profile of ``mazebot bench stack --profile``: the runtime's timings written and read
back, and a tick's segments adding up to the tick."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mazebot.common import timing
from mazebot.common import topics as T
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import Odometry, VelocityCommand
from mazebot.services.launch import tickprofile

TICK = 100_000_000


def test_timing_is_off_unless_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(timing.ENV, raising=False)
    assert MemoryBus(MemoryRouter(), "sim").timing is None


def test_published_and_received_messages_are_timed_and_written(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(timing.ENV, str(tmp_path))
    router = MemoryRouter()
    sim, ctl = MemoryBus(router, "sim"), MemoryBus(router, "controller")
    monitor = MemoryBus(router, "run")  # not on the tick's path: never timed
    assert monitor.timing is None
    ctl.subscribe(T.ODOM)
    pub = sim.publisher(T.ODOM)
    pub.timing = sim.timing
    for k in range(3):
        pub.put(Odometry(stamp_ns=k * TICK, x_m=0.5, y_m=0.5, yaw_rad=0.0))
    pub.put_raw(pub.put(Odometry(stamp_ns=3 * TICK, x_m=0.5, y_m=0.5, yaw_rad=0.0)))
    paths = timing.dump_all()
    assert sorted(p.name.split(".")[0] for p in paths) == ["controller", "sim"]
    got = tickprofile.load(tmp_path)
    assert got["sim"].sent["odom"] == 5  # the re-sent bytes counted too
    assert {s for (ev, _t, s) in got["controller"].first if ev == "recv"} == {
        k * TICK for k in range(4)}
    assert got["controller"].phases["decode odom"][1] == 5
    data = json.loads(paths[0].read_text())
    assert data["cpu_s"] >= 0 and data["marks"]


def _timings(ticks: int) -> dict[str, tickprofile.ServiceTiming]:
    """A lockstep run's instants (ns), 1 ms per segment, the recorder left out."""
    st = {s: tickprofile.ServiceTiming(s) for s, _ in tickprofile.CHAIN}
    t = 0
    for k in range(ticks + 1):
        s = k * TICK
        st["sim"].first[("sent", "scan", s)] = t
        st["sim"].first[("sent", "odom", s)] = t
        if k == ticks:
            break
        for svc, topic in tickprofile.CHAIN[1:]:
            st[svc].recv[s] = {"odom": t + 500_000, "x": t + 1_000_000}
            st[svc].first[("ready", svc, s)] = t + 2_000_000
            st[svc].first[("sent", topic, s)] = t + 3_000_000
            t += 3_000_000
        st["sim"].first[("recv", "cmd_vel", s)] = t + 1_000_000
        t += 2_000_000
    return st


def test_a_ticks_segments_add_up_to_the_tick() -> None:
    seg = tickprofile.segments(_timings(3), tick_ns=TICK)
    assert seg["tick"] == [11.0, 11.0, 11.0]
    parts = [name for name in seg if name != "tick"]
    assert parts[:3] == ["hop to range_detect", "range_detect hand-off",
                         "range_detect step and publish"]
    for i in range(3):
        assert sum(seg[n][i] for n in parts) == pytest.approx(seg["tick"][i])
    assert seg["hop to planner"] == [1.0] * 3  # from the put to the last input's arrival
    assert tickprofile.scan_to_cmd_ms(_timings(3)) == [10.0] * 3
    lines = tickprofile.report(_timings(3), tick_ns=TICK)
    assert lines[0].startswith("tick critical path over 3 ticks: mean 11.00 ms")


def test_topics_declare_their_encoding_and_quality_of_service() -> None:
    assert T.ODOM.encoding == "application/json;mazebot.Odometry"
    assert T.CMD_VEL.priority == T.EVENTS.priority == "interactive_high"
    assert T.CMD_VEL.express and T.EVENTS.express
    assert [t.name for t in T.TOPICS if t.droppable] == ["scan"]
    assert VelocityCommand.__name__ in T.CMD_VEL.encoding
