"""The real recorder process through the real router: a synthetic lockstep run on every topic
is recorded completely (per-key counts equal to what was sent, every message valid against its
own schema, the Foxglove channels present); a SIGKILL loses at most the last second."""

from __future__ import annotations

import subprocess
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from mazebot.common import topics as T
from mazebot.common.bus import Bus
from mazebot.common.messages import encode
from mazebot.common.recording import read_bag
from mazebot.services.recorder.foxglove import CHANNELS, channel_schema
from tests.helpers import mazebot_cmd, python_env, wait_until
from tests.recorder_samples import lockstep_run, seed_maze, validate
from tests.test_foxglove_schemas import check_message

NS = "test"


def _recovered_counts(path: Path) -> Counter[str]:
    if not path.exists() or path.stat().st_size == 0:
        return Counter()
    return Counter(m.topic for m in read_bag(path).messages)


def _start_recorder(bus: Bus, service: Any, out: Path, *extra: str) -> Any:
    rec = service("recorder", "--out", str(out), "--meta", "maze=seed", "--meta",
                  "planner=astar", *extra)
    rec.wait_for_line("recorder ready", timeout_s=30)
    assert not bus.wait_alive(["recorder"], timeout_s=10), "recorder liveliness token"
    return rec


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(90)
def test_recorder_records_every_message_of_a_lockstep_run(bus: Bus, service: Any,
                                                          tmp_path: Path) -> None:
    maze = seed_maze()
    bus.serve(T.MAZE, lambda: maze.to_info())
    out = tmp_path / "run.mcap"
    rec = _start_recorder(bus, service, out)
    pubs = {t.name: bus.publisher(t) for t in T.TOPICS}
    wait_until(lambda: all(p.matching() for p in pubs.values()), timeout_s=10,
               what="the recorder's subscriber to match every topic")
    sent: Counter[str] = Counter()
    payloads: dict[str, list[bytes]] = {}
    for topic, msg in lockstep_run(60):
        data = pubs[topic.name].put(msg)
        sent[pubs[topic.name].key] += 1  # events: this session's own key
        payloads.setdefault(pubs[topic.name].key, []).append(data)
    # The recorder flushes every 0.5 s of wall time: wait until the file on disk holds every
    # message sent and the true maze fetched from our queryable.
    maze_key = T.MAZE.key(NS)

    def all_on_disk() -> bool:
        got = _recovered_counts(out)
        return got[maze_key] == 1 and all(got[k] >= n for k, n in sent.items())

    wait_until(all_on_disk, timeout_s=20, what="every sent message flushed to the recording")
    code = rec.stop()
    assert code == 0, rec.log_text()[-3000:]
    assert "recorder stopped" in rec.log_text()

    counts: Counter[str] = Counter()
    recorded: dict[str, list[bytes]] = {}
    schemas: dict[str, str] = {}
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "finished file has a summary"
        assert summary.chunk_indexes, "finished file has a chunk index"
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None, channel.topic
            if schema.encoding == "protobuf":  # the Foxglove channels (foxglove-sdk)
                check_message(schema.name, message.data)
            else:
                validate(schema.data, message.data)
            counts[channel.topic] += 1
            schemas[channel.topic] = schema.name
            recorded.setdefault(channel.topic, []).append(message.data)
    assert meta["mazebot"]["namespace"] == NS
    assert meta["mazebot"]["maze"] == "seed" and meta["mazebot"]["planner"] == "astar"
    for key, n in sent.items():
        assert counts[key] == n, f"{key}: recorded {counts[key]} of {n} sent"
        assert recorded[key] == payloads[key], f"{key}: bytes differ from those sent"
    assert counts[maze_key] == 1 and recorded[maze_key] == [encode(maze.to_info())]
    for name in CHANNELS:
        key = f"{NS}/{name}"
        assert counts[key] > 0, f"no Foxglove channel {key}"
        assert schemas[key] == channel_schema(name).name
    assert counts[f"{NS}/foxglove/scan"] == sent[T.SCAN.key(NS)]
    assert counts[f"{NS}/foxglove/tf"] == sent[T.ODOM.key(NS)]
    assert counts[f"{NS}/foxglove/log"] == sent[pubs["events"].key]


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(90)
def test_sigkill_loses_at_most_the_last_second(bus: Bus, service: Any, tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    rec = _start_recorder(bus, service, out, "--flush-interval", "0.5")
    pubs = {t.name: bus.publisher(t) for t in T.TOPICS}
    wait_until(lambda: all(p.matching() for p in pubs.values()), timeout_s=10,
               what="the recorder's subscriber to match every topic")
    published: list[tuple[float, str, int]] = []
    pacer = threading.Event()  # never set: its timed wait paces the publisher at ~100 ticks/s
    start = time.monotonic()
    for topic, msg in lockstep_run(1000):
        pubs[topic.name].put(msg)
        published.append((time.monotonic(), pubs[topic.name].key, msg.stamp_ns))
        if topic is T.CMD_VEL:
            pacer.wait(0.01)
        if time.monotonic() - start > 2.5:
            break
    rec.popen.kill()
    killed_at = time.monotonic()
    rec.popen.wait(timeout=10)
    assert rec.popen.returncode == -9

    info = subprocess.run(mazebot_cmd("bag", "info", str(out)), capture_output=True, text=True,
                          timeout=60, env=python_env())
    assert info.returncode == 3, info.stdout + info.stderr
    assert "truncated" in info.stderr and "Recovered" in info.stderr, info.stderr
    bag = read_bag(out)
    got = {(m.topic, m.log_time_ns) for m in bag.messages}
    must = [(k, s) for t, k, s in published if t <= killed_at - 1.0]
    assert len(must) > 100, "the run was too short to test anything"
    lost = [x for x in must if x not in got]
    assert not lost, f"{len(lost)} messages older than 1 s lost, first {lost[:3]}"
    counts = Counter(m.topic for m in bag.messages)
    assert f"{T.ODOM.key(NS)}" in info.stdout and str(counts[T.ODOM.key(NS)]) in info.stdout
