"""The live view (``mazebot view``, ``mazebot run --view``): the stack with the view on, a
WebSocket client connecting the way the Foxglove app does, the scene decoded with Foxglove's
official schemas while the robot moves; the traversal unchanged; drop, never block; bad
input; loopback only without TLS."""

from __future__ import annotations

import base64
import json
import re
import threading
from pathlib import Path
from typing import Any

import msgspec
import pytest
from google.protobuf import descriptor_pb2

from mazebot.common.bus import StopFlag
from mazebot.common.errors import ConfigError
from mazebot.common.messages import Odometry, encode
from mazebot.services.launch.config import load_stack_config
from mazebot.services.launch.monitor import StackRun
from mazebot.services.launch.summary import read_run, recordings, traversal
from mazebot.services.recorder.foxglove import CHANNELS, channel_schema
from mazebot.services.view.live import LiveView
from mazebot.services.view.node import ViewConfig, cli, parse_listen, tls_files
from mazebot.services.view.wsclient import FoxgloveClient
from tests.helpers import free_port, wait_until
from tests.stackcheck import (
    REPORT_TRAVERSAL,
    corridor,
    finish_along_the_corridor,
    view_program_client,
)
from tests.test_foxglove_channels import layout_topics
from tests.test_foxglove_schemas import check_message

NS = "bot"
ARRIVED = 8
SCENE = [f"{NS}/foxglove/{c}" for c in ("walls", "robot", "tf", "scan", "plan", "status")]
#: How long a wait on an event (a connection, an advertisement, a frame, a count) may take
#: before the test fails: a bound for a failure only, far above what a loaded machine needs.
WAIT_S = 60.0


@pytest.mark.timeout(120)
def test_a_foxglove_client_watches_the_run_live_and_the_run_is_unchanged(tmp_path: Path
                                                                         ) -> None:
    """The seed run with the view on, watched until the robot has reached ARRIVED cells:
    the client decodes the scene meanwhile, and the run went exactly as the seed's
    (docs/seed.md#figures-reproduced)."""
    cfg = msgspec.structs.replace(load_stack_config(None), timeout_s=120, view_port=0)
    cfg = msgspec.structs.replace(cfg, services=[*cfg.services, "view"])
    stack = StackRun(cfg, tmp_path / "run", quiet=True, bus="memory")
    outcome: list[str] = []
    try:
        stack.start()
        # The first ARRIVED cells of the seed's run: enough to watch, short to test.
        watcher = threading.Thread(target=lambda: outcome.append(
            stack.watch(StopFlag(), until_arrived=ARRIVED)), daemon=True)
        watcher.start()
        with FoxgloveClient(f"ws://127.0.0.1:{stack.launcher.view.port}",
                            open_timeout_s=WAIT_S) as client:
            assert client.subprotocol == "foxglove.sdk.v1"
            client.wait_channels(SCENE, timeout_s=WAIT_S)
            assert client.server_info["name"] == "mazebot"
            assert "time" in client.server_info["capabilities"]
            for topic in SCENE:  # each advertised with the schema the recording has
                ch, s = client.channels[topic], channel_schema(topic.removeprefix(f"{NS}/"))
                assert (ch["schemaName"], ch["encoding"], ch["schemaEncoding"]) == (
                    s.name, s.message_encoding, s.encoding), topic
                if s.encoding == "protobuf":
                    fds = descriptor_pb2.FileDescriptorSet.FromString(
                        base64.b64decode(ch["schema"]))
                    assert s.name.split(".")[1] in {m.name for f in fds.file
                                                    for m in f.message_type}
            client.subscribe(SCENE)
            got: dict[str, list[Any]] = {t: [] for t in SCENE}
            for m in client.messages(timeout_s=WAIT_S, limit=2000):  # ends on a silent WAIT_S
                if m.topic.endswith("/status"):
                    got[m.topic].append(json.loads(m.data))
                else:
                    got[m.topic].append(check_message(client.channels[m.topic]["schemaName"],
                                                      m.data))
                xy = {(round(t.translation.x, 3), round(t.translation.y, 3))
                      for tree in got[f"{NS}/foxglove/tf"] for t in tree.transforms
                      if t.child_frame_id == "base_footprint"}  # the odometry
                # The true maze's walls, once the view has fetched the maze from the sim.
                truth = [w for w in got[f"{NS}/foxglove/walls"]
                         if "walls/unknown" in {e.id for e in w.entities}]
                if len(xy) >= 3 and truth and all(got[t] for t in SCENE):
                    break
            assert len(xy) >= 3, "the robot did not move while watched"
            assert all(got[t] for t in SCENE), {t: len(v) for t, v in got.items()}
            assert truth and "cells" in {e.id for e in truth[-1].entities}
            assert len(got[f"{NS}/foxglove/scan"][0].ranges) == 360
            (robot,) = got[f"{NS}/foxglove/robot"][0].entities
            assert robot.frame_id == "base_link" and len(robot.cylinders) == 3
            assert got[f"{NS}/foxglove/status"][-1]["status"] == "exploring"
            # Everything the layout names is live too (raw channels appear as they come).
            client.wait_channels(layout_topics(), timeout_s=WAIT_S)
            assert client.server_time_ns is not None
        watcher.join(timeout=100)
        assert outcome == [""], stack.progress.message
    finally:
        stack.stop()
    rec = read_run(recordings(stack.out), NS)  # the recording, without the figures
    assert traversal(rec.plans)[:ARRIVED] == REPORT_TRAVERSAL[:ARRIVED]
    assert stack.launcher.view.stats().malformed == 0


