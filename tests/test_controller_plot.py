"""``mazebot plot pid`` on real MCAP bytes written here as the recorder writes them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from mcap.writer import Writer

from mazebot.common import topics as T
from mazebot.common.errors import BagError
from mazebot.common.messages import Odometry, Plan, encode, json_schema
from mazebot.services.controller.core import ControlInputs, Controller
from mazebot.services.controller.plot import cli, plot_pid, read_run
from tests.unicycle import Unicycle

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TICK_NS = 100_000_000


def write_run(path: Path, *, ns: str = "test", ticks: int = 120, finish: bool = True,
              bad_cmd_at: int | None = None) -> None:
    """A short recorded run: the controller drives a unicycle (0.5,0.5) -> (1.5,0.5) ->
    (1.5,1.5); ``bad_cmd_at``: a cmd_vel payload that does not decode after that tick's."""
    f = open(path, "wb")  # noqa: SIM115 - closed below, or left unfinished on purpose
    w = Writer(f, chunk_size=4096)
    w.start(profile="", library="test")
    chans = {}
    for topic in (T.ODOM, T.PLANNER, T.CMD_VEL):
        sid = w.register_schema(name=topic.type.__name__, encoding="jsonschema",
                                data=json.dumps(json_schema(topic.type)).encode())
        chans[topic.name] = w.register_channel(topic=topic.key(ns), message_encoding="json",
                                               schema_id=sid)
    ctl = Controller()
    robot = Unicycle(0.5, 0.5, 0.0)
    wps = [(0.5, 0.5), (1.5, 0.5), (1.5, 1.5)]
    idx = 0
    for k in range(ticks):
        stamp = k * TICK_NS
        if idx < len(wps) - 1 and math.hypot(robot.x_m - wps[idx][0],
                                             robot.y_m - wps[idx][1]) < 0.1:
            idx += 1
        odom = Odometry(stamp_ns=stamp, x_m=robot.x_m, y_m=robot.y_m, yaw_rad=robot.yaw_rad)
        plan = Plan(stamp_ns=stamp, status="exploring", path=[], next_x_m=wps[idx][0],
                    next_y_m=wps[idx][1], planner="test")
        cmd = ctl.step(ControlInputs.from_messages(stamp, odom, plan)).to_message(stamp)
        for name, msg in (("odom", odom), ("planner", plan), ("cmd_vel", cmd)):
            w.add_message(chans[name], log_time=stamp, data=encode(msg), publish_time=stamp)
        if k == bad_cmd_at:
            w.add_message(chans["cmd_vel"], log_time=stamp, data=b'{"stamp_ns": "soon"}',
                          publish_time=stamp)
        robot.step(cmd.linear_mps, cmd.angular_radps, 0.1)
    if not finish:  # the recorder was killed: no summary, the last chunk lost
        f.flush()
        f.close()
        return
    w.finish()
    f.close()


def test_plot_pid_writes_a_png(tmp_path: Path) -> None:
    bag = tmp_path / "run.mcap"
    write_run(bag)
    run = read_run(bag)
    assert run.namespace == "test"
    assert len(run.commands) == len(run.odoms) == len(run.plans) == 120
    assert [c.stamp_ns for c in run.commands] == sorted(c.stamp_ns for c in run.commands)
    out = tmp_path / "figs" / "pid.png"
    assert cli(["pid", str(bag), "-o", str(out)]) == 0
    data = out.read_bytes()
    assert data.startswith(PNG_SIGNATURE) and len(data) > 20_000


def test_plot_skips_and_counts_a_command_that_does_not_decode(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "run.mcap"
    write_run(bag, ticks=40, bad_cmd_at=20)
    run = read_run(bag)
    assert run.rejected == 1
    assert [c.stamp_ns for c in run.commands] == [k * TICK_NS for k in range(40)]
    assert cli(["pid", str(bag), "-o", str(tmp_path / "p.png")]) == 0
    assert "(40 commands, 1 malformed skipped)" in capsys.readouterr().out


def test_plot_reads_an_unfinished_recording(tmp_path: Path) -> None:
    bag = tmp_path / "killed.mcap"
    write_run(bag, ticks=300, finish=False)
    run = read_run(bag)
    assert 0 < len(run.commands) <= 300
    plot_pid(run, tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes().startswith(PNG_SIGNATURE)


def test_plot_rejects_a_non_mcap_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("this is not a recording\n")
    with pytest.raises(BagError, match="not an MCAP file"):
        read_run(bogus)
    assert cli(["pid", str(bogus), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "mazebot plot: error:" in err and "notes.mcap" in err and "not an MCAP file" in err
    assert not (tmp_path / "x.png").exists()
    assert cli(["pid", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "y.png")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_plot_namespace_selection(tmp_path: Path) -> None:
    bag = tmp_path / "run.mcap"
    write_run(bag, ns="bot", ticks=10)
    assert read_run(bag, namespace="bot").namespace == "bot"
    with pytest.raises(BagError, match="no channel other/cmd_vel"):
        read_run(bag, namespace="other")
