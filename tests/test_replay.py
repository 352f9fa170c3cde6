"""``mazebot replay``: the pure scheduling core (file order, equal stamps, offsets, topic
selection, lockstep groups) and the real process republishing a recording, paced, looped and
in lockstep against a live answerer; a dead endpoint fails in bounded time and a truncated
recording exits 3 once replayed."""

from __future__ import annotations

import io
import queue
import subprocess
import time
from collections import Counter
from pathlib import Path

import pytest

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.messages import Plan, encode
from mazebot.common.recording import Bag, BagMessage, read_bag
from mazebot.services.recorder.baginfo import EXIT_TRUNCATED
from mazebot.services.recorder.playback import Progress
from mazebot.services.recorder.replay import bus_messages, expected_answers, pace, tick_groups
from mazebot.services.recorder.writer import BagWriter
from tests.helpers import free_port, mazebot_cmd, python_env, start_process, wait_until
from tests.recorder_samples import (
    TICK_NS,
    lockstep_run,
    record_key,
    seed_maze,
    write_chunked_and_cut,
)


def make_bag(path: Path, ticks: int = 20) -> Bag:
    w = BagWriter(path, namespace="bot")
    w.record_maze(seed_maze().to_info())
    for topic, msg in lockstep_run(ticks):
        w.record(record_key(topic), encode(msg))
    w.finish()
    return read_bag(path)


def test_bus_messages_keep_file_order_and_skip_foxglove_and_state(tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "r.mcap")
    items = bus_messages(bag)
    expected = [(t.name, encode(m)) for t, m in lockstep_run(20)]
    assert [(t.name, m.data) for t, m in items] == expected
    only = bus_messages(bag, topics=["odom", "bot/scan"])
    assert {t.name for t, _ in only} == {"odom", "scan"}
    late = bus_messages(bag, start_offset_s=1.0)
    assert min(m.log_time_ns for _, m in late) == 10 * TICK_NS
    with pytest.raises(KeyError, match="unknown topic"):
        bus_messages(bag, topics=["nope"])