def test_the_view_drops_rather_than_blocks_and_survives_bad_input() -> None:
    view = LiveView(namespace=NS, port=0, queue_size=4)
    try:
        with view._resend_lock:  # the view's thread is held up: its queue fills
            for k in range(50):
                view.on_sample(f"{NS}/odom", encode(Odometry(stamp_ns=k, x_m=0.5, y_m=0.5,
                                                             yaw_rad=0.0)))
            assert view.dropped >= 40  # 4 queued, a first batch taken, the rest dropped
        wait_until(lambda: view.stats().received == 50 - view.dropped, timeout_s=WAIT_S,
                   what="the view to take the queued samples")
        view.on_sample(f"{NS}/odom", b'{"stamp_ns": "not a number"}')
        view.on_sample(f"{NS}/odom", encode(Odometry(stamp_ns=99, x_m=1.0, y_m=0.5,
                                                     yaw_rad=0.0)))
        wait_until(lambda: view.scene.last_stamp_ns == 99, timeout_s=WAIT_S,
                   what="the view to go on after a malformed sample")
        assert view.malformed == 1
    finally:
        view.close()


def test_beyond_loopback_needs_tls(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert parse_listen("127.0.0.1:9000", default_port=8765) == ("127.0.0.1", 9000)
    assert parse_listen("[::1]", default_port=8765) == ("::1", 8765)
    assert tls_files(ViewConfig(host="::1")) == (None, None)
    with pytest.raises(ConfigError, match="refusing to listen on 0.0.0.0 without TLS"):
        tls_files(ViewConfig(host="0.0.0.0"))
    with pytest.raises(ConfigError, match="go together"):
        tls_files(ViewConfig(host="0.0.0.0", tls_cert="c.pem"))
    assert cli(["--listen", "0.0.0.0:8765"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "refusing to listen on 0.0.0.0 without TLS" in err[0], err
    assert cli(["--listen", "10.0.0.1", "--tls-cert", str(tmp_path / "none.pem"),
                "--tls-key", str(tmp_path / "none.key")]) == 2
    assert "none.pem" in capsys.readouterr().err


def test_every_derived_channel_is_served() -> None:
    view = LiveView(namespace=NS, port=0)
    try:
        with FoxgloveClient(view.url, open_timeout_s=WAIT_S) as client:
            client.wait_channels([f"{NS}/{c}" for c in CHANNELS], timeout_s=WAIT_S)
    finally:
        view.close()


def test_a_sampled_scene_gives_no_status_for_a_plan_whose_odometry_it_missed() -> None:
    """Odometry reaches the live view sampled: a status computed without its tick's pose
    would show a cross-track error of 0; it is left out instead, and the moves still count."""
    from mazebot.common import topics as T
    from mazebot.common.messages import Plan
    from mazebot.services.recorder.foxglove import FoxgloveScene

    def plan(stamp: int, cell: tuple[int, int]) -> Plan:
        return Plan(stamp_ns=stamp, status="exploring", path=[cell, (cell[0] + 1, 0)],
                    next_x_m=cell[0] + 1.5, next_y_m=0.5, planner="seed", cell=cell,
                    arrived=cell)

    def statuses(scene: FoxgloveScene, msg: Plan) -> list[dict[str, Any]]:
        return [json.loads(d.data) for d in scene.on_message(T.PLANNER, msg)
                if d.channel == "foxglove/status"]

    full, sampled = FoxgloveScene(), FoxgloveScene(sampled=True)
    for scene in (full, sampled):
        scene.on_message(T.ODOM, Odometry(stamp_ns=1, x_m=0.5, y_m=0.6, yaw_rad=0.0))
    assert statuses(full, plan(1, (0, 0))) and statuses(sampled, plan(1, (0, 0)))
    assert statuses(full, plan(2, (1, 0)))  # the recorder's scene: every plan
    assert statuses(sampled, plan(2, (1, 0))) == []  # tick 2's odometry was not seen
    sampled.on_message(T.ODOM, Odometry(stamp_ns=3, x_m=1.5, y_m=0.6, yaw_rad=0.0))
    (status,) = statuses(sampled, plan(3, (1, 0)))
    assert status["moves"] == 1 and status["cross_track_m"] != 0.0


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(120)
def test_the_view_program_joins_a_zenoh_stack_over_its_sampled_socket(tmp_path: Path
                                                                      ) -> None:
    """``mazebot run --view`` through real processes: the view joins the run's router over
    the Unix socket as ``observer`` and serves Foxglove; the router sends it every plan but
    the odometry thinned, while the recording has every tick; the run is unchanged."""
    base = load_stack_config(None)
    cfg = msgspec.structs.replace(
        base, router="auto", timeout_s=90, maze=str(corridor(tmp_path)), planner="astar",
        view_port=free_port(), services=[*base.services, "view"],
        await_services=[*base.await_services, "view"])  # the view sees the run from tick 1
    out = tmp_path / "run"
    stack = StackRun(cfg, out, quiet=True)
    try:
        stack.start()
        with view_program_client(out, timeout_s=WAIT_S) as client:
            client.wait_channels(SCENE, timeout_s=WAIT_S)
        outcome = stack.watch()
    finally:
        stack.stop()
    finish_along_the_corridor(stack, outcome)
    text = (out / "logs" / "view.log").read_text()
    assert "unixsock-stream/" in (out / "supervisord.conf").read_text()
    m = re.search(r"samples per key: (.*)", text)
    assert m, text[-2000:]
    counts = {k: int(n) for k, n in (kv.split("=") for kv in m.group(1).split())}
    rec = read_run(recordings(out), NS)
    ticks = len({o.stamp_ns for o in rec.odoms})
    assert counts[f"{NS}/planner"] == len(rec.plans), (counts, len(rec.plans))
    assert 0 < counts[f"{NS}/odom"] < ticks / 2, (counts, ticks)
