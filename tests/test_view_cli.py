"""The command-line surface around the live view: the view program in the stack (off by
default), ``mazebot`` alone, ``bench --help``, ``sim --help`` without pybullet's banner, help
without reST markup, and ``mazebot run``'s progress line."""

from __future__ import annotations

import io
import socket
import subprocess
from pathlib import Path

import msgspec
import pytest

from mazebot.common.cli import main
from mazebot.common.errors import ConfigError
from mazebot.common.helptext import install, plain
from mazebot.common.maze import Maze
from mazebot.common.messages import Plan
from mazebot.common.router import free_socket_path, parse_sample, router_config
from mazebot.services.launch.config import load_stack_config, stack_plan, view_socket
from mazebot.services.launch.progress import LiveLine, cells_known
from tests.helpers import free_port, mazebot_cmd, python_env


def test_the_view_program_is_known_to_the_stack_and_off_by_default(tmp_path: Path) -> None:
    cfg = load_stack_config(None)
    progs = {p.name: p for p in stack_plan(cfg, tmp_path).programs}
    assert "view" not in cfg.services and "view" not in progs
    on = msgspec.structs.replace(cfg, services=[*cfg.services, "view"], view_port=9123)
    view = {p.name: p for p in stack_plan(on, tmp_path).programs}["view"]
    assert view.command[3:5] == ["view", "--config"]
    assert view.autostart and view.command[-4:] == ["--connect-timeout", "0", "--port", "9123"]
    assert "--connect" in view.command  # it joins the stack's router like any service


def test_view_connect_gives_up_as_the_other_tools_do(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """A user's ``mazebot view --connect`` with no router there fails in one line (the
    stack's own view program waits without limit: ``--connect-timeout 0``)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    assert main(["view", "--connect", endpoint, "--port", "0", "--connect-timeout",
                 "0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"no zenoh router answered at {endpoint} within 0.5 s" in err[0]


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
        "mazebot view: see services/view/ and LiveView")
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


def test_the_stack_gives_the_view_a_sampled_socket_on_its_router(tmp_path: Path) -> None:
    on = msgspec.structs.replace(load_stack_config(None), router="auto",
                                 services=[*load_stack_config(None).services, "view"])
    progs = {p.name: p.command for p in stack_plan(on, tmp_path / "run").programs}
    sock = str((tmp_path / "run").resolve() / "view.sock")
    router, view = progs["router"], progs["view"]
    assert router[router.index("--sampled-socket") + 1] == sock
    samples = {router[i + 1] for i, w in enumerate(router) if w == "--sample"}
    assert samples == {f"bot/{k}=20" for k in ("odom", "scan", "obstacles", "cmd_vel",
                                                "recorder/ack")}
    assert view[view.index("--connect") + 1] == f"unixsock-stream/{sock}"
    # Every other service joins over TCP: the router thins only the socket's link.
    assert progs["planner"][progs["planner"].index("--connect") + 1].startswith("tcp/")


def test_a_view_taking_every_sample_joins_over_tcp(tmp_path: Path) -> None:
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "view.toml").write_text("sample_hz = 0\n")
    cfg = msgspec.structs.replace(load_stack_config(None, config_dir=conf), router="auto")
    cfg = msgspec.structs.replace(cfg, services=[*cfg.services, "view"])
    progs = {p.name: p.command for p in stack_plan(cfg, tmp_path / "run").programs}
    assert "--sampled-socket" not in progs["router"]
    assert progs["view"][progs["view"].index("--connect") + 1].startswith("tcp/")


def test_a_run_folder_too_deep_for_a_socket_address_gets_a_short_socket(tmp_path: Path
                                                                        ) -> None:
    deep = tmp_path.joinpath(*["d" * 40] * 4)
    path = view_socket(deep)
    assert len(str(path).encode()) <= 100 and path.name.startswith("mazebot-view-")
    assert view_socket(deep) == path and view_socket(deep / "other") != path


def test_sampled_socket_errors_name_the_flag(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--sample bot/odom: expected KEY=HZ"):
        parse_sample(["bot/odom"])
    with pytest.raises(ConfigError, match="--sample bot/odom=0: expected KEY=HZ with HZ > 0"):
        parse_sample(["bot/odom=0"])
    assert parse_sample(["bot/odom=20", "bot/scan=2.5"]) == {"bot/odom": 20.0,
                                                            "bot/scan": 2.5}
    plain_file = tmp_path / "file"
    plain_file.write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a socket"):
        free_socket_path(plain_file)
    # A socket file nobody accepts on (a router that was killed) is cleared ...
    stale = tmp_path / "stale.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(str(stale))
    free_socket_path(stale)
    assert not stale.exists()
    # ... one a live router listens on is not.
    live = tmp_path / "live.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(str(live))
        s.listen(1)
        with pytest.raises(ConfigError, match="another router is listening there"):
            free_socket_path(live)
    cfg = tmp_path / "router.json5"
    cfg.write_text('{ listen: { endpoints: ["unixsock-stream/' + str(tmp_path / "x.sock")
                   + '"] } }')
    with pytest.raises(ConfigError, match="cannot be used with --sampled-socket"):
        router_config(cfg, secrets=tmp_path, sampled_socket=str(tmp_path / "v.sock"))


def test_the_run_finds_the_view_s_url_in_its_log(tmp_path: Path) -> None:
    from mazebot.services.launch.supervise import view_url_in_log

    log = tmp_path / "view.log"
    assert view_url_in_log(log) == ""  # not started yet
    log.write_text("2026-01-01 INFO mazebot.view: starting\n")
    assert view_url_in_log(log) == ""
    with log.open("a") as f:
        f.write("view ready: bot/* on ws://127.0.0.1:40123\n")
    assert view_url_in_log(log) == "ws://127.0.0.1:40123"
