"""A fleet through Zenoh: every program a process under supervisord, through the run's
authenticated router (``mazebot run --robots N --bus zenoh``, ``run_fleet(...,
bus="zenoh")``).

The programs: the router (the fleet's ACL: :func:`~mazebot.common.security.fleet_roles`),
``sim`` (``mazebot fleet sim``: one world, a clock per robot), ``recorder`` (``mazebot fleet
recorder``: one MCAP), and for each robot ``botk-range_detect``, ``botk-controller`` (the
single robot's programs under the robot's namespace and identity) and ``botk-planner``
(``mazebot fleet planner``: a replica of the fleet's decisions). A robot's range detection
and controller are restarted when they crash, as a single robot's; the simulator and the
planners are not (a new world would start at tick 0; a new replica would not know the
rounds so far): a planner that dies loses its robot, and the others finish the task.

The run ends when a planner announces the fleet's outcome (``botk/events/planner``, "fleet:
..."), the simulator exits, or the timeout. The result is read from what the programs write
on exit: each planner's ``fleet-<robot>.json`` (the first one there) and the simulator's
``fleet-sim.json``.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import msgspec

from mazebot.common import pipeline as P
from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.config import deploy_path
from mazebot.common.errors import MazebotError
from mazebot.common.maze import Maze
from mazebot.common.messages import Cell, Event, Odometry

from .config import (
    Program,
    StackConfig,
    StackPlan,
    bus_argv,
    crashguard_argv,
    credentials_file,
    secrets_folder,
    service_argv,
    stack_plan,
)
from .fleetresult import ROBOT_SERVICES, FleetRunResult, from_programs
from .supervise import LaunchError, Supervisor

log = logging.getLogger("mazebot.fleet")

#: Fleet programs never restarted by the crash guard (see the module's doc).
NEVER_RESTARTED = ("sim", "recorder")


def fleet_plan(cfg: StackConfig, run_dir: Path, *, maze_file: Path, names: Sequence[str],
               starts: Sequence[Cell], planner: str, sensing: str, task: str,
               record: bool, lost_after_s: float, absent_s: float) -> StackPlan:
    """The fleet's programs for ``run_dir`` (nothing is started or written)."""
    # The router on a free loopback port, as a single robot's run's.
    base = stack_plan(msgspec.structs.replace(cfg, services=["router"], router="auto"),
                      run_dir)
    router = next(p for p in base.programs if p.name == "router")
    connect = base.connect
    secrets = secrets_folder(cfg, run_dir)
    conf_dir = cfg.config_folder()
    robots = ",".join(names)
    cells = ";".join(f"{x},{y}" for x, y in starts)
    py = sys.executable

    def bus_args(ns: str, identity: str) -> list[str]:
        return bus_argv(conf_dir=conf_dir, connect=connect, namespace=ns,
                        credentials=credentials_file(secrets, identity))

    # Each robot's range detection and controller: the single robot's programs, from their
    # rows of the table, under the robot's namespace and identity.
    values: dict[str, str | list[str]] = {"maze": str(maze_file), "sensing": sensing,
                                          "mode": "lockstep"}

    awaited = ["range_detect", "planner", "controller", *(["recorder"] if record else [])]
    programs = [router, Program("sim", [
        py, "-m", P.CLI_MODULE, "fleet", "sim", *bus_args(names[0], "sim"),
        "--config", str(deploy_path("sim.toml", config_dir=conf_dir)),
        "--maze", str(maze_file), "--robots", robots, "--starts", cells,
        "--absent-s", f"{absent_s:g}", "--summary", str(run_dir / "fleet-sim.json"),
        "--await", *awaited], 40, True, startretries=0)]
    if record:
        programs.append(Program("recorder", [
            py, "-m", P.CLI_MODULE, "fleet", "recorder", *bus_args(names[0], "recorder"),
            "--robots", robots, "--out", str(run_dir / "run.mcap"),
            "--meta", f"maze={maze_file}", "--meta", f"planner={planner}",
            "--meta", f"sensing={sensing}", "--meta", f"task={task}",
            "--meta", f"starts={cells}", "--meta", "mode=lockstep"], 20, True,
            startretries=0, stopwaitsecs=20))
    for ns in names:
        for name in ROBOT_SERVICES:
            programs.append(Program(f"{ns}-{name}", service_argv(
                P.find(name), values, conf_dir=conf_dir, connect=connect, namespace=ns,
                credentials=credentials_file(secrets, f"{ns}-{name}")), 30, True))
        programs.append(Program(f"{ns}-planner", [
            py, "-m", P.CLI_MODULE, "fleet", "planner", *bus_args(ns, f"{ns}-planner"),
            "--robot", ns, "--robots", robots, "--starts", cells, "--maze", str(maze_file),
            "--planner", planner, "--sensing", sensing, "--task", task,
            "--lost-after-s", f"{lost_after_s:g}",
            "--out", str(run_dir / f"fleet-{ns}.json")], 30, True, startretries=0))
    crashguard = crashguard_argv(cfg, [*NEVER_RESTARTED, *(f"{ns}-planner" for ns in names)])
    return StackPlan(cfg, run_dir, base.router, programs, crashguard)


