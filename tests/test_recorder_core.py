"""The recorder's pure core on real MCAP bytes: channels, schemas, times, bytes as received,
malformed payloads, time-based flushing (what a SIGKILL leaves), the Foxglove conversion."""

from __future__ import annotations

import io
import json
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from mazebot.common import topics as T
from mazebot.common.messages import Event, MazeInfo, Odometry, Plan, encode
from mazebot.common.recording import read_bag
from mazebot.services.recorder.foxglove import CHANNELS, FoxgloveScene, wall_categories
from mazebot.services.recorder.writer import BagWriter, stamp_of
from tests.recorder_samples import (
    TICK_NS,
    lockstep_run,
    seed_maze,
    validate,
)
from tests.test_foxglove_schemas import check_message


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def record_run(path: Path, ticks: int, **kw: object) -> tuple[BagWriter, Counter[str]]:
    w = BagWriter(path, namespace="bot", metadata={"maze": "seed"}, **kw)  # type: ignore[arg-type]
    w.record_maze(seed_maze().to_info())
    sent: Counter[str] = Counter()
    for topic, msg in lockstep_run(ticks):
        w.record(topic.key("bot"), encode(msg))
        sent[topic.key("bot")] += 1
    return w, sent


def test_every_key_gets_its_channel_schema_bytes_and_stamps(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    w, sent = record_run(path, 30)
    w.finish()
    payloads = {(t.key("bot"), m.stamp_ns): encode(m) for t, m in lockstep_run(30)}
    counts: Counter[str] = Counter()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            counts[channel.topic] += 1
            assert schema is not None
            if schema.encoding == "protobuf":  # the Foxglove channels (foxglove-sdk)
                assert channel.message_encoding == "protobuf"
                check_message(schema.name, message.data)
            else:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                validate(schema.data, message.data)
            assert message.log_time == message.publish_time
            topic = T.topic_for_key(channel.topic, "bot")
            if topic is not None:
                assert schema.name == f"mazebot.{topic.type.__name__}"
                assert message.data == payloads[(channel.topic, message.log_time)]
                assert message.log_time == msgspec.json.decode(message.data)["stamp_ns"]
    for key, n in sent.items():
        assert counts[key] == n, key
    for name in CHANNELS:
        assert counts[f"bot/{name}"] > 0, name
    assert counts["bot/state/maze"] == 1
    assert stamp_of(b'{"stamp_ns": 42, "x": 1}') == 42
    assert stamp_of(b"junk") is None


def test_malformed_payloads_are_recorded_raw_and_counted(tmp_path: Path) -> None:
    w = BagWriter(tmp_path / "bad.mcap", namespace="bot", foxglove=False)
    w.record("bot/odom", encode(next(m for t, m in lockstep_run(1) if t is T.ODOM)))
    w.record("bot/odom", b"\xff not json")
    w.record("bot/odom", b'{"stamp_ns": "x"}')
    w.record("bot/custom", b'{"stamp_ns": 7, "anything": true}')
    w.finish()
    assert w.rejected == Counter({"bot/odom": 2})
    bag = read_bag(tmp_path / "bad.mcap")
    assert bag.complete
    assert [m.data for m in bag.messages if m.topic == "bot/odom"][1:] == [
        b"\xff not json", b'{"stamp_ns": "x"}']
    custom = [m for m in bag.messages if m.topic == "bot/custom"]
    assert custom[0].log_time_ns == 7
    assert {c.topic: c.schema_name for c in bag.channels.values()}["bot/custom"] == ""
    assert json.loads(bag.metadata["mazebot.recorder"]["rejected"]) == {"bot/odom": 2}


def test_flush_every_interval_leaves_a_recoverable_prefix(tmp_path: Path) -> None:
    """Copy the file's bytes without finishing it (what a SIGKILL leaves): everything
    before the last time-based flush is recovered in file order."""
    clock = FakeClock()
    buf = io.BytesIO()
    w = BagWriter(buf, namespace="bot", flush_interval_s=1.0, clock=clock)
    flushed_counts: list[int] = []
    order: list[tuple[str, bytes]] = []
    for topic, msg in lockstep_run(40):
        clock.t = msg.stamp_ns / 1e9  # one tick per 0.1 s of wall time
        w.record(topic.key("bot"), encode(msg))
        order.append((topic.key("bot"), encode(msg)))
        if w.maybe_flush():
            flushed_counts.append(len(order))
    assert len(flushed_counts) >= 3, flushed_counts
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(buf.getvalue())
    bag = read_bag(killed)
    assert not bag.complete and bag.chunks == len(flushed_counts)
    recovered = [(m.topic, m.data) for m in bag.messages if "/foxglove/" not in m.topic]
    assert recovered == order[:flushed_counts[-1]]
    odom = [m.log_time_ns for m in bag.messages if m.topic == "bot/odom"]
    assert odom == list(range(0, odom[-1] + 1, TICK_NS))
    assert bag.meta("maze") is None and bag.namespace == "bot"


def test_foxglove_messages_decode_with_the_official_schemas() -> None:
    from tests.test_foxglove_channels import check_derived

    scene = FoxgloveScene()
    out = scene.set_maze(seed_maze().to_info())
    for t, m in lockstep_run(12):
        out += scene.on_message(t, m)
    out += scene.on_message(T.EVENTS, Event(stamp_ns=5, kind="collision", source="sim",
                                            message="bump", x_m=1.0, y_m=2.0, cell=(1, 2)))
    seen = Counter(d.channel for d in out)
    assert set(seen) == set(CHANNELS)
    parsed = [(d.channel, check_derived(d)) for d in out]
    log = [pb for ch, pb in parsed if ch == "foxglove/log"][-1]
    assert log.level == 4 and (log.timestamp.seconds, log.timestamp.nanos) == (0, 5)
    tf = [pb for ch, pb in parsed if ch == "foxglove/tf"][0].transforms[1]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("odom", "base_footprint")
    assert tf.rotation.z == pytest.approx(np.sin(np.pi / 4))
    status = [st for ch, st in parsed if ch == "foxglove/status"]
    assert len(status) == 12 and status[-1]["planner"] == "astar"


def test_wall_categories_known_unknown_missed_phantom() -> None:
    truth = seed_maze()
    mapped = truth.unknown_copy()
    mapped.set_wall((0, 0), "S", 1)   # known
    mapped.set_wall((0, 0), "W", 0)   # truth: wall -> missed
    mapped.set_wall((0, 0), "N", 1)   # truth: open -> phantom
    assert truth.wall((0, 0), "W") == 1 and truth.wall((0, 0), "N") == 0
    cats = {k: int(h.sum() + v.sum()) for k, (h, v) in wall_categories(truth, mapped).items()}
    total = int((truth.h == 1).sum() + (truth.v == 1).sum())
    assert cats == {"known": 1, "unknown": total - 2, "missed": 1, "phantom": 1}
    only_map = wall_categories(None, mapped)
    assert int(only_map["known"][0].sum() + only_map["known"][1].sum()) == 2


def test_plan_scene_only_on_change() -> None:
    scene = FoxgloveScene()
    p = Plan(stamp_ns=0, status="exploring", path=[(0, 0), (0, 1)], next_x_m=0.5,
             next_y_m=0.5, planner="astar")
    def channels(plan: Plan) -> list[str]:
        return [d.channel for d in scene.on_message(T.PLANNER, plan)]

    # The status goes out with every plan, the scene only when the plan changes.
    assert channels(p) == ["foxglove/status", "foxglove/plan"]
    assert channels(msgspec.structs.replace(p, stamp_ns=1)) == ["foxglove/status"]
    empty = msgspec.structs.replace(p, stamp_ns=2, path=[], status="no_path")
    (d,) = [d for d in scene.on_message(T.PLANNER, empty) if d.channel == "foxglove/plan"]
    from tests.test_foxglove_schemas import check_message

    assert list(check_message("foxglove.SceneUpdate", d.data).entities[0].lines) == []
    info = seed_maze().to_info()
    assert isinstance(info, MazeInfo)


def test_foxglove_layout_follows_map_and_plots_cmd_vel_and_errors() -> None:
    from mazebot.common.config import deploy_path
    from mazebot.common.messages import VelocityCommand

    layout = json.loads(deploy_path("foxglove/layout.json").read_text())
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "map" and three_d["fixedFrame"] == "map"
    assert set(three_d["topics"]) <= {f"{T.DEFAULT_NAMESPACE}/{c}" for c in CHANNELS}
    plotted = {p["value"] for k, v in panels.items() if k.startswith("Plot!")
               for p in v["paths"]}
    key = T.CMD_VEL.key(T.DEFAULT_NAMESPACE)
    for f in ("linear_mps", "angular_radps", "distance_error_m", "heading_error_rad"):
        assert f in VelocityCommand.__struct_fields__
        assert f'"{key}".{f}' in plotted, f

    from tests.test_foxglove_channels import panel_ids

    assert panel_ids(layout["layout"]) == set(panels)


def test_recorder_never_clobbers_a_recording_by_default(tmp_path: Path) -> None:
    from mazebot.common.bus import BusConfig
    from mazebot.common.errors import MazebotError
    from mazebot.services.recorder.node import RecorderConfig, main, next_free

    out = tmp_path / "run.mcap"
    out.write_bytes(b"old")
    with pytest.raises(MazebotError, match="exists; pass --overwrite"):
        main(RecorderConfig(), BusConfig(), out)
    assert out.read_bytes() == b"old"
    assert next_free(out) == tmp_path / "run.1.mcap"
    (tmp_path / "run.1.mcap").write_bytes(b"")
    assert next_free(out) == tmp_path / "run.2.mcap"


def test_a_message_the_foxglove_view_cannot_draw_is_still_recorded(tmp_path: Path) -> None:
    """A valid wall map of another size than the true maze: the scene cannot colour it, but
    the raw message is recorded, the failure counted, and the file finishes."""
    from mazebot.common.maze import Maze

    path = tmp_path / "odd.mcap"
    w = BagWriter(path, namespace="bot")
    w.record_maze(seed_maze().to_info())
    odd = [Maze.empty(3, 2).to_wallmap(stamp_ns=100 * k, version=k) for k in (1, 2)]
    for m in odd:
        w.record(T.OBSTACLES.key("bot"), encode(m))
    w.finish()
    bag = read_bag(path)
    assert bag.complete, bag.error
    raw = [m for m in bag.messages if m.topic == "bot/obstacles"]
    assert [m.data for m in raw] == [encode(m) for m in odd]
    assert w.foxglove_errors == 2
    assert bag.metadata["mazebot.recorder"]["foxglove_errors"] == "2"


def test_a_stamp_beyond_mcaps_log_time_is_recorded_raw_and_the_file_stays_readable(
        tmp_path: Path) -> None:
    """A message stamped 10**30 ns does not fit MCAP's 64-bit log time: it is counted as
    malformed and recorded at the last good stamp; the recorder goes on."""
    w = BagWriter(tmp_path / "r.mcap", namespace="bot", foxglove=False)
    good = encode(Odometry(stamp_ns=5, x_m=0.5, y_m=0.5, yaw_rad=0.0))
    w.record("bot/odom", good)
    w.record("bot/odom", good.replace(b'"stamp_ns":5', b'"stamp_ns":' + b"1" + b"0" * 30))
    w.record("bot/odom", good)
    w.finish()
    bag = read_bag(tmp_path / "r.mcap")
    assert bag.complete and [m.log_time_ns for m in bag.messages] == [5, 5, 5]
    assert w.rejected["bot/odom"] == 1


def test_the_writer_is_woken_once_per_tick_and_gets_everything_in_order() -> None:
    """The subscriber's items wait for the tick's last message (or a full batch) to wake the
    writer thread; nothing is lost or reordered in between."""
    from mazebot.services.recorder.node import Pending

    q = Pending(wake_every=4)
    for i in range(3):
        q.put((f"k{i}", b"x"))
    assert not q.woken, "messages before the tick's end woke the writer"
    q.put(("cmd", b"x"), wake=True)
    assert q.woken
    assert [k for k, _ in q.take(10.0)] == ["k0", "k1", "k2", "cmd"]
    assert not q.woken and q.take(0.0) == []
    for i in range(4):
        q.put((i, b""))
    assert q.woken, "a full batch wakes the writer"
    assert [k for k, _ in q.take(10.0)] == [0, 1, 2, 3]
