"""A fleet's messages recorded into one MCAP (services.recorder.fleetrec), on the in-memory
bus without physics: two robots' sessions publish typed messages, one recorder writes them,
and the file reads back (mcap's reader, mazebot.read_recording, ``mazebot bag info``) with
every message of each robot once, in order, on its own key."""

from __future__ import annotations

import json
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import msgspec
import pytest
from mcap.reader import make_reader

import mazebot
from mazebot.common import topics as T
from mazebot.common.bus import StopFlag
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import MazeInfo, Odometry
from mazebot.common.recording import iter_decoded
from mazebot.services.recorder import baginfo
from mazebot.services.recorder.fleetrec import fleet_recorder
from tests.recorder_samples import lockstep_run, seed_maze

ROBOTS = ("bot1", "bot2")
BAD = b"\xff not an odometry"


def _sessions(router: MemoryRouter) -> dict[str, MemoryBus]:
    return {ns: MemoryBus(router, "sim", namespace=ns) for ns in ROBOTS}


def _publish(buses: dict[str, MemoryBus], ticks: range,
             sent: dict[str, list[bytes]]) -> None:
    """Each robot's lockstep messages for ``ticks`` (bot2's odometry one cell east, so the
    two robots' payloads differ), noted per key."""
    for k, ns in enumerate(ROBOTS):
        bus = buses[ns]
        for topic, msg in lockstep_run(ticks.stop):
            if msg.stamp_ns < ticks.start * 100_000_000:  # type: ignore[attr-defined]
                continue
            if isinstance(msg, Odometry):
                msg = msgspec.structs.replace(msg, x_m=msg.x_m + k)
            pub = bus.publisher(topic)
            sent[pub.key].append(pub.put(msg))


def test_every_robots_messages_are_recorded_once_on_their_own_keys(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "fleet.mcap"
    router, stop = MemoryRouter(), StopFlag()
    target = fleet_recorder(router, ROBOTS, path, metadata={"maze": "seed"}, stop=stop)
    buses = _sessions(router)
    sent: dict[str, list[bytes]] = defaultdict(list)
    # Published before the target runs: the recorder subscribed when it was made.
    _publish(buses, range(0, 3), sent)
    with ThreadPoolExecutor(1) as pool:
        done = pool.submit(target)
        _publish(buses, range(3, 6), sent)
        buses["bot2"].put_raw("bot2/odom", BAD)
        sent["bot2/odom"].append(BAD)
        _publish(buses, range(6, 8), sent)
        stop.set()
        assert done.result(timeout=10) == 0, "the recorder's exit code after the stop"
    assert {k.split("/")[0] for k in sent} == set(ROBOTS)

    got: dict[str, list[bytes]] = defaultdict(list)
    stamps: dict[str, list[int]] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            got[channel.topic].append(message.data)
            stamps[channel.topic].append(message.log_time)
            topic = T.topic_for_key(channel.topic, channel.topic.split("/")[0])
            assert topic is not None, channel.topic
            assert schema is not None and schema.name == f"mazebot.{topic.type.__name__}"
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
    # Every payload, bytes as sent, once each, in order, on its own key: no other channel
    # (no acknowledgement, no Foxglove scene).
    assert dict(got) == dict(sent)
    # The malformed payload is kept raw at the last stamp seen, and counted.
    i = got["bot2/odom"].index(BAD)
    assert stamps["bot2/odom"][i] == stamps["bot2/odom"][i - 1] == 5 * 100_000_000
    assert json.loads(meta["mazebot.recorder"]["rejected"]) == {"bot2/odom": 1}
    assert meta["mazebot"]["namespace"] == "bot1,bot2"
    assert (meta["mazebot"]["robots"], meta["mazebot"]["maze"]) == ("2", "seed")

    # Decoded: every robot's messages, the malformed one skipped.
    decoded: dict[str, list[msgspec.Struct]] = defaultdict(list)
    for m in mazebot.read_recording(path):
        decoded[m.key].append(m.message)
        assert m.log_time_ns == m.message.stamp_ns  # type: ignore[attr-defined]
    assert decoded.keys() == sent.keys()
    for key, payloads in sent.items():
        typ = T.topic_for_key(key, key.split("/")[0]).type  # type: ignore[union-attr]
        assert decoded[key] == [msgspec.json.decode(p, type=typ) for p in payloads
                                if p != BAD], key
    assert decoded["bot1/odom"][0] != decoded["bot2/odom"][0]

    assert baginfo.cli(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Complete:          yes" in out
    assert "Namespace:         bot1,bot2" in out
    assert 'Malformed:         {"bot2/odom": 1}' in out
    for key, payloads in sent.items():
        assert any(line.split()[:1] == [key] and str(len(payloads)) in line.split()
                   for line in out.splitlines()), key


def test_the_true_maze_is_recorded_under_every_robots_namespace(tmp_path: Path) -> None:
    path = tmp_path / "fleet.mcap"
    router, stop = MemoryRouter(), StopFlag()
    target = fleet_recorder(router, ROBOTS, path, metadata={}, stop=stop)
    info = seed_maze().to_info()
    asked = StopFlag()  # set when the recorder asked the simulator for the maze

    def supplier() -> MazeInfo:
        asked.set()
        return info

    MemoryBus(router, "sim", namespace="bot1").serve(T.MAZE, supplier)
    with ThreadPoolExecutor(1) as pool:
        done = pool.submit(target)
        assert asked.wait(5), "the recorder's request for the true maze"
        stop.set()
        assert done.result(timeout=10) == 0
    mazes = [(m.topic, msg) for _, m, msg in iter_decoded(path, namespace=None,
                                                          topics=[T.MAZE])]
    assert mazes == [("bot1/state/maze", info), ("bot2/state/maze", info)]


def test_the_recorders_sessions_are_alive_until_it_stops(tmp_path: Path) -> None:
    router, stop = MemoryRouter(), StopFlag()
    target = fleet_recorder(router, ROBOTS, tmp_path / "f.mcap", metadata={}, stop=stop)
    assert router.tokens("*/alive/**") == {"bot1/alive/recorder", "bot2/alive/recorder"}
    stop.set()
    assert target() == 0  # a stop before the run: the file is finished at once
    assert router.tokens("*/alive/**") == set()
    assert list(mazebot.read_recording(tmp_path / "f.mcap")) == []


@pytest.mark.parametrize("namespaces", [(), ("bot1", "bot1"), ("bot", "bot/arm"), ("bot/*",),
                                        ("",), ("a,b",)])
def test_namespaces_that_cannot_be_recorded_apart_are_refused(
        tmp_path: Path, namespaces: tuple[str, ...]) -> None:
    with pytest.raises(ConfigError, match="fleet recorder: n"):
        fleet_recorder(MemoryRouter(), namespaces, tmp_path / "f.mcap", metadata={},
                       stop=StopFlag())
    assert not (tmp_path / "f.mcap").exists()


def test_a_file_that_cannot_be_written_is_one_error_before_anything_runs(
        tmp_path: Path) -> None:
    (tmp_path / "plain").write_text("a file, not a folder")
    router = MemoryRouter()
    with pytest.raises(MazebotError, match="cannot write the recording"):
        fleet_recorder(router, ROBOTS, tmp_path / "plain" / "f.mcap", metadata={},
                       stop=StopFlag())
    assert router.tokens("**") == set() and not router.matching("bot1/odom")
