"""A live view a user can open: ``mazebot run --view --wait-for-client`` holds the first tick
until a Foxglove client has subscribed, so the client sees the whole run from tick 0;
``--linger`` keeps the view up after the run's end; a view that could not serve fails the run
before its folder exists; the exact refusal an older client gets."""

from __future__ import annotations

import base64
import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest

from mazebot.common import frames as F
from mazebot.common.bus import StopFlag
from mazebot.common.cli import main
from mazebot.common.errors import ConfigError
from mazebot.services.launch.config import (
    load_stack_config,
    stack_plan,
    view_config,
    waiting_for_the_view,
)
from mazebot.services.launch.monitor import StackRun
from mazebot.services.launch.run import without_recorder
from mazebot.services.view.live import LiveView
from mazebot.services.view.node import build_parser, load
from mazebot.services.view.wsclient import FoxgloveClient, WsMessage
from tests.helpers import free_port, wait_until
from tests.stackcheck import REPORT_TRAVERSAL, corridor, view_program_client
from tests.test_foxglove_schemas import check_message

NS = "bot"
#: What the client must have from the first tick: scan, odometry, map and plan, as they
#: travelled and as the scene draws them.
RAW = [f"{NS}/{k}" for k in ("scan", "odom", "obstacles", "planner")]
SCENE = [f"{NS}/foxglove/{c}" for c in ("scan", "tf", "walls", "plan", "status")]
#: A bound for a failure only (a connection, an advertisement, a frame, a run's end).
WAIT_S = 60.0
#: How long the run is seen to stand still before the client joins.
HELD_S = 1.0
LINGER_S = 1.0