#: The run folder's record of the fleet it runs, for the monitor of ``mazebot up``.
LAYOUT_FILE = "fleet.json"


class FleetLayout(msgspec.Struct, frozen=True, kw_only=True):
    """What a fleet run folder runs (``fleet.json``)."""

    names: list[str]
    task: str
    connect: str
    timeout_s: float


def prepare_fleet(maze: Maze, *, names: Sequence[str], starts: Sequence[Cell],
                  planner: str, sensing: str, task: str, cfg: StackConfig, out: Path,
                  lost_after_s: float, absent_s: float, record: bool,
                  monitor: bool = False) -> StackPlan:
    """Write the fleet's run folder: the maze, the programs' supervisord config, fresh
    fleet credentials (or the deployment's), ``fleet.json``. With ``monitor``, also the
    program that follows the run and ends it (``mazebot up --robots``)."""
    from mazebot.common.mazeio import save_maze
    from mazebot.common.security import write_fleet_secrets

    out.mkdir(parents=True, exist_ok=True)
    maze_file = out / f"{maze.name or 'maze'}.txt"
    save_maze(maze, maze_file)
    plan = fleet_plan(cfg, out, maze_file=maze_file, names=names, starts=starts,
                      planner=planner, sensing=sensing, task=task, record=record,
                      lost_after_s=lost_after_s, absent_s=absent_s)
    if monitor:
        plan.programs.append(Program("monitor", [
            sys.executable, "-m", P.CLI_MODULE, "fleet", "monitor", "--run-dir", str(out)],
            60, True, startretries=0))
    (out / "logs").mkdir(exist_ok=True)
    if not cfg.secrets:
        write_fleet_secrets(plan.secrets, robots=list(names))
    plan.conf_path.write_text(plan.supervisord_conf())
    (out / LAYOUT_FILE).write_bytes(msgspec.json.encode(FleetLayout(
        names=list(names), task=task, connect=plan.connect, timeout_s=cfg.timeout_s)))
    for old in ("summary.json", "run.mcap", "fleet-sim.json",
                *(f"fleet-{ns}.json" for ns in names)):  # an earlier run's
        (out / old).unlink(missing_ok=True)
    return plan


def run_fleet_zenoh(maze: Maze, *, names: Sequence[str], starts: Sequence[Cell],
                    planner: str, sensing: str, task: str, cfg: StackConfig, out: Path,
                    timeout_s: float, lost_after_s: float, absent_s: float, record: bool,
                    kill: dict[str, float] | None = None) -> FleetRunResult:
    """Run the fleet's programs in ``out`` until the outcome, then stop them; the result
    from what they wrote. ``kill``: robot name -> the simulated second its planner's
    process is killed (SIGKILL)."""
    out = out.resolve()
    plan = prepare_fleet(maze, names=names, starts=starts, planner=planner, sensing=sensing,
                         task=task, cfg=cfg, out=out, lost_after_s=lost_after_s,
                         absent_s=absent_s, record=record)
    sup = Supervisor(out)
    t0 = time.perf_counter()
    sup.start(foreground=True)
    try:
        outcome = _watch(sup, plan.connect, str(plan.credentials("run")), names,
                         timeout_s=timeout_s, kill=kill or {})
        log.info("fleet run: %s", outcome)
    finally:
        sup.shutdown()
    return collect(out, names, task=task, wall_s=time.perf_counter() - t0)


