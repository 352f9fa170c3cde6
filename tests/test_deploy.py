"""The shipped configuration files decode strictly and agree where they must; the
supervisord configuration generated per run is complete and read by supervisord as meant."""

from __future__ import annotations

import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgspec
import pytest

from mazebot.common.config import deploy_path, load_config
from mazebot.common.errors import ConfigError
from mazebot.common.mazeio import seed_maze_path
from mazebot.services.controller.core import ControllerConfig
from mazebot.services.launch.config import (
    ALL_SERVICES,
    StackPlan,
    load_stack_config,
    stack_plan,
)
from mazebot.services.planner.node import PlannerConfig
from mazebot.services.range_detect.node import RangeConfig
from mazebot.sim.config import SimConfig
from tests.helpers import mazebot_cmd, python_env


def test_every_service_config_decodes() -> None:
    sim = load_config(deploy_path("sim.toml"), SimConfig)
    rng = load_config(deploy_path("range_detect.toml"), RangeConfig)
    planner = load_config(deploy_path("planner.toml"), PlannerConfig)
    ctl = load_config(deploy_path("controller.toml"), ControllerConfig)
    stack = load_stack_config(None)
    assert set(stack.services) == set(ALL_SERVICES)
    # Range detection models the simulator's walls: the two must describe the same world.
    assert rng.detector.wall_thickness_m == sim.wall_thickness_m
    # Cell sensing must have decided a cell's walls by the tick the planner sees arrival.
    assert rng.detector.sense_radius_m >= planner.arrive_tol_m
    # The controller's hold zone sits inside the planner's arrival tolerance, or the robot
    # would stop short of arriving.
    assert ctl.reached_tolerance_m < planner.arrive_tol_m
    # The seed's gains (docs/seed.md#gains) are the shipped values.
    assert (ctl.distance.kp, ctl.distance.ki, ctl.distance.kd) == (1.5, 0.5, 0.5)
    assert (ctl.heading.kp, ctl.heading.ki, ctl.heading.kd) == (1.5, 0.0, 0.5)


def test_host_configs_decode() -> None:
    for name in ("hosts/robot.toml", "hosts/workstation.toml"):
        cfg = load_stack_config(deploy_path(name))
        assert set(cfg.services) <= set(ALL_SERVICES), name


def test_a_bad_value_names_the_file_and_field(tmp_path: Path) -> None:
    p = tmp_path / "controller.toml"
    p.write_text("[distance]\nkp = 'fast'\n")
    with pytest.raises(ConfigError, match=r"controller\.toml: .*\$\.distance\.kp"):
        load_config(p, ControllerConfig)
    p.write_text("no_such_option = 1\n")
    with pytest.raises(ConfigError, match=r"no_such_option"):
        load_config(p, ControllerConfig)


# ----- the generated supervisord.conf --------------------------------------------------------
def _plan(tmp_path: Path, **changes: object) -> StackPlan:
    cfg = msgspec.structs.replace(load_stack_config(None), router="auto", **changes)
    return stack_plan(cfg, tmp_path / "run")


def _supervisord_programs(conf: Path) -> dict[str, Any]:
    """The programs as supervisord itself reads ``conf`` (its own parser and expansion)."""
    from supervisor.options import ServerOptions

    opts = ServerOptions()
    opts.configfile = str(conf)
    opts.process_config(do_usage=False)
    return {pc.name: pc for group in opts.process_group_configs for pc in group.process_configs}


def test_the_generated_conf_is_complete_and_supervisord_reads_every_setting(
        tmp_path: Path) -> None:
    plan = _plan(tmp_path)
    conf = plan.write()
    assert conf == tmp_path / "run" / "supervisord.conf"
    text = conf.read_text()
    assert "ENV_" not in text and "planner_flags=none" not in text
    progs = _supervisord_programs(conf)
    assert set(progs) == {*ALL_SERVICES, "crashguard"}
    for prog in plan.programs:
        pc = progs[prog.name]
        # The full command line, with the venv's python running the package's CLI.
        assert shlex.split(pc.command) == prog.command
        assert prog.command[:3] == [sys.executable, "-m", "mazebot.common.cli"]
        assert prog.command[3] == prog.name
        assert pc.autostart is True and pc.autorestart is False
        assert pc.startsecs == 1 and pc.stopsignal == signal.SIGINT
        assert pc.stopasgroup is True and pc.killasgroup is True
        assert pc.stdout_logfile == str(tmp_path / "run" / "logs" / f"{prog.name}.log")
        assert pc.startretries == (0 if prog.name == "sim" else 5), prog.name
    assert [progs[n].priority for n in ("router", "recorder", "planner", "sim")] == \
        [10, 20, 30, 40]
    guard = shlex.split(progs["crashguard"].command)
    assert guard[1:] == ["-m", "mazebot.services.launch.crashguard", "--delay", "1",
                         "--limit", "5", "--exclude", "sim"]
    # The unix socket of the run folder, for supervisorctl -c <conf>.
    assert f"serverurl = unix://{tmp_path / 'run' / 'supervisor.sock'}" in text


def test_a_maze_path_with_a_space_and_a_percent_reaches_each_service_as_one_argument(
        tmp_path: Path) -> None:
    maze = tmp_path / "my mazes" / "50% seed.txt"
    maze.parent.mkdir()
    shutil.copy(seed_maze_path(), maze)
    plan = _plan(tmp_path, maze=str(maze))
    progs = _supervisord_programs(plan.write())
    for name in ("sim", "planner", "range_detect"):
        args = shlex.split(progs[name].command)
        assert args[args.index("--maze") + 1] == str(maze), name
    assert f"maze={maze}" in shlex.split(progs["recorder"].command)