@pytest.fixture
def busy_port() -> Iterator[int]:
    """A loopback port something listens on (kept open: nobody can take it meanwhile)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        yield s.getsockname()[1]


def collect(client: FoxgloveClient, until: Any) -> dict[str, list[WsMessage]]:
    """The subscribed messages by topic, until ``until(message)`` (a failure after WAIT_S
    without a frame)."""
    got: dict[str, list[WsMessage]] = {}
    for m in client.messages(timeout_s=WAIT_S):
        got.setdefault(m.topic, []).append(m)
        if until(m):
            return got
    raise AssertionError(f"the run's end never came; got {({t: len(v) for t, v in got.items()})}")


def stamp(m: WsMessage) -> int:
    return int(json.loads(m.data)["stamp_ns"])


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_client_joining_later_sees_the_whole_run_and_the_view_lingers(tmp_path: Path
                                                                         ) -> None:
    """The seed run on the in-memory bus: nothing ticks while no client has subscribed; the
    client joining then gets scan, odometry, map and plan from tick 0 to the goal (all 30
    moves); the view still serves a newcomer after the run, then stops."""
    base = msgspec.structs.replace(load_stack_config(None), timeout_s=150, view_port=0,
                                   view_linger_s=LINGER_S)
    cfg = without_recorder(waiting_for_the_view(base))
    stack = StackRun(cfg, tmp_path / "run", quiet=True, bus="memory", record="summary")
    outcome: list[str] = []
    stopped: list[float] = []
    try:
        stack.start()
        view = stack.launcher.view
        assert view is not None
        watcher = threading.Thread(target=lambda: outcome.append(stack.watch(StopFlag())),
                                   daemon=True)
        watcher.start()
        assert stack.bus is not None
        wait_until(lambda: "sim" in stack.bus.alive_services(timeout_s=0.1), timeout_s=WAIT_S,
                   what="the simulator to be up, awaiting the view")
        # Nothing to wait on: what is checked is that nothing happens for a while.
        with pytest.raises(AssertionError, match="timed out"):
            wait_until(lambda: stack.first_tick_t is not None, timeout_s=HELD_S,
                       what="no tick while no client watches")
        assert "view" not in stack.bus.alive_services(timeout_s=0.1)
        with FoxgloveClient(view.url, open_timeout_s=WAIT_S) as client:
            client.wait_channels(RAW + SCENE, timeout_s=WAIT_S)
            subscribing_t = time.monotonic()
            client.subscribe(RAW + SCENE)
            got = collect(client, lambda m: m.topic == f"{NS}/foxglove/status"
                          and json.loads(m.data)["status"] == "reached")
            watcher.join(timeout=WAIT_S)
            assert outcome == ["reached"], stack.progress.message
            assert stack.first_tick_t is not None and stack.first_tick_t > subscribing_t
            # From the first tick: every raw channel's first message is tick 0's.
            for topic in RAW:
                assert stamp(got[topic][0]) == 0, (topic, stamp(got[topic][0]))
            for topic in SCENE:
                assert got[topic][0].log_time_ns == 0, topic
            statuses = [json.loads(m.data) for m in got[f"{NS}/foxglove/status"]]
            assert statuses[0]["moves"] == 0 and statuses[0]["cell"] == [0, 0]
            # ... to the end: the 30 moves of the seed's run, the robot at the goal.
            assert statuses[-1]["moves"] == len(REPORT_TRAVERSAL) - 1 == 30
            assert tuple(statuses[-1]["arrived"]) == REPORT_TRAVERSAL[-1]
            assert json.loads(got[f"{NS}/planner"][0].data)["arrived"] == [0, 0]
            # The scene's frames are in the tree its tf channel publishes.
            tf = check_message("foxglove.FrameTransforms", got[f"{NS}/foxglove/tf"][0].data)
            assert [(t.parent_frame_id, t.child_frame_id) for t in tf.transforms] == \
                list(F.TREE)
            scan = check_message("foxglove.LaserScan", got[f"{NS}/foxglove/scan"][0].data)
            assert scan.frame_id == F.SCAN

            # The run has ended: stopping it, the view lingers.
            def stop() -> None:
                t0 = time.monotonic()
                stack.stop()
                stopped.append(time.monotonic() - t0)

            stopper = threading.Thread(target=stop, daemon=True)
            stopper.start()
            wait_until(lambda: stack.launcher.last_stop.is_set() and all(
                not w.is_alive() for w in stack.launcher.workers if w.service != "view"),
                timeout_s=WAIT_S, what="the pipeline's threads to stop, the view's stop")
            with FoxgloveClient(view.url, open_timeout_s=WAIT_S) as late:
                late.wait_channels([f"{NS}/foxglove/walls"], timeout_s=WAIT_S)
                late.subscribe([f"{NS}/foxglove/walls"])
                walls = next(late.messages(timeout_s=WAIT_S, limit=1), None)
                assert walls is not None, "a client joining after the run got no walls"
            stopper.join(timeout=WAIT_S)
            assert stopped and stopped[0] >= LINGER_S, stopped
    finally:
        stack.stop()
    with pytest.raises(OSError):
        FoxgloveClient(view.url, open_timeout_s=5.0)


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(120)
def test_on_zenoh_the_view_program_holds_the_simulator_until_a_client_subscribes(
        tmp_path: Path) -> None:
    """The same through processes and a router: the view program holds its liveliness token
    until a client has subscribed, the simulator awaits it (for the run's timeout, not
    sim.toml's 30 s): the client, joining once the view says where it serves, gets the
    odometry from tick 0."""
    base = load_stack_config(None)
    cfg = waiting_for_the_view(msgspec.structs.replace(
        base, router="auto", timeout_s=90, maze=str(corridor(tmp_path)), planner="astar",
        view_port=free_port()))
    out = tmp_path / "run"
    stack = StackRun(cfg, out, quiet=True)
    try:
        stack.start()
        with view_program_client(out, timeout_s=WAIT_S) as client:
            client.wait_channels([f"{NS}/odom", f"{NS}/foxglove/tf"], timeout_s=WAIT_S)
            client.subscribe([f"{NS}/odom", f"{NS}/foxglove/tf"])
            first = {m.topic: m for m in client.messages(timeout_s=WAIT_S, limit=2)}
            assert {t: m.log_time_ns for t, m in first.items()} == {
                f"{NS}/odom": 0, f"{NS}/foxglove/tf": 0}, first
        outcome = stack.watch()
    finally:
        stack.stop()
    assert outcome == "reached", stack.progress.message
    assert "--await-timeout-s 90 --await" in (out / "supervisord.conf").read_text()


def test_the_flags_reach_the_view_and_the_simulator(tmp_path: Path) -> None:
    cfg = waiting_for_the_view(msgspec.structs.replace(
        load_stack_config(None), timeout_s=300, view_port=9123, view_linger_s=10))
    assert cfg.services[-1] == "view" and cfg.await_services[-1] == "view"
    progs = {p.name: p for p in stack_plan(cfg, tmp_path).programs}
    assert progs["view"].command[-7:] == ["--connect-timeout", "0", "--port", "9123",
                                          "--wait-for-client", "--linger", "10"]
    assert progs["view"].stopwaitsecs == 20  # the linger, then its usual 10 s to stop
    sim = progs["sim"].command
    assert sim[sim.index("--await-timeout-s"):] == [
        "--await-timeout-s", "300", "--await", *cfg.await_services]
    vcfg = view_config(cfg)
    assert (vcfg.port, vcfg.wait_for_client, vcfg.linger_s) == (9123, True, 10.0)
    args = build_parser().parse_args(["--wait-for-client", "--linger", "10", "--port", "0"])
    assert (load(args).wait_for_client, load(args).linger_s) == (True, 10.0)
    assert load(build_parser().parse_args([])).wait_for_client is False
    with pytest.raises(ConfigError, match="--linger 60: expected 0 to 50 seconds"):
        load(build_parser().parse_args(["--linger", "60"]))


@pytest.mark.parametrize("bus", ["memory", "zenoh"])
def test_a_busy_view_port_fails_the_run_before_its_folder(
        bus: str, busy_port: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)  # where a run without --out makes runs/<time>
    assert main(["run", "--bus", bus, "--view-port", str(busy_port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mazebot run: error: view: cannot serve on 127.0.0.1:{busy_port}: the "
                   "port is in use (another live view? --view-port N, or 0 for any free "
                   "port)"], err
    assert list(tmp_path.iterdir()) == []
    assert main(["run", "--bus", bus, "--view-port", str(busy_port), "--out",
                 str(tmp_path / "run")]) == 2
    assert not (tmp_path / "run").exists()
    assert main(["run", "--bus", bus, "--linger", "-1"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == \
        "mazebot run: error: --linger -1: expected 0 to 50 seconds"
    assert list(tmp_path.iterdir()) == []


def test_the_api_refuses_a_stack_toml_view_that_cannot_serve(busy_port: int,
                                                             tmp_path: Path) -> None:
    import mazebot

    base = load_stack_config(None)
    cfg = msgspec.structs.replace(base, services=[*base.services, "view"],
                                  view_port=busy_port)
    with pytest.raises(ConfigError, match=f"cannot serve on 127.0.0.1:{busy_port}"):
        mazebot.run(config=cfg, out=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_a_client_offering_only_the_older_subprotocol_gets_http_400() -> None:
    """What docs/foxglove.md says such a client gets, byte for byte."""
    view = LiveView(namespace=NS, port=0)
    try:
        for offered in ("foxglove.websocket.v1", None):
            with socket.create_connection(("127.0.0.1", view.port), timeout=WAIT_S) as s:
                key = base64.b64encode(os.urandom(16)).decode()
                s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n"
                           "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           + (f"Sec-WebSocket-Protocol: {offered}\r\n" if offered else "")
                           + "\r\n").encode())
                reply = b""
                while chunk := s.recv(4096):  # the server closes after its answer
                    reply += chunk
            assert reply == (b"HTTP/1.1 400 Bad Request\r\n\r\n"
                             b"Missing expected sec-websocket-protocol header"), reply
        with FoxgloveClient(view.url, open_timeout_s=WAIT_S) as client:  # both offered
            assert client.subprotocol == "foxglove.sdk.v1"
    finally:
        view.close()
