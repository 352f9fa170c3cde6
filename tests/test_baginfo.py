"""``mazebot bag info``: a finished recording, a truncated one (exit 3, says what it
recovered), not-MCAP input (exit 2, a clear error)."""

from __future__ import annotations

import re
import subprocess
from collections import Counter
from pathlib import Path

import pytest

from mazebot.common.messages import encode
from mazebot.services.recorder.baginfo import EXIT_TRUNCATED, bag_info, cli
from mazebot.services.recorder.writer import BagWriter
from tests.recorder_samples import lockstep_run, seed_maze


def make_bag(path: Path, ticks: int = 40, *, finish: bool = True) -> Counter[str]:
    w = BagWriter(path, namespace="bot", metadata={"maze": "seed.txt", "planner": "astar"},
                  flush_interval_s=0.0)
    w.record_maze(seed_maze().to_info())
    for topic, msg in lockstep_run(ticks):
        w.record(topic.key("bot"), encode(msg))
        if msg.stamp_ns % 1_000_000_000 == 0:
            w.flush()
    if finish:
        w.finish()
    else:
        w.flush()
    return Counter(w.counts)


def test_info_of_a_finished_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    path = tmp_path / "run.mcap"
    counts = make_bag(path)
    assert cli(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Complete:          yes" in out
    assert "Duration:          3.900 s" in out
    assert f"Messages:          {sum(counts.values())}" in out
    assert "maze=seed.txt" in out and "planner=astar" in out
    for topic, schema, enc in (("bot/odom", "mazebot.Odometry", "json"),
                               ("bot/foxglove/walls", "foxglove.SceneUpdate", "protobuf"),
                               ("bot/foxglove/tf", "foxglove.FrameTransforms", "protobuf")):
        assert re.search(rf"^  {topic} +{schema} .* {enc}$", out, re.M), out
    odom = next(ln for ln in out.splitlines() if ln.strip().startswith("bot/odom "))
    assert f" {counts['bot/odom']} " in odom and "10.00 Hz" in odom
    info = bag_info(path)
    assert info.rate_hz("bot/scan") == pytest.approx(5.0)
    assert dict(Counter({t: s.count for t, s in info.topics.items()})) == dict(counts)


@pytest.mark.parametrize("cut", [0.5, 0.8, 0.97])
def test_truncated_recording_is_recovered_up_to_its_last_complete_chunk(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], cut: float) -> None:
    full = tmp_path / "full.mcap"
    make_bag(full, finish=False)
    data = full.read_bytes()
    part = tmp_path / "part.mcap"
    part.write_bytes(data[:int(len(data) * cut)])
    assert cli(["info", str(part)]) == EXIT_TRUNCATED
    cap = capsys.readouterr()
    assert "Complete:          NO" in cap.out
    assert "is truncated" in cap.err and "Recovered" in cap.err
    whole = bag_info(full)
    got = bag_info(part)
    assert 0 < got.count <= whole.count
    assert got.bag.chunks < whole.bag.chunks or cut > 0.9
    assert f"Recovered {got.count} messages in {got.bag.chunks} complete chunks" in cap.err


@pytest.mark.parametrize("content", [b"", b"hello, not a bag\n", b"\x89MCAP1\r\n" + b"0" * 40])
def test_not_mcap_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                   content: bytes) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    assert cli(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert "not an MCAP file" in err and str(path) in err


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["info", str(tmp_path / "nope.mcap")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_info_into_a_pipe_closed_early_ends_without_a_traceback(tmp_path: Path) -> None:
    """``mazebot bag info FILE | head``: the reader has gone before the output is written
    (closed here before the command starts writing, so every write meets a closed pipe)."""
    import os

    from tests.helpers import mazebot_cmd, python_env

    path = tmp_path / "run.mcap"
    make_bag(path)
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        info = subprocess.run([*mazebot_cmd(), "bag", "info", str(path)], env=python_env(),
                              stdout=write_end, stderr=subprocess.PIPE, timeout=60)
    finally:
        os.close(write_end)
    err = info.stderr.decode()
    assert info.returncode == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
