"""``mazebot topic list|echo|hz`` against a running stack: a real router and a real simulator
process in realtime mode (it publishes scan and odom at 10 Hz on the wall clock, nobody
needed to answer); the tool run as the user runs it, a process joining with ``--connect``,
and the commands' functions on a session of the tools' identity. The formatting and the rate
statistics are checked on their own as well."""

from __future__ import annotations

import json
import re
import subprocess
import threading
from pathlib import Path
from typing import Any

import pytest

from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.messages import Odometry, decode
from mazebot.services.introspect import (
    echo,
    format_fields,
    format_list,
    hz,
    list_topics,
    rate_of,
    resolve_key,
)
from tests.helpers import mazebot_cmd, python_env

NS = "test"


def topic(router: str, *args: str, timeout_s: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run(mazebot_cmd("topic", *args, "--connect", router, "--namespace", NS),
                          env=python_env(), capture_output=True, text=True, timeout=timeout_s)


@pytest.fixture
def running_sim(router: str, service: Any, tmp_path: Path) -> str:
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o\n| S   G |\no---o---o\n")
    sim = service("sim", "--maze", str(maze), "--mode", "realtime", ns=NS)
    sim.wait_for_line("sim ready", timeout_s=30)
    return router


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(120)
def test_list_echo_and_hz_against_a_running_simulator(
        running_sim: str, capsys: pytest.CaptureFixture[str]) -> None:
    router = running_sim
    # As the user runs it: a process joining the stack with --connect.
    once = topic(router, "echo", "odom", "--once", "--json", "--timeout", "20")
    assert once.returncode == 0, once.stderr
    (line,) = once.stdout.splitlines()
    odom = decode(line.encode(), Odometry)
    assert (odom.x_m, odom.y_m) == (pytest.approx(0.5, abs=0.05), pytest.approx(0.5, abs=0.05))
    # The rest in this process, on a session of the tools' own identity ("topic").
    stop = StopFlag()
    with Bus(BusConfig(connect=[router], namespace=NS), "topic", connect_timeout_s=10) as bus:
        # echo, readable: field by field, "---" after each message.
        assert echo(bus, f"{NS}/odom", stop, as_json=False, once=False, count=2,
                    timeout_s=20) == 0
        out = capsys.readouterr().out
        assert out.count("\n---\n") == 2 and "frame_id: 'map'" in out, out
        # list: the keys seen, their types, the publisher alive.
        topics, alive = list_topics(bus, window_s=0.6)
        text = format_list(topics, alive, window_s=0.6)
        rows = {t.key: t for t in topics}
        assert {f"{NS}/odom", f"{NS}/scan"} <= set(rows), text
        assert rows[f"{NS}/odom"].type == "mazebot.Odometry"
        assert rows[f"{NS}/odom"].publishers == [("sim", True)], text
        assert rows[f"{NS}/scan"].count >= 3, text  # 10 Hz for 0.6 s
        assert re.search(r"^test/odom +mazebot.Odometry +\d+  sim \(alive\)$", text, re.M), text
        assert re.search(r"^alive: .*\bsim\b", text, re.M), text
        # hz: ~10 Hz on the wall clock, exactly 10 Hz in simulation time.
        # Both at once (one report each, after 1 s): the odometry on the wall clock in a
        # thread, the scan's stamps here.
        codes: list[int] = []
        wall_hz = threading.Thread(target=lambda: codes.append(hz(
            bus, f"{NS}/odom", stop, window=100, stamps=False, duration_s=1.05)))
        wall_hz.start()
        codes.append(hz(bus, f"{NS}/scan", stop, window=100, stamps=True, duration_s=1.05))
        wall_hz.join(timeout=10)
        assert codes == [0, 0]
        out = capsys.readouterr().out
    rates = [float(x) for x in re.findall(r"average rate: ([\d.]+)", out)]
    assert len(rates) == 2, out
    sim = next(r for r in rates if r == pytest.approx(10.0, rel=1e-3))  # stamps: exactly 10 Hz
    wall = rates[1 - rates.index(sim)]
    assert 5.0 < wall < 20.0, out
    assert re.search(r"min: [\d.]+s max: [\d.]+s std dev: [\d.]+s window: \d+", out), out


@pytest.mark.timeout(60)
def test_echo_times_out_with_a_clear_message_when_nothing_comes(
        router: str, capsys: pytest.CaptureFixture[str]) -> None:
    with Bus(BusConfig(connect=[router], namespace=NS), "topic", connect_timeout_s=10) as bus:
        assert echo(bus, f"{NS}/planner", StopFlag(), as_json=True, once=True,
                    timeout_s=0.3) == 1
    assert f"no message on {NS}/planner in 0.3 s" in capsys.readouterr().err


def test_keys_names_and_formatting() -> None:
    assert resolve_key("odom", "bot") == "bot/odom"
    assert resolve_key("bot/scan", "bot") == "bot/scan"
    assert resolve_key("state/maze", "bot") == "bot/state/maze"
    assert resolve_key("other/odom", "bot") == "other/odom"
    lines = format_fields({"stamp_ns": 5, "frame_id": "map", "path": [[0, 0], [1, 0]],
                           "ok": True, "nested": {"a": 1.5}})
    assert lines == ["stamp_ns: 5", "frame_id: 'map'", "path: [[0, 0], [1, 0]]", "ok: true",
                     "nested:", "  a: 1.5"]
    r = rate_of([0.0, 0.1, 0.2, 0.4])
    assert r is not None and r.window == 3
    assert r.rate_hz == pytest.approx(7.5) and (r.min_s, r.max_s) == pytest.approx((0.1, 0.2))
    assert r.std_s == pytest.approx((2 * (0.1 / 3) ** 2 + (0.2 / 3) ** 2) ** 0.5 / 3 ** 0.5)
    assert rate_of([1.0]) is None
    json.dumps(lines)
