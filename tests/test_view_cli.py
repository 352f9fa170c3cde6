"""The command-line surface around the live view: the view program in the stack (off by
default), ``mazebot`` alone, ``bench --help``, ``sim --help`` without pybullet's banner, help
without reST markup, and ``mazebot run``'s progress line."""

from __future__ import annotations

import io
import subprocess
from pathlib import Path

import msgspec
import pytest
from mazebot.common.cli import main
from mazebot.common.helptext import install, plain
from mazebot.common.maze import Maze
from mazebot.common.messages import Plan
from mazebot.services.launch.config import load_stack_config, stack_plan
from mazebot.services.launch.progress import LiveLine, cells_known

from tests.helpers import mazebot_cmd, python_env


def test_the_view_program_is_known_to_the_stack_and_off_by_default(tmp_path: Path) -> None:
    cfg = load_stack_config(None)
    progs = {p.name: p for p in stack_plan(cfg, tmp_path).programs}
    assert "view" not in cfg.services and "view" not in progs
    on = msgspec.structs.replace(cfg, services=[*cfg.services, "view"], view_port=9123)
    view = {p.name: p for p in stack_plan(on, tmp_path).programs}["view"]
    assert view.command[3:5] == ["view", "--config"]
    assert view.autostart and view.command[-2:] == ["--port", "9123"]
    assert "--connect" in view.command  # it joins the stack's router like any service


def test_mazebot_alone_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and "usage: mazebot" in cap.err and "  view " in cap.err
    assert main(["--help"]) == 0 and "  topic " in capsys.readouterr().out


def test_bench_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert "view" in out and "stack" in out
    assert main(["bench"]) == 2


def test_sim_help_without_the_pybullet_banner() -> None:
    r = subprocess.run(mazebot_cmd("sim", "--help"), env=python_env(), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("usage: mazebot sim"), r.stdout
    assert "pybullet" not in r.stdout + r.stderr


def test_help_texts_without_rest_markup() -> None:
    assert plain("``mazebot view``: see :mod:`mazebot.services.view` and "
                 ":class:`~mazebot.services.view.live.LiveView`") == (
        "mazebot view: see mazebot.services.view and LiveView")
    install()
    from mazebot.services.recorder.node import build_parser

    text = build_parser().format_help()
    assert "``" not in text and ":class:" not in text and "BagWriter" in text


def test_the_progress_line_is_redrawn_in_place_with_cells_known() -> None:
    known = Maze.empty(3, 2).unknown_copy()
    for d, state in zip("NESW", (0, 0, 1, 1), strict=True):
        known.set_wall((0, 0), d, state)
    known.set_wall((2, 1), "N", 1)  # one side of another cell: not known yet
    out = io.StringIO()
    t = [10.0]
    line = LiveLine(enabled=True, cells=6, t0=lambda: 0.0, out=out, clock=lambda: t[0])
    assert cells_known(known.to_wallmap(stamp_ns=0, version=1)) == 1
    line.on_message(known.to_wallmap(stamp_ns=0, version=1), 0)
    plan = Plan(stamp_ns=200_000_000_000, status="exploring", path=[(0, 0), (1, 0), (2, 0)],
                next_x_m=1.5, next_y_m=0.5, planner="astar")
    line.on_message(plan, 3)
    line.on_message(plan, 3)  # within every_s: not redrawn
    t[0] = 20.0
    line.on_message(plan, 4)
    line.newline()
    text = out.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and "\n" not in text[:-1]
    assert "moves 4  cell (0, 0)  cells known 1/6  plan 2 to go   10.0x real time" in text
    quiet = io.StringIO()
    off = LiveLine(enabled=False, cells=6, t0=lambda: 0.0, out=quiet)
    off.on_message(plan, 1)
    off.newline()
    assert quiet.getvalue() == ""