def test_a_path_supervisord_would_cut_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="supervisord reads as a comment"):
        _plan(tmp_path, maze=str(tmp_path / "a ;b.txt")).supervisord_conf()


def test_planner_flags_are_recorded_as_a_plain_value_the_replay_parses(
        tmp_path: Path) -> None:
    from mazebot.services.recorder.node import parse_meta
    from mazebot.services.recorder.replay_planner import recorded_planner_flags

    class Meta:
        def __init__(self, meta: dict[str, str]) -> None:
            self._meta = meta

        def meta(self, key: str) -> str | None:
            return self._meta.get(key)

    for diagonal, flags in ((False, []), (True, ["--diagonal"])):
        rec = next(p for p in _plan(tmp_path, diagonal=diagonal).programs
                   if p.name == "recorder")
        metas = [rec.command[i + 1] for i, w in enumerate(rec.command) if w == "--meta"]
        meta = parse_meta(metas)
        assert meta["planner_flags"] == " ".join(flags)
        assert recorded_planner_flags(Meta(meta)) == flags  # type: ignore[arg-type]


def test_only_this_hosts_services_start(tmp_path: Path) -> None:
    plan = _plan(tmp_path, services=["router", "sim"])
    progs = _supervisord_programs(plan.write())
    assert {n for n, pc in progs.items() if pc.autostart} == {"router", "sim", "crashguard"}


def test_a_config_folder_overrides_files_one_by_one_and_every_program_gets_it(
        tmp_path: Path) -> None:
    d = tmp_path / "conf"
    (d / "zenoh").mkdir(parents=True)
    (d / "planner.toml").write_text(deploy_path("planner.toml").read_text())
    (d / "bus.toml").write_text(deploy_path("bus.toml").read_text())
    (d / "zenoh" / "robot.json5").write_text(deploy_path("zenoh/robot.json5").read_text())
    (d / "stack.toml").write_text('router = "auto"\nplanner = "astar"\n'
                                  'router_config = "deploy/zenoh/robot.json5"\n')
    cfg = load_stack_config(None, config_dir=d)
    assert cfg.planner == "astar" and cfg.config_dir == str(d.resolve())
    plan = stack_plan(cfg, tmp_path / "run")
    cmd = {p.name: p.command for p in plan.programs}

    def arg(name: str, flag: str) -> str:
        return cmd[name][cmd[name].index(flag) + 1]

    assert arg("planner", "--config") == str(d / "planner.toml")
    assert arg("sim", "--config") == str(deploy_path("sim.toml"))  # not overridden
    for name in ("sim", "planner", "range_detect", "controller", "recorder"):
        assert arg(name, "--bus-config") == str(d / "bus.toml"), name
    assert arg("router", "--config") == str(d / "zenoh" / "robot.json5")
    # Without a router_config: the folder's zenoh/router.json5, else the shipped one.
    plan = stack_plan(msgspec.structs.replace(cfg, router_config=""), tmp_path / "run")
    router = next(p.command for p in plan.programs if p.name == "router")
    assert router[router.index("--config") + 1] == str(deploy_path("zenoh/router.json5"))
    with pytest.raises(ConfigError, match="not a folder"):
        load_stack_config(None, config_dir=tmp_path / "nope")


def test_up_print_shows_the_process_graph_without_starting_anything(tmp_path: Path) -> None:
    conf = tmp_path / "stack.toml"
    conf.write_text('router = "auto"\nservices = ["router", "sim"]\n')
    out = subprocess.run(mazebot_cmd("up", "--print", "--config", str(conf), "--run-dir",
                                     str(tmp_path / "run")),
                         capture_output=True, text=True, env=python_env(), timeout=60)
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(": ", 1) for line in out.stdout.splitlines())
    # The host with the clock and the router also follows the run, and ends it (--until goal).
    assert set(lines) == {*ALL_SERVICES, "monitor"}
    assert lines["planner"].endswith("(not on this host)")
    assert "--await range_detect planner controller recorder run" in lines["sim"]
    assert lines["monitor"].endswith(f"monitor --run-dir {tmp_path / 'run'}")
    assert not (tmp_path / "run").exists()


def test_recording_gaps_are_counted_in_the_ticks_of_the_run_s_own_sim_toml(tmp_path: Path
                                                                            ) -> None:
    from mazebot.common.messages import Odometry
    from mazebot.services.launch.config import sim_tick_ns
    from mazebot.services.launch.monitor import recording_gaps

    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "sim.toml").write_text("tick_s = 0.05\nscan_hz = 10.0\n")
    tick_ns = sim_tick_ns(load_stack_config(None, config_dir=conf))
    assert tick_ns == 50_000_000
    odoms = [Odometry(stamp_ns=k * tick_ns, x_m=0.5, y_m=0.5, yaw_rad=0.0)
             for k in (*range(10), *range(11, 20))]
    # One tick of 0.05 s missing: a gap at this run's tick, none at the default 0.1 s one.
    assert recording_gaps(odoms, tick_ns=tick_ns) == [[0.45, 0.55]]
    assert recording_gaps(odoms) == []