def test_bus_messages_skip_a_recorded_payload_that_does_not_decode_and_say_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The recorder keeps a malformed payload for debugging; a replay leaves it out (every
    receiver would drop it) and says how many it left out."""
    w = BagWriter(tmp_path / "r.mcap", namespace="bot", foxglove=False)
    expected = []
    for topic, msg in lockstep_run(4):
        w.record(record_key(topic), encode(msg))
        expected.append((topic.name, encode(msg)))
        if topic is T.ODOM and msg.stamp_ns == 2 * TICK_NS:
            w.record("bot/odom", b"{not json")
    w.finish()
    bag = read_bag(tmp_path / "r.mcap")
    assert [(t.name, m.data) for t, m in bus_messages(bag)] == expected
    assert "left out 1 recorded message that does not decode" in capsys.readouterr().err


def test_pace_keeps_file_order_for_equal_and_out_of_order_stamps() -> None:
    msgs = [BagMessage("bot/odom", s, s, i, b"%d" % i)
            for i, s in enumerate([0, 0, 100, 50, 100, 300])]
    items = [(T.ODOM, m) for m in msgs]
    times = list(pace(items, rate=2.0))
    assert [m.data for _, _, m in times] == [m.data for m in msgs]
    assert [at for at, _, _ in times] == pytest.approx([0, 0, 5e-8, 5e-8, 5e-8, 1.5e-7])


def test_tick_groups_and_expected_answers(tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "r.mcap", ticks=4)
    items = bus_messages(bag, topics=["odom", "scan"])
    groups = tick_groups(items)
    assert [g.stamp_ns for g in groups] == [k * TICK_NS for k in range(4)]
    assert [t.name for t, _ in groups[0].items] == ["scan", "odom"]
    answers = expected_answers(bag, {"odom", "scan"})
    assert answers[0] == {"obstacles", "planner", "cmd_vel"}  # events never awaited


def test_progress_bar() -> None:
    s = io.StringIO()
    bar = Progress(10, stream=s)
    bar.update(5, 1_500_000_000, force=True)
    bar.close()
    assert "50.0% 5/10 msgs  t=1.5 s" in s.getvalue() and s.getvalue().endswith("\n")


@pytest.mark.system
@pytest.mark.timeout(90)
def test_replay_republishes_the_recorded_bytes_under_a_remapped_namespace(
        router: str, tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "r.mcap", ticks=30)
    got: queue.Queue[tuple[str, bytes]] = queue.Queue()
    with Bus(BusConfig(connect=[router], namespace="other"), "pytest") as bus:
        bus.subscribe_raw("other/**", lambda k, d, ts: got.put((k, d)))
        proc = start_process("replay", mazebot_cmd(
            "replay", str(bag.path), "--rate", "10", "--remap", "other", "--connect", router,
            "--wait-subscribers", "10"), log_dir=tmp_path)
        assert proc.popen.wait(timeout=60) == 0, proc.log_text()
    log = proc.log_text()
    assert "replay done" in log and "100.0%" in log
    expected = [(record_key(t, "other"), encode(m)) for t, m in lockstep_run(30)]
    received = []
    while not got.empty():
        received.append(got.get_nowait())
    per_key = lambda xs: {k: [d for kk, d in xs if kk == k] for k, _ in xs}  # noqa: E731
    assert per_key(received) == per_key(expected)


@pytest.mark.system
@pytest.mark.timeout(90)
def test_lockstep_replay_waits_for_the_live_answer_and_resends(router: str,
                                                               tmp_path: Path) -> None:
    """Replay everything but ``planner``; this test answers as the planner, but ignores the
    first copy of tick 3: the replay re-sends tick 3 and goes on only once answered."""
    bag = make_bag(tmp_path / "r.mcap", ticks=8)
    with Bus(BusConfig(connect=[router], namespace="ls"), "planner") as bus:
        bus.subscribe(T.ODOM)
        bus.subscribe_raw("ls/**", lambda k, d, ts: None)  # every replayed key has a subscriber
        plans = bus.publisher(T.PLANNER)
        bus.declare_alive()
        proc = start_process("replay", mazebot_cmd(
            "replay", str(bag.path), "--lockstep", "--topics", "odom", "scan", "obstacles",
            "cmd_vel", "events", "--remap", "ls", "--resend", "0.3", "--connect", router,
            "--wait-subscribers", "10"), log_dir=tmp_path)
        seen: list[int] = []
        answered: set[int] = set()
        while len(answered) < 8:
            try:
                _, odom = bus.inbox.get(timeout=20)
            except queue.Empty:
                raise AssertionError(f"timed out waiting for odom; seen {seen}\n"
                                     f"{proc.log_text()}") from None
            k = odom.stamp_ns // TICK_NS
            seen.append(k)
            if k == 3 and seen.count(3) == 1:
                continue  # drop the first copy: the replay must re-send it
            plans.put(Plan(stamp_ns=odom.stamp_ns, status="exploring", path=[], next_x_m=0.5,
                           next_y_m=0.5, planner="test"))
            answered.add(k)
        assert proc.popen.wait(timeout=30) == 0, proc.log_text()
    assert seen == [0, 1, 2, 3, 3, 4, 5, 6, 7], seen
    assert "re-sending" in proc.log_text()


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(90)
def test_lockstep_replay_stops_waiting_for_answers_nobody_gives(router: str,
                                                                 tmp_path: Path) -> None:
    """Replaying only odom with nothing live: the first tick waits its full re-send budget,
    then the replay stops waiting for the silent topics instead of doing so every tick."""
    bag = make_bag(tmp_path / "r.mcap", ticks=8)
    proc = start_process("replay", mazebot_cmd(
        "replay", str(bag.path), "--lockstep", "--topics", "odom", "--remap", "quiet",
        "--resend", "0.05", "--connect", router, "--wait-subscribers", "0.1",
        "--no-progress"), log_dir=tmp_path)
    assert proc.popen.wait(timeout=60) == 0, proc.log_text()
    log = proc.log_text()
    assert log.count("never answered") == 1, log
    assert "going on without waiting" in log
    resends = log.count("re-sending")
    assert 0 < resends <= 10, f"{resends} re-sends: only the first tick should wait\n{log}"


def test_replay_rejects_a_bag_without_bus_messages(tmp_path: Path) -> None:
    from mazebot.common.errors import MazebotError
    from mazebot.services.recorder.replay import replay

    w = BagWriter(tmp_path / "e.mcap", namespace="bot")
    w.finish()
    with pytest.raises(MazebotError, match="no recorded bus messages"):
        replay(read_bag(tmp_path / "e.mcap"), BusConfig(), progress=False)


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(60)
def test_replay_to_a_dead_endpoint_fails_in_bounded_time_naming_it(tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "r.mcap", ticks=3)
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    t0 = time.monotonic()
    done = subprocess.run(mazebot_cmd("replay", str(bag.path), "--connect", endpoint,
                                      "--connect-timeout", "2", "--no-progress"),
                          capture_output=True, text=True, timeout=40, env=python_env())
    elapsed = time.monotonic() - t0
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"no zenoh router answered at {endpoint} within 2 s" in done.stderr, done.stderr
    assert elapsed < 20, f"took {elapsed:.1f} s"


def cut_bag(tmp_path: Path, *, ticks: int = 40, keep: float = 0.6) -> Path:
    """A recording of several chunks without summary nor footer, cut at ``keep`` of its
    bytes (a recorder killed mid-run)."""
    full = tmp_path / "full.mcap"
    w = BagWriter(full, namespace="bot", flush_interval_s=0.0)
    w.record_maze(seed_maze().to_info())
    records = ((record_key(topic), encode(msg)) for topic, msg in lockstep_run(ticks))
    return write_chunked_and_cut(w, records, full, tmp_path / "part.mcap", every=30,
                                 keep=keep)


@pytest.mark.system
@pytest.mark.timeout(90)
def test_replay_of_a_truncated_recording_publishes_what_it_recovered_and_exits_3(
        router: str, tmp_path: Path) -> None:
    part = cut_bag(tmp_path)
    bag = read_bag(part)
    assert not bag.complete and bag.chunks > 0
    recovered = len(bus_messages(bag))
    assert recovered > 0
    got: queue.Queue[str] = queue.Queue()
    with Bus(BusConfig(connect=[router], namespace="cut"), "pytest") as bus:
        bus.subscribe_raw("cut/**", lambda k, d, ts: got.put(k))
        done = subprocess.run(mazebot_cmd(
            "replay", str(part), "--rate", "20", "--remap", "cut", "--connect", router,
            "--wait-subscribers", "10", "--no-progress"),
            capture_output=True, text=True, timeout=60, env=python_env())
        assert done.returncode == EXIT_TRUNCATED, done.stdout + done.stderr
        wait_until(lambda: got.qsize() >= recovered, timeout_s=10,
                   what=f"the {recovered} recovered messages")
    assert f"replay done: {recovered} messages published" in done.stdout, done.stdout
    assert "is truncated" in done.stderr and f"exit {EXIT_TRUNCATED}" in done.stderr


@pytest.mark.system
@pytest.mark.timeout(90)
def test_loop_replays_the_recording_again_until_interrupted(router: str,
                                                            tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "r.mcap", ticks=3)
    expected = Counter((record_key(t, "loop"), encode(m)) for t, m in lockstep_run(3))
    got: queue.Queue[tuple[str, bytes]] = queue.Queue()
    with Bus(BusConfig(connect=[router], namespace="loop"), "pytest") as bus:
        bus.subscribe_raw("loop/**", lambda k, d, ts: got.put((k, d)))
        proc = start_process("replay", mazebot_cmd(
            "replay", str(bag.path), "--loop", "--rate", "2", "--remap", "loop",
            "--connect", router, "--wait-subscribers", "10", "--no-progress"),
            log_dir=tmp_path)
        seen: Counter[tuple[str, bytes]] = Counter()
        deadline = time.monotonic() + 30
        while any(seen[k] < 2 * n for k, n in expected.items()):
            try:
                item = got.get(timeout=max(deadline - time.monotonic(), 0.0))
            except (queue.Empty, ValueError):
                item = None
            if item is None or time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for a second pass; got {seen}\n"
                                     f"{proc.log_text()}")
            assert item in expected, item
            seen[item] += 1
        assert proc.popen.poll() is None, "the looping replay ended by itself"
        assert proc.stop() == 0, proc.log_text()
    assert "replay done" in proc.log_text()
