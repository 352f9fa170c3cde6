"""``mazebot run``: the main job. Start the stack under supervisord, show progress while the
robot explores, wait for goal reached / no path / collision / timeout, stop everything
cleanly, then summarise from the recording: ``run.mcap``, ``summary.json``, ``run.png``."""

from __future__ import annotations

import argparse
import json
import logging
import queue
import re
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import (
    BaseBus,
    Bus,
    BusConfig,
    Interrupted,
    NoRouterError,
    StopFlag,
    configure_logging,
)
from mazebot.common.errors import MazebotError
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import Event, Odometry, Plan

from .config import NEVER_RESTARTED, StackConfig, load_stack_config, sim_tick_ns, stack_plan
from .figures import plot_run
from .preflight import check_listen_free, check_maze, check_seconds
from .progress import LiveLine
from .summary import competition_lines, read_run, recordings, summarize, traversal
from .supervise import LaunchError, Supervisor, view_line, view_url_in_log

log = logging.getLogger("mazebot.run")

EXIT_REACHED, EXIT_FAILED, EXIT_ERROR = 0, 1, 2
#: While waiting for the router: the longest connect attempt between two looks at the router
#: program's state.
ROUTER_POLL_S = 0.25


@dataclass
class Progress:
    """What the monitor has seen on the bus."""

    arrived: list[tuple[int, int]] = field(default_factory=list)
    status: str = "starting"
    sim_s: float = 0.0
    collisions: int = 0
    outcome: str = ""
    message: str = ""
    #: Run-ending events not believed (not from their owner, or the robot not at the goal).
    ignored_events: int = 0
    errors: int = 0
    goal_wall_s: float = 0.0


