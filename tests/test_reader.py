"""The recording reader that decodes by topic, on MCAP files written by the project's own
writer: file order, a payload that does not decode skipped and counted (logged once per key),
a truncated file read up to its cut, several files (a restarted recorder) read in order, and
the run summary built on it."""

from __future__ import annotations

import logging
from pathlib import Path

import msgspec
import pytest

from mazebot.common import topics as T
from mazebot.common.errors import BagError
from mazebot.common.messages import MazeInfo, Odometry, Plan, encode
from mazebot.common.recording import iter_decoded, open_bag, read_bag
from mazebot.services.launch.summary import read_run, recordings
from mazebot.services.recorder.writer import BagWriter
from tests.recorder_samples import TICK_NS, lockstep_run, seed_maze, write_chunked_and_cut

BAD_ODOM = b'{"stamp_ns": 1, "x_m": "east"}'
BAD_PLAN = b"{not json"


def write_bag(path: Path, ticks: int = 10, *, first_tick: int = 0,
              bad_after: dict[int, list[tuple[T.Topic, bytes]]] | None = None,
              ns: str = "bot") -> list[tuple[T.Topic, msgspec.Struct]]:
    """A finished recording of ticks ``first_tick``.. of the sample run (with the maze and
    the Foxglove channels); ``bad_after[k]``: (topic, payload) recorded right after tick k's
    odom. Returns the well-formed (topic, message) in the order written."""
    w = BagWriter(path, namespace=ns)
    w.record_maze(seed_maze().to_info())
    written = []
    for topic, msg in lockstep_run(first_tick + ticks):
        if msg.stamp_ns < first_tick * TICK_NS:
            continue
        w.record(topic.key(ns), encode(msg))
        written.append((topic, msg))
        if topic is T.ODOM:
            for bad_topic, payload in (bad_after or {}).get(msg.stamp_ns // TICK_NS, []):
                w.record(bad_topic.key(ns), payload)
    w.finish()
    return written


def test_decodes_the_selected_topics_in_file_order(tmp_path: Path) -> None:
    written = write_bag(tmp_path / "r.mcap")
    rec = iter_decoded(tmp_path / "r.mcap", namespace="bot", topics=T.TOPICS)
    got = [(t, msg) for t, _, msg in rec]
    assert got == written  # every bus topic, decoded, in the order recorded
    assert rec.complete and rec.skipped_total == 0 and len(rec.bags) == 1
    # counts cover every key, the Foxglove channels and the maze included
    assert rec.counts["bot/odom"] == 10 and rec.counts["bot/state/maze"] == 1
    assert rec.counts["bot/foxglove/tf"] > 0
    only = iter_decoded(tmp_path / "r.mcap", namespace="bot", topics=[T.PLANNER, T.ODOM])
    assert [(t, m) for t, _, m in only] == [(t, m) for t, m in written
                                            if t in (T.PLANNER, T.ODOM)]


def test_the_recorded_maze_and_any_namespace(tmp_path: Path) -> None:
    write_bag(tmp_path / "r.mcap", ns="robot7", ticks=4)
    [(topic, m, info)] = list(iter_decoded(tmp_path / "r.mcap", namespace="robot7",
                                           topics=[T.MAZE]))
    assert topic is T.MAZE and m.topic == "robot7/state/maze"
    assert isinstance(info, MazeInfo) and info == seed_maze().to_info()
    # No namespace given: the key's first segment is the namespace, so the Foxglove views
    # (robot7/foxglove/scan) are never taken for the bus topic scan.
    anyns = [(t.name, m.topic) for t, m, _ in iter_decoded(tmp_path / "r.mcap",
                                                          namespace=None, topics=T.TOPICS)]
    assert ("scan", "robot7/scan") in anyns
    assert all(T.topic_for_key(key, "robot7") is T.BY_NAME[name] for name, key in anyns)
    assert list(iter_decoded(tmp_path / "r.mcap", namespace="bot", topics=T.TOPICS)) == []


def test_a_payload_that_does_not_decode_is_skipped_counted_and_logged_once(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    bad = {3: [(T.ODOM, BAD_ODOM), (T.PLANNER, BAD_PLAN)], 6: [(T.ODOM, BAD_ODOM)],
           7: [(T.ODOM, BAD_ODOM)]}
    written = write_bag(tmp_path / "r.mcap", bad_after=bad)
    rec = iter_decoded(tmp_path / "r.mcap", namespace="bot", topics=[T.ODOM, T.PLANNER])
    with caplog.at_level(logging.WARNING, logger="mazebot.recording"):
        got = [(t, msg) for t, _, msg in rec]
    assert got == [(t, m) for t, m in written if t in (T.ODOM, T.PLANNER)]
    assert dict(rec.skipped) == {"bot/odom": 3, "bot/planner": 1}
    assert rec.skipped_total == 4
    assert rec.counts["bot/odom"] == 13  # recorded, the bad ones included
    warnings = [r.getMessage() for r in caplog.records if r.name == "mazebot.recording"]
    assert len(warnings) == 2, warnings
    assert any("bot/odom that does not decode as Odometry" in w for w in warnings)
    assert any("bot/planner that does not decode as Plan" in w for w in warnings)
    # A second pass starts afresh.
    assert len(list(rec)) == len(got) and rec.skipped_total == 4


def test_a_truncated_file_yields_everything_before_the_cut(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    w = BagWriter(full, namespace="bot", flush_interval_s=0.0)
    records = ((t.key("bot"), encode(m)) for t, m in lockstep_run(40))
    part = write_chunked_and_cut(w, records, full, tmp_path / "part.mcap", every=30, keep=0.6)
    whole = [(t, msg) for t, _, msg in iter_decoded(full, namespace="bot", topics=T.TOPICS)]
    rec = iter_decoded(part, namespace="bot", topics=T.TOPICS)
    got = [(t, msg) for t, _, msg in rec]
    assert 0 < len(got) < len(whole)
    assert got == whole[:len(got)]  # a prefix: nothing before the cut is lost or reordered
    assert not rec.complete and rec.bags[0].error and rec.bags[0].chunks > 0
    assert rec.skipped_total == 0


def test_several_files_are_read_in_order(tmp_path: Path) -> None:
    """A restarted recorder: run.mcap (killed: truncated), run.1.mcap, ..., run.10.mcap."""
    full = tmp_path / "full.mcap"
    w = BagWriter(full, namespace="bot", flush_interval_s=0.0)
    first = list(lockstep_run(30))
    records = ((t.key("bot"), encode(m)) for t, m in first)
    write_chunked_and_cut(w, records, full, tmp_path / "run.mcap", every=20, keep=0.7)
    full.unlink()
    later = {n: write_bag(tmp_path / f"run.{n}.mcap", ticks=2, first_tick=30 + 2 * n)
             for n in (10, 2, 1)}
    paths = recordings(tmp_path)
    assert [p.name for p in paths] == ["run.mcap", "run.1.mcap", "run.2.mcap", "run.10.mcap"]
    rec = iter_decoded(paths, namespace="bot", topics=[T.ODOM])
    stamps = [msg.stamp_ns for _, _, msg in rec]
    head = [m.stamp_ns for t, m in first if t is T.ODOM][:len(stamps) - 6]
    tail = [m.stamp_ns for n in (1, 2, 10) for t, m in later[n] if t is T.ODOM]
    assert stamps == head + tail and len(head) > 0
    assert [b.path.name for b in rec.bags] == [p.name for p in paths]
    assert not rec.complete  # the first file was cut


def test_a_loaded_bag_an_opened_bag_and_a_path_read_alike(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    write_bag(path, bad_after={2: [(T.ODOM, BAD_ODOM)]})
    by_path = iter_decoded(path, namespace="bot", topics=T.TOPICS)
    loaded = read_bag(path)
    opened = open_bag(path)
    results = [[(t, m, d) for t, m, d in iter_decoded(src, namespace="bot", topics=T.TOPICS)]
               for src in (path, loaded, opened)]
    list(by_path)
    assert results[0] == results[1] == results[2] and results[0]
    assert opened.complete and opened.chunks == loaded.chunks  # the pass filled it
    assert dict(by_path.skipped) == {"bot/odom": 1}


def test_not_an_mcap_file_is_a_bag_error(tmp_path: Path) -> None:
    good = tmp_path / "run.mcap"
    write_bag(good, ticks=2)
    bogus = tmp_path / "run.1.mcap"
    bogus.write_text("not a recording\n")
    rec = iter_decoded([good, bogus], namespace="bot", topics=T.TOPICS)
    with pytest.raises(BagError, match="run.1.mcap: not an MCAP file"):
        list(rec)


def test_the_run_summary_reads_every_recording_of_the_run(tmp_path: Path) -> None:
    a = write_bag(tmp_path / "run.mcap", ticks=5, bad_after={1: [(T.PLANNER, BAD_PLAN)]})
    b = write_bag(tmp_path / "run.1.mcap", ticks=5, first_tick=5)
    rec = read_run(recordings(tmp_path), "bot")
    plans = [m for t, m in a + b if t is T.PLANNER]
    assert rec.plans == plans and isinstance(rec.plans[0], Plan)
    assert rec.odoms == [m for t, m in a + b if t is T.ODOM]
    assert all(isinstance(o, Odometry) for o in rec.odoms)
    assert rec.last_map == [m for t, m in b if t is T.OBSTACLES][-1]
    assert [e.message for e in rec.events] == ["tick 0"]  # an event every 10 ticks
    assert rec.counts["bot/planner"] == 11 and rec.counts["bot/state/maze"] == 2
    assert rec.malformed == 1 and rec.complete
    assert read_run(recordings(tmp_path), "other").plans == []
