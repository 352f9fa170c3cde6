"""``mazebot topic list|echo|hz`` against a running stack: a real router and a real simulator
process in realtime mode (it publishes scan and odom at 10 Hz on the wall clock, nobody
needed to answer), the tools run as the user runs them, as processes joining with
``--connect``. The formatting and rate statistics are checked on their own as well."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest
from mazebot.common.messages import Odometry, decode
from mazebot.services.introspect import format_fields, rate_of, resolve_key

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


@pytest.mark.system
@pytest.mark.timeout(120)
def test_list_echo_and_hz_against_a_running_simulator(running_sim: str) -> None:
    router = running_sim
    # echo --once --json: the first odometry, the payload as it travelled.
    once = topic(router, "echo", "odom", "--once", "--json", "--timeout", "20")
    assert once.returncode == 0, once.stderr
    (line,) = once.stdout.splitlines()
    odom = decode(line.encode(), Odometry)
    assert (odom.x_m, odom.y_m) == (pytest.approx(0.5, abs=0.05), pytest.approx(0.5, abs=0.05))
    # echo, readable: field by field, "---" after each message.
    two = topic(router, "echo", f"{NS}/odom", "--count", "2", "--timeout", "20")
    assert two.returncode == 0, two.stderr
    assert two.stdout.count("\n---\n") == 2 and "frame_id: 'map'" in two.stdout, two.stdout
    # list: the keys seen, their types, the publisher alive.
    ls = topic(router, "list", "--window", "1")
    assert ls.returncode == 0, ls.stderr
    rows = {ln.split()[0]: ln for ln in ls.stdout.splitlines()[1:] if ln.startswith(NS)}
    assert {f"{NS}/odom", f"{NS}/scan"} <= set(rows), ls.stdout
    assert "mazebot.Odometry" in rows[f"{NS}/odom"] and "sim (alive)" in rows[f"{NS}/odom"]
    assert int(rows[f"{NS}/scan"].split()[2]) >= 5, ls.stdout  # ~10 in one second
    assert re.search(r"^alive: .*\bsim\b", ls.stdout, re.M), ls.stdout
    # hz: ~10 Hz on the wall clock, exactly 10 Hz in simulation time.
    rate = topic(router, "hz", "odom", "--duration", "2.2")
    assert rate.returncode == 0, rate.stderr
    rates = [float(x) for x in re.findall(r"average rate: ([\d.]+)", rate.stdout)]
    assert rates and 5.0 < rates[-1] < 20.0, rate.stdout
    assert re.search(r"min: [\d.]+s max: [\d.]+s std dev: [\d.]+s window: \d+", rate.stdout)
    sim_rate = topic(router, "hz", "scan", "--stamps", "--duration", "2.2")
    last = re.findall(r"average rate: ([\d.]+)", sim_rate.stdout)
    assert last and float(last[-1]) == pytest.approx(10.0, rel=1e-3), sim_rate.stdout


@pytest.mark.timeout(60)
def test_echo_times_out_with_a_clear_message_when_nothing_comes(router: str) -> None:
    r = topic(router, "echo", "planner", "--timeout", "0.5")
    assert r.returncode == 1 and f"no message on {NS}/planner in 0.5 s" in r.stderr, r.stderr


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