def collect(out: Path, names: Sequence[str], *, task: str, wall_s: float) -> FleetRunResult:
    """The run's result from what its programs wrote on exit (the first planner's)."""
    got: dict[str, object] = {}
    for ns in names:
        path = out / f"fleet-{ns}.json"
        if path.exists():
            got["planner"] = msgspec.json.decode(path.read_bytes())
            break
    sim = out / "fleet-sim.json"
    if sim.exists():
        got["sim"] = msgspec.json.decode(sim.read_bytes())
    if "planner" not in got or "sim" not in got:
        raise LaunchError(f"fleet run: no result from the planners or the simulator "
                          f"(see {out / 'logs'})")
    return from_programs(got["planner"], got["sim"], task=task, wall_s=wall_s)


def monitor_cli(argv: list[str]) -> int:
    """``mazebot fleet monitor --run-dir D``: the program that follows a fleet ``mazebot up``
    started, stops the other programs at the run's end and writes ``summary.json``."""
    import argparse

    from mazebot.common.bus import configure_logging

    from .fleetresult import report_fleet, write_result

    p = argparse.ArgumentParser(prog="mazebot fleet monitor", description=monitor_cli.__doc__)
    p.add_argument("--run-dir", type=Path, required=True)
    a = p.parse_args(argv)
    configure_logging("INFO")
    run_dir = a.run_dir.resolve()
    try:
        layout = msgspec.json.decode((run_dir / LAYOUT_FILE).read_bytes(), type=FleetLayout)
    except (OSError, msgspec.MsgspecError) as e:
        print(f"mazebot fleet monitor: error: {run_dir / LAYOUT_FILE}: {e}", file=sys.stderr)
        return 2
    sup = Supervisor(run_dir)
    t0 = time.perf_counter()
    outcome = _watch(sup, layout.connect, str(credentials_file(run_dir / "secrets", "run")),
                     layout.names, timeout_s=layout.timeout_s, kill={})
    print(f"fleet run: {outcome}", flush=True)
    sup.stop_stages(exclude=("monitor",))
    try:
        result = collect(run_dir, layout.names, task=layout.task,
                         wall_s=time.perf_counter() - t0)
    except LaunchError as e:
        print(f"mazebot fleet monitor: error: {e}", file=sys.stderr)
        return 1
    maze = next((f for f in run_dir.glob("*.txt")), None)
    if maze is not None:
        from mazebot.common.mazeio import load_maze

        write_result(result, load_maze(maze, check_reachable=False), run_dir, figures=True)
    print(report_fleet(result, maze=maze.stem if maze else "?"), flush=True)
    return 0 if result.done else 1


def _watch(sup: Supervisor, connect: str, cred: str, names: Sequence[str], *,
           timeout_s: float, kill: dict[str, float]) -> str:
    """Until a planner announces the outcome, the simulator exits, or the timeout."""
    deadline = time.monotonic() + timeout_s
    bus = _connect(sup, connect, names[0], cred, deadline)
    got: queue.Queue[tuple[str, object]] = queue.Queue()
    try:
        for ns in names:
            def on_event(key: str, data: bytes, _ts: int | None) -> None:
                try:
                    ev = msgspec.json.decode(data, type=Event)
                except msgspec.MsgspecError:
                    return
                if ev.source == "planner" and ev.message.startswith("fleet: "):
                    got.put(("outcome", ev.message))

            bus.subscribe_raw(f"{ns}/events/**", on_event)
        if kill:
            def on_odom(key: str, data: bytes, _ts: int | None) -> None:
                try:
                    got.put(("odom", msgspec.json.decode(data, type=Odometry).stamp_ns))
                except msgspec.MsgspecError:
                    return

            bus.subscribe_raw(T.ODOM.key(names[0]), on_odom)
        pending = dict(kill)
        while time.monotonic() < deadline:
            try:
                what, value = got.get(timeout=0.5)
            except queue.Empty:
                state = sup.process("sim")["statename"]
                if state in ("EXITED", "FATAL", "STOPPED"):
                    return f"the simulator stopped ({state}): {sup.last_log_line('sim')}"
                continue
            if what == "outcome":
                return str(value)
            for robot, at_s in list(pending.items()):
                if isinstance(value, int) and value >= at_s * 1e9:
                    pid = int(sup.process(f"{robot}-planner")["pid"])
                    if pid > 0:
                        os.kill(pid, signal.SIGKILL)
                        log.warning("killed %s-planner (pid %d) at %.1f s simulated",
                                    robot, pid, value / 1e9)
                    del pending[robot]
        return f"no outcome within {timeout_s:g} s"
    finally:
        bus.close()