class StackRun:
    """One run of the stack; usable from tests (start, watch, inspect, stop)."""

    def __init__(self, cfg: StackConfig, out_dir: Path, *, quiet: bool = False) -> None:
        self.cfg = cfg
        self.out = out_dir.resolve()
        # An unsolvable maze is a legitimate run: it ends with no_path, as the report's queue.
        self.maze: Maze = load_maze(cfg.maze_path(), check_reachable=False)
        self.quiet = quiet
        self.progress = Progress()
        self.supervisor: Supervisor | None = None
        self.bus: BaseBus | None = None
        self.t0 = 0.0
        self._exited_since: dict[str, float] = {}
        # On a terminal, one progress line redrawn in place; else a line per cell.
        self.live = LiveLine(enabled=not quiet and sys.stdout.isatty(),
                             cells=self.maze.width * self.maze.height, t0=lambda: self.t0)
        self._odom: Odometry | None = None
        self._goal_claim: Event | None = None
        #: Wall instants of the first and the last odometry seen: the stepping's span.
        self.first_tick_t: float | None = None
        self.last_tick_t = 0.0
        self._view_announced = False

    # ----- lifecycle -----------------------------------------------------------------------
    def start(self) -> None:
        self.t0 = time.monotonic()
        self.out.mkdir(parents=True, exist_ok=True)
        plan = stack_plan(self.cfg, self.out)
        plan.write()  # <run dir>/supervisord.conf: supervisorctl -c it status
        self.supervisor = Supervisor(self.out)
        self.supervisor.start(foreground=True)
        self.bus = self._wait_router(plan.connect, timeout_s=30,
                                     credentials=str(plan.credentials("run")))
        self.bus.subscribe(T.EVENTS)
        self.bus.subscribe(T.PLANNER)
        self.bus.subscribe(T.OBSTACLES)  # cells known, for the progress line
        self.bus.subscribe(T.ODOM)  # the simulator's pose: a goal_reached is checked on it

    def _wait_router(self, endpoint: str, *, timeout_s: float, credentials: str = "") -> Bus:
        """The run's bus session, opened as soon as the router (started by supervisord, no
        pipe to read) accepts it: short connect attempts, between two the router program's
        state, so a router that exited fails the run at once with its own last log line;
        else failing after ``timeout_s`` with the router program's state and log."""
        bus_cfg = BusConfig(connect=[endpoint], namespace=self.cfg.namespace,
                            credentials=credentials)
        deadline = time.monotonic() + timeout_s
        first_start: list[int] = []
        while True:
            try:
                return Bus(bus_cfg, "run", connect_timeout_s=max(
                    0.05, min(ROUTER_POLL_S, deadline - time.monotonic()))).__enter__()
            except NoRouterError as e:
                failed = self._router_failed(first_start)
                if failed:
                    raise LaunchError(failed) from e
                if time.monotonic() < deadline:
                    continue
                err: MazebotError = e
            except MazebotError as e:
                err = e
            import xmlrpc.client

            path = self.out / "logs" / "router.log"
            state = ""
            if self.supervisor is not None and "router" in self.cfg.services:
                try:
                    state = f"; router {self.supervisor.process('router')['statename']}"
                except (OSError, xmlrpc.client.Fault):
                    pass
            tail = path.read_text(errors="replace")[-2000:] if path.exists() else ""
            raise LaunchError(f"router not ready: {err}{state}; see {path}:\n{tail}") from err

    def _router_failed(self, first_start: list[int]) -> str:
        """Why the router program this run started is gone ("" while it may still come up):
        it exited (BACKOFF, EXITED, FATAL), or supervisord started it again since the first
        look (``first_start`` keeps that start time)."""
        import xmlrpc.client

        if self.supervisor is None or "router" not in self.cfg.services:
            return ""
        try:
            info = self.supervisor.process("router")
        except (OSError, xmlrpc.client.Fault):
            return ""
        if not first_start and info["start"]:
            first_start.append(info["start"])
        restarted = bool(first_start) and info["start"] != first_start[0]
        if info["statename"] not in ("BACKOFF", "EXITED", "FATAL") and not restarted:
            return ""
        path = self.out / "logs" / "router.log"
        return f"the router could not start: {self.supervisor.last_log_line('router')} " \
               f"(see {path})"

    def execute(self, stop: StopFlag | None = None) -> str:
        """Start, follow the run to its end and stop everything, whatever happens: the
        outcome (tests and embedders; ``mazebot run`` adds its messages around it)."""
        try:
            self.start()
            return self.watch(stop)
        finally:
            self.stop()

    def watch(self, stop: StopFlag | None = None, *, until_arrived: int | None = None) -> str:
        """Follow the run until it ends (returns the outcome) or, with ``until_arrived``, until
        the robot has reached that many cell centres (returns "")."""
        assert self.bus is not None
        p = self.progress
        stop = stop or StopFlag()
        deadline = self.t0 + self.cfg.timeout_s
        next_health = time.monotonic() + 1.0
        while not stop.is_set():
            now = time.monotonic()
            if now > deadline:
                return self._end("timeout", f"wall-clock timeout after {self.cfg.timeout_s:g}s")
            if now > next_health:
                next_health = now + 1.0
                failed = self._failed_program(now)
                if failed:
                    return self._end("failed", failed)
                self._announce_view()
            try:
                topic, msg = self.bus.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            self.live.on_message(msg, max(len(p.arrived) - 1, 0))
            if isinstance(msg, Plan):
                p.sim_s = msg.stamp_ns / 1e9
                p.status = msg.status
                cell = (int(msg.arrived[0]), int(msg.arrived[1]))
                if not p.arrived or p.arrived[-1] != cell:
                    p.arrived.append(cell)
                    if not self.live.enabled:
                        self._say(f"  t_sim={p.sim_s:7.1f}s  cell {cell}  moves "
                                  f"{len(p.arrived) - 1}  plan "
                                  f"{len(msg.path) - 1 if msg.path else '-'} to go")
                    if until_arrived is not None and len(p.arrived) >= until_arrived:
                        return ""
                if p.sim_s >= self.cfg.max_sim_s:
                    return self._end("timeout", f"simulated-time limit {self.cfg.max_sim_s:g}s")
            elif isinstance(msg, Odometry):
                self._odom = msg
                self.last_tick_t = time.monotonic()
                if self.first_tick_t is None:
                    self.first_tick_t = self.last_tick_t
                if self._goal_claim is not None and msg.stamp_ns >= self._goal_claim.stamp_ns:
                    claim, self._goal_claim = self._goal_claim, None
                    if self._robot_at_goal(msg, claim):
                        p.goal_wall_s = time.monotonic() - self.t0
                        return self._end("reached", claim.message)
            elif isinstance(msg, Event):
                owner = T.EVENT_OWNERS.get(msg.kind)
                if owner is not None and msg.source != owner:
                    p.ignored_events += 1
                    log.warning("ignored a %s event from %s: only %s's are believed",
                                msg.kind, msg.source, owner)
                    continue
                if msg.kind == "error":
                    p.errors += 1
                    self._say(f"  error: {msg.message}")
                    if msg.source == "recorder":  # nothing would be recorded from here on
                        return self._end("failed", f"{msg.message} (run folder {self.out})")
                if msg.kind == "goal_reached":
                    # Believed once the simulator's own pose is in a goal cell at that tick.
                    odom = self._odom
                    if odom is not None and odom.stamp_ns >= msg.stamp_ns:
                        if self._robot_at_goal(odom, msg):
                            p.goal_wall_s = time.monotonic() - self.t0
                            return self._end("reached", msg.message)
                    else:
                        self._goal_claim = msg
                if msg.kind == "phase":
                    self._say(f"  {msg.message}")
                if msg.kind == "no_path":
                    return self._end("no_path", msg.message)
                if msg.kind == "collision":
                    p.collisions += 1
                    self._say(f"  collision: {msg.message}")
                    if self.cfg.stop_on_collision:
                        return self._end("collision", msg.message)
        return self._end("interrupted", "stopped by signal")

    def _announce_view(self) -> None:
        """Say where the live view serves, once its program has said so in its log (its
        port may be chosen by the system: --view-port 0)."""
        if self._view_announced or "view" not in self.cfg.services:
            return
        url = view_url_in_log(self.out / "logs" / "view.log")
        if url:
            self._view_announced = True
            self._say(f"  {view_line(url)}")

    def _robot_at_goal(self, odom: Odometry, claim: Event) -> bool:
        cell = self.maze.cell_at(odom.x_m, odom.y_m)
        if cell in self.maze.goals:
            return True
        self.progress.ignored_events += 1
        log.warning("ignored goal_reached stamped %d: the simulator has the robot in cell %s "
                    "at %d, not in a goal cell", claim.stamp_ns, cell, odom.stamp_ns)
        return False

    def _failed_program(self, now: float) -> str:
        """A message naming a program that died for good (FATAL, or EXITED for longer than
        the crash guard's restart delay), with the last line of its log; else ""."""
        assert self.supervisor is not None
        for proc in self.supervisor.processes():
            name, state = proc["name"], proc["statename"]
            if state == "EXITED" and name in self.cfg.services:
                # The crash guard restarts it after its delay; one never restarted has
                # failed the run at once.
                first = self._exited_since.setdefault(name, now)
                if name not in NEVER_RESTARTED and now - first < self.cfg.restart_delay_s + 5.0:
                    continue
            elif state != "FATAL":
                self._exited_since.pop(name, None)
                continue
            log_path = self.out / "logs" / f"{name}.log"
            lines = log_path.read_text(errors="replace").strip().splitlines() if \
                log_path.exists() else []
            last = next((ln for ln in reversed(lines) if ln.strip()), "(empty log)")
            return f"{name} {state.lower()} and was not restarted: {last} (see {log_path})"
        return ""

    def _end(self, outcome: str, message: str) -> str:
        self.live.newline()
        self.progress.outcome, self.progress.message = outcome, message
        if not self.progress.goal_wall_s:
            self.progress.goal_wall_s = time.monotonic() - self.t0
        return outcome

    def stop(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        if self.supervisor is not None:
            self.supervisor.shutdown()
            self.supervisor = None

    def _say(self, text: str) -> None:
        if not self.quiet:
            self.live.newline()
            print(text, flush=True)

    # ----- results -------------------------------------------------------------------------
    def finish(self, *, figures: bool = True) -> dict[str, Any]:
        """Summarise from the recording; writes summary.json and, with ``figures``, run.png
        and pid.png."""
        rec = read_run(recordings(self.out), self.cfg.namespace)
        summary = summarize(rec, self.maze, planner=self.cfg.planner + (
            "+diagonal" if self.cfg.diagonal else ""), sensing=self.cfg.sensing,
            wall_time_s=self.progress.goal_wall_s, outcome=self.progress.outcome,
            diagonal=self.cfg.diagonal, task=self.cfg.task)
        summary["message"] = self.progress.message
        summary["ignored_events"] = self.progress.ignored_events
        summary["error_events"] = self.progress.errors
        summary["recording_gaps"] = recording_gaps(rec.odoms, tick_ns=sim_tick_ns(self.cfg))
        summary["wall_time_total_s"] = round(time.monotonic() - self.t0, 3)
        summary["stepping_wall_s"] = round(self.last_tick_t - (self.first_tick_t or
                                                               self.last_tick_t), 3)
        text = json.dumps(summary, indent=2)
        # One line per cell: [x, y] rather than three lines.
        text = re.sub(r"\[\s+(-?\d+),\s+(-?\d+)\s+\]", r"[\1, \2]", text)
        (self.out / "summary.json").write_text(text + "\n")
        if not figures:
            return summary
        known = self.maze.unknown_copy()
        if rec.last_map is not None:
            known.update_from_wallmap(rec.last_map)
        plot_run(self.maze, known, summary["traversed"], summary["shortest"],
                 self.out / "run.png", trail=[(o.x_m, o.y_m) for o in rec.odoms[::5]],
                 speed_path=summary.get("speed_path"),
                 title=f"{self.maze.name}: {summary['planner']}, {self.cfg.sensing} sensing, "
                       f"{summary['moves']} moves, {summary['collisions']} collisions")
        from mazebot.common.errors import BagError
        from mazebot.services.controller.plot import plot_pid
        from mazebot.services.controller.plot import read_run as read_pid_run

        try:
            plot_pid(read_pid_run(self.out / "run.mcap", namespace=self.cfg.namespace),
                     self.out / "pid.png", title=f"{self.maze.name}: controller")
        except BagError as e:  # e.g. a run that failed before the controller spoke
            log.warning("no pid.png: %s", e)
        return summary


def run(cfg: StackConfig, out_dir: Path, *, bus: str = "zenoh",
        config_dir: Path | None = None) -> int:
    """One run of the stack: ``bus`` "zenoh" (processes under supervisord, through a router)
    or "memory" (the whole pipeline in this process)."""
    if bus == "memory":
        from .inproc import InProcessRun

        stack: StackRun = InProcessRun(cfg, out_dir, config_dir=config_dir)
    else:
        stack = StackRun(cfg, out_dir)
    stop = StopFlag().install()
    print(f"mazebot run: maze {stack.maze.name} ({stack.maze.width}x{stack.maze.height}), "
          f"planner {cfg.planner}{' +diagonal' if cfg.diagonal else ''}, sensing "
          f"{cfg.sensing}, {cfg.mode}, {bus} bus, task {cfg.task}; output {stack.out}",
          flush=True)
    try:
        try:
            stack.start()
        except Interrupted:
            print("mazebot run: interrupted while starting; everything started is stopped",
                  file=sys.stderr)
            return EXIT_FAILED
        outcome = stack.watch(stop)
    finally:
        stack.stop()
    s = stack.finish()
    print(f"\n{outcome}: {stack.progress.message}")
    print(f"  traversed   {s['moves']} moves: "
          + " ".join(f"({x},{y})" for x, y in s["traversed"]))
    print(f"  shortest    {s['shortest_moves']} moves found "
          f"(optimal with the maze known: {s['optimal_moves']})")
    print(f"  collisions  {s['collisions']}; cross-track mean {s['cross_track_mean_m']:.3f} m, "
          f"max {s['cross_track_max_m']:.3f} m; {s['time_per_cell_mean_s']:.1f} s per cell")
    print(f"  time        {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s wall "
          f"({s['realtime_factor']:.1f}x real time, startup included)")
    if cfg.task == "competition":
        print(competition_lines(s))
    print(f"  wrote       {stack.out / 'run.mcap'}, summary.json, run.png, pid.png")
    gaps = gaps_line(s)
    if gaps:
        print(gaps)
    if s["reached"]:
        return EXIT_REACHED
    why = {"no_path": "no path to the goal", "collision": "the robot hit a wall",
           "timeout": "timed out", "failed": f"a service failed: {stack.progress.message}"
           }.get(outcome, outcome)
    print(f"mazebot run: goal not reached: {why}", file=sys.stderr)
    return EXIT_FAILED


def gaps_line(summary: dict[str, Any]) -> str:
    """The line that ends a run whose recording has gaps ("" when it has none)."""
    gaps = summary.get("recording_gaps") or []
    if not gaps:
        return ""
    lost = sum(b - a for a, b in gaps)
    return ("mazebot run: the recording has " + ", ".join(f"a gap {a:.1f}-{b:.1f} s"
                                                          for a, b in gaps)
            + f" of simulated time ({lost:.1f} s in all): its recorder was restarted")


def recording_gaps(odoms: list[Odometry], *, tick_ns: int = 100_000_000
                   ) -> list[list[float]]:
    """``[start_s, end_s]`` of simulated time missing from the recording: between two
    recorded ticks more than a tick apart (a recorder that died and was restarted)."""
    stamps = sorted({o.stamp_ns for o in odoms})
    pairs = zip(stamps, stamps[1:], strict=False)
    return [[round(a / 1e9, 3), round(b / 1e9, 3)] for a, b in pairs if b - a > tick_ns]


def out_dir(requested: Path | None) -> Path:
    """The run folder: ``requested``, which must not hold an earlier run's recording (its
    summary would mix the two), or a new ``runs/<time>`` folder."""
    if requested is not None:
        old = sorted(requested.glob("run*.mcap")) if requested.is_dir() else []
        if old:
            raise MazebotError(f"--out {requested}: holds an earlier run ({old[0].name}); "
                               "choose another folder or remove it")
        return requested
    base = Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
        for n in range(1, 10_000):
            out = base if n == 1 else base.with_name(f"{base.name}-{n}")
            try:
                # Made, not looked for: of runs started in the same second each gets its own.
                out.mkdir()
                return out
            except FileExistsError:
                continue
    except OSError as e:
        raise MazebotError(f"cannot create a run folder in {base.parent}: {e.strerror}") from e
    raise MazebotError(f"no free run folder name for {base}")


def cli(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot run", description=__doc__)
    p.add_argument("--config", type=Path, default=None, help="stack TOML (deploy/stack.toml)")
    p.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                   help="config folder: its files override the shipped deploy/ files one by "
                        "one; the services get theirs from it")
    p.add_argument("--maze", default=None, help="maze file (default: the shipped seed maze)")
    p.add_argument("--planner", default=None, help="seed | astar | dstar | floodfill")
    p.add_argument("--diagonal", action="store_true", default=None)
    p.add_argument("--task", choices=("reach", "competition"), default=None,
                   help="reach: stop at the goal (default); competition: search, prove the "
                        "shortest path, return to the start, speed run")
    p.add_argument("--sensing", choices=("cell", "lidar"), default=None)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<time>)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit, seconds")
    p.add_argument("--router", default=None,
                   help="router endpoint for this run (default: a free loopback port)")
    p.add_argument("--keep-going", action="store_true",
                   help="do not stop at the first collision")
    p.add_argument("--bus", choices=("zenoh", "memory"), default="zenoh",
                   help="zenoh: every service a process under supervisord, through a router "
                        "(default); memory: the whole pipeline in this process, same results")
    p.add_argument("--view", action="store_true",
                   help="also serve the run live to Foxglove (ws://127.0.0.1:8765, see "
                        "mazebot view --help)")
    p.add_argument("--view-port", type=int, default=None, metavar="N",
                   help="the live view's port (implies --view)")
    p.add_argument("--log-level", default="WARNING")
    a = p.parse_args(argv)
    configure_logging(a.log_level)
    try:
        cfg = load_stack_config(a.config, config_dir=a.config_dir)
        changes = {k: v for k, v in dict(maze=a.maze, planner=a.planner, diagonal=a.diagonal,
                                         task=a.task,
                                         sensing=a.sensing, mode=a.mode,
                                         timeout_s=a.timeout).items() if v is not None}
        changes["router"] = a.router or "auto"
        if a.keep_going:
            changes["stop_on_collision"] = False
        if a.view or a.view_port is not None:
            changes["services"] = [*cfg.services, *(["view"] if "view" not in cfg.services
                                                     else [])]
            if a.view_port is not None:
                changes["view_port"] = a.view_port
        if a.maze is not None and not Path(a.maze).exists():
            raise MazebotError(f"--maze: no such file {a.maze}")
        if a.timeout is not None:
            check_seconds(a.timeout, what="--timeout")
        cfg = msgspec.structs.replace(cfg, **changes)
        check_maze(Path(a.maze) if a.maze is not None else cfg.maze_path(),
                   what="--maze" if a.maze is not None else "maze")
        if a.router is not None and a.bus == "zenoh" and "router" in cfg.services:
            check_listen_free(a.router, what="--router")
        from mazebot.services.planner.registry import PLANNERS

        if cfg.planner not in PLANNERS:
            raise MazebotError(f"--planner: unknown planner {cfg.planner!r}; known: "
                               f"{', '.join(PLANNERS)}")
        return run(cfg, out_dir(a.out), bus=a.bus, config_dir=a.config_dir)
    except MazebotError as e:
        print(f"mazebot run: error: {e}", file=sys.stderr)
        return EXIT_ERROR


__all__ = ["StackRun", "run", "cli", "traversal"]