def _connect(sup: Supervisor, connect: str, ns: str, cred: str, deadline: float) -> Bus:
    from mazebot.common.bus import NoRouterError

    cfg = BusConfig(connect=[connect], namespace=ns, credentials=cred)
    while True:
        try:
            return Bus(cfg, "run", connect_timeout_s=0.5).__enter__()
        except NoRouterError:
            state = sup.process("router")["statename"]
            if state in ("EXITED", "FATAL") or time.monotonic() > deadline:
                raise LaunchError(f"fleet run: the router did not come up ({state}): "
                                  f"{sup.last_log_line('router')}") from None


def up_fleet(a: argparse.Namespace) -> int:
    """``mazebot up --robots N``: a fleet's programs under supervisord, daemonised; with
    ``--until goal`` (the default) its monitor program ends them with the run. A bad flag or
    file is one line, exit 2."""
    try:
        return _up_fleet(a)
    except MazebotError as e:
        print(f"mazebot up: error: {e}", file=sys.stderr)
        return 2


def _up_fleet(a: argparse.Namespace) -> int:
    from mazebot.common.mazeio import check_maze_path, load_maze, maze_file
    from mazebot.services.planner.fleet import FLEET_TASKS, fleet_starts, parse_starts

    from .config import load_stack_config
    from .preflight import check_listen_free
    from .supervise import free_run_dir, print_graph

    unsupported = [f for f, given in (("--services", a.services), ("--diagonal", a.diagonal),
                                      ("--objective", a.objective)) if given]
    if unsupported:
        raise LaunchError(f"--robots: {', '.join(unsupported)} not supported for a fleet "
                          "yet")
    task = a.task or "map"
    if task not in FLEET_TASKS:
        raise LaunchError(f"--task {task}: not a fleet's task ({', '.join(FLEET_TASKS)})")
    base = load_stack_config(a.config, config_dir=a.config_dir)
    maze = load_maze(check_maze_path(maze_file(a.maze), what="--maze") if a.maze
                     else base.maze_path(), check_reachable=False)
    starts = parse_starts(a.starts, maze=maze) if a.starts is not None else None
    robots = a.robots if a.robots is not None else len(starts or ())
    cells = fleet_starts(maze, robots, starts)
    names = [f"bot{k + 1}" for k in range(robots)]
    run_dir = a.run_dir.resolve()
    until = a.until or "goal"
    plan = prepare_fleet(maze, names=names, starts=cells, planner=a.planner or "dstar",
                         sensing=a.sensing or "lidar", task=task, cfg=base, out=run_dir,
                         lost_after_s=60.0, absent_s=5.0, record=True,
                         monitor=until == "goal")
    if a.print:
        print_graph(plan)
        return 0
    sup = free_run_dir(run_dir, given=a.run_dir)
    check_listen_free(plan.router, what="router")
    (run_dir / "router.endpoint").write_text(plan.connect + "\n")
    sup.start(foreground=False)
    programs = [p.name for p in plan.programs]
    try:
        sup.wait_running([n for n in programs if n != "monitor"], timeout_s=30)
    except LaunchError:
        sup.shutdown()  # do not leave half a fleet running
        raise
    print(f"fleet up: {len(names)} robots ({', '.join(names)}), {len(programs)} programs; "
          f"logs in {run_dir / 'logs'}; supervisorctl -c {plan.conf_path} status")
    if until == "goal":
        print(f"it stops once the run has ended (--until goal): {run_dir / 'summary.json'}")
    return 0


def cli(argv: list[str]) -> int:
    """``mazebot fleet`` alone: what its subcommands are (``--help``: exit 0)."""
    wanted = bool(argv) and argv[0] in ("-h", "--help")
    print("usage: mazebot fleet {sim,planner,recorder,replay,monitor} ...\n\n"
          "The programs of a fleet run through Zenoh (mazebot run --robots N --bus zenoh\n"
          "starts them; docs/fleet.md):\n"
          "  sim       one world, a lockstep clock per robot\n"
          "  planner   one robot's planner: a replica of the fleet's decisions\n"
          "  recorder  every robot to one MCAP file\n"
          "  replay    a fleet recording into one robot's planner, compared with its plans\n"
          "  monitor   follow a fleet mazebot up started, and end it with its run",
          file=sys.stdout if wanted else sys.stderr)
    return 0 if wanted else 2


__all__ = ["fleet_plan", "prepare_fleet", "run_fleet_zenoh", "collect", "monitor_cli"]
