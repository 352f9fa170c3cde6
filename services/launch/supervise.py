"""Starting and stopping the stack under a real supervisord; ``mazebot up/status/down``."""

from __future__ import annotations

import argparse
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import xmlrpc.client
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
from supervisor.xmlrpc import SupervisorTransport

from mazebot.common import pipeline as P
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.errors import MazebotError
from mazebot.common.mazeio import check_maze_path, maze_file
from mazebot.common.security import STACK_DIR
from mazebot.common.sensing import SENSING_MODES
from mazebot.services.planner.competition import OBJECTIVE_HELP, OBJECTIVES, TASKS
from mazebot.services.planner.fleet import add_fleet_args
from mazebot.services.view import view_line

from .config import (
    CONF_NAME,
    StackPlan,
    awaiting_the_monitor,
    connectable,
    load_stack_config,
    secrets_folder,
    stack_config,
    stack_plan,
)
from .orphans import session_processes, stop_orphans, supervisord_session
from .preflight import check_listen_free, check_maze

log = logging.getLogger("mazebot.launch")

DEFAULT_RUN_DIR = STACK_DIR


class LaunchError(MazebotError):
    """The stack could not be started or stopped."""


#: The run's progress while it goes on, rewritten by ``mazebot monitor`` about every second.
PROGRESS_FILE = "progress.json"
#: A progress file older than this says when it was last written (its monitor may be gone).
PROGRESS_STALE_S = 5.0


class RunProgress(msgspec.Struct, frozen=True, kw_only=True):
    """What :data:`PROGRESS_FILE` holds: the monitor's view of a run still going on."""

    sim_time_s: float
    moves: int
    #: The planner's last status (exploring, reached, no_path, ...).
    status: str
    #: The competition task's phase ("" for reach).
    phase: str = ""
    cell: tuple[int, int] | None = None
    collisions: int = 0


def progress_line(path: Path, *, now: float | None = None) -> str:
    """``run: going on: ...`` from a progress file ("" when there is none or it cannot be
    read: the status says only that the run goes on)."""
    try:
        raw = path.read_bytes()
        age_s = (time.time() if now is None else now) - path.stat().st_mtime
        pr = msgspec.json.decode(raw, type=RunProgress)
    except (OSError, msgspec.DecodeError):
        return ""
    parts = [f"{pr.sim_time_s:.1f} s simulated", f"{pr.moves} moves", pr.status]
    if pr.phase:
        parts.append(f"phase {pr.phase}")
    if pr.cell is not None:
        parts.append(f"cell {pr.cell}")
    if pr.collisions:
        parts.append(f"{pr.collisions} collisions")
    stale = f" (written {age_s:.0f} s ago)" if age_s > PROGRESS_STALE_S else ""
    return "run: going on: " + ", ".join(parts) + stale


def supervisord_exe() -> str:
    local = Path(sys.executable).with_name("supervisord")
    found = str(local) if local.exists() else shutil.which("supervisord")
    if not found:
        raise LaunchError("supervisord not found: install mazebot with pip (it depends on "
                          "supervisor)")
    return found


@dataclass
class Supervisor:
    """A supervisord running ``<run dir>/supervisord.conf`` (written by
    :meth:`StackPlan.write`) for one run folder."""

    run_dir: Path
    popen: subprocess.Popen[bytes] | None = None

    @property
    def socket(self) -> Path:
        return self.run_dir / "supervisor.sock"

    @property
    def conf(self) -> Path:
        return self.run_dir / CONF_NAME

    def start(self, *, foreground: bool) -> None:
        """Start supervisord on the run folder's config; ``foreground`` keeps it a child of
        this process (``run``), otherwise it daemonises (``up``)."""
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        if len(str(self.socket)) > 100:
            raise LaunchError(f"run folder path too long for a unix socket: {self.socket}")
        if not self.conf.exists():
            raise LaunchError(f"no {self.conf}: write the stack's plan first")
        args = [supervisord_exe(), "-c", str(self.conf)]
        if foreground:
            args.append("-n")
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        out = open(self.run_dir / "logs" / "supervisord.out", "ab")  # noqa: SIM115
        self.popen = subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT,
                                      start_new_session=True,
                                      preexec_fn=_stop_with_parent if foreground else None)
        out.close()
        if not foreground:
            code = self.popen.wait(timeout=30)
            if code != 0:
                raise LaunchError(f"supervisord exited {code}; see "
                                  f"{self.run_dir / 'logs' / 'supervisord.out'}")
        self.wait_rpc(timeout_s=20)

    def rpc(self) -> Any:
        transport = SupervisorTransport(None, None, f"unix://{self.socket}")
        return xmlrpc.client.ServerProxy("http://127.0.0.1", transport=transport)

    def wait_rpc(self, *, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        last: Exception | None = None
        while time.monotonic() < deadline:
            if self.popen is not None and self.popen.poll() not in (None, 0):
                raise LaunchError(f"supervisord exited {self.popen.returncode}; see "
                                  f"{self.run_dir / 'logs'}")
            try:
                if self.rpc().supervisor.getState()["statename"] == "RUNNING":
                    return
            except (OSError, xmlrpc.client.Fault) as e:
                last = e
            time.sleep(0.05)  # polling a socket that does not exist yet: no event to wait on
        raise LaunchError(f"supervisord did not answer on {self.socket} within {timeout_s}s: "
                          f"{last}")

    def processes(self) -> list[dict[str, Any]]:
        return list(self.rpc().supervisor.getAllProcessInfo())

    def process(self, name: str) -> dict[str, Any]:
        return dict(self.rpc().supervisor.getProcessInfo(name))

    def wait_running(self, names: list[str], *, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        states: dict[str, str] = {}
        while time.monotonic() < deadline:
            states = {p["name"]: p["statename"] for p in self.processes()}
            # BACKOFF: it exited within startsecs; supervisord would try again, but a program
            # that cannot start (a port in use, a bad file) fails the same way each time.
            bad = [n for n in names if states.get(n) in ("BACKOFF", "EXITED", "FATAL")]
            if bad:
                raise LaunchError("programs failed to start: " + "; ".join(
                    f"{n} {states[n].lower()}: {self.last_log_line(n)}" for n in bad)
                    + f" (logs in {self.run_dir / 'logs'})")
            if all(states.get(n) == "RUNNING" for n in names):
                return
            time.sleep(0.05)  # supervisord has no push channel for state changes here
        raise LaunchError(f"programs not RUNNING after {timeout_s}s: {states}")

    def last_log_line(self, name: str) -> str:
        """A program's own last error, from its log, on one line: from the last line that
        says "error" to the end (a message over several lines), else the last line."""
        path = self.run_dir / "logs" / f"{name}.log"
        text = path.read_text(errors="replace")[-20_000:] if path.exists() else ""
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        if not lines:
            return "(empty log)"
        first = next((i for i in range(len(lines) - 1, -1, -1) if "error" in lines[i].lower()),
                     len(lines) - 1)
        line = " ".join(lines[first:])
        return line if len(line) <= 400 else line[:397] + "..."

    def stop_stages(self, *, timeout_s: float = 30.0, exclude: tuple[str, ...] = ()) -> None:
        """Stop the programs in stages, each stage's programs at once: the simulator (the
        clock: once it is gone nothing is published into a pipeline that is stopping, and it
        cannot re-send a tick that a stopped controller never answered), the rest of the
        pipeline, then the recorder and the view (so they keep their last messages), then the
        router (common.pipeline.stop_stages).

        supervisord alone stops one program after the other and notices each exit only at
        its next wake-up (once a second): about a second per program."""
        rpc = self.rpc().supervisor
        procs = {p["name"]: p for p in rpc.getAllProcessInfo() if p["name"] not in exclude}
        staged = P.stop_stages()
        # Programs the table does not know stop with the rest of the pipeline.
        known = {n for stage in staged for n in stage}
        stages = [[n for n in stage if n in procs] for stage in staged]
        stages[1:2] = [[*stages[1], *(n for n in procs if n not in known)]]
        for stage in stages:
            # BACKOFF too: supervisord would wait for one to start again before it shuts down.
            stopping = [n for n in stage
                        if procs[n]["statename"] in ("RUNNING", "STARTING", "BACKOFF")]
            for name in stopping:
                try:
                    rpc.stopProcess(name, False)  # signal now, do not wait for it
                except xmlrpc.client.Fault as e:  # it stopped in between: nothing to do
                    log.info("stop %s: %s", name, e.faultString)
            deadline = time.monotonic() + timeout_s
            while stopping and time.monotonic() < deadline:
                states = {p["name"]: p["statename"] for p in rpc.getAllProcessInfo()}
                stopping = [n for n in stopping if states.get(n) in ("RUNNING", "STARTING",
                                                                     "STOPPING")]
                if stopping:
                    time.sleep(0.05)  # supervisord has no push channel for state changes

    def shutdown(self, *, timeout_s: float = 60.0) -> None:
        """Stop every program (SIGINT, escalated by supervisord) and supervisord itself."""
        try:
            self.stop_stages(timeout_s=timeout_s / 2)
        except (OSError, xmlrpc.client.Fault) as e:
            log.warning("staged stop over RPC failed: %s; supervisord stops the rest", e)
        try:
            self.rpc().supervisor.shutdown()
        except (OSError, xmlrpc.client.Fault) as e:
            log.warning("supervisord shutdown over RPC failed: %s", e)
            if self.popen is not None and self.popen.poll() is None:
                self.popen.terminate()
        if self.popen is not None:
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=10)
        else:
            deadline = time.monotonic() + timeout_s
            while self.socket.exists() and time.monotonic() < deadline:
                time.sleep(0.1)  # a daemonised supervisord removes its socket on exit


def _stop_with_parent() -> None:
    """In the child, before exec: SIGTERM when the parent (``mazebot run``) dies, so a killed
    run never leaves its stack behind (Linux prctl PR_SET_PDEATHSIG; elsewhere a no-op)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def up_parser() -> argparse.ArgumentParser:
    """``mazebot up``'s flags (services.launch.upcli: a fleet with ``--robots``)."""
    p = argparse.ArgumentParser(prog="mazebot up", description="start the stack under "
                                "supervisord (daemonised)")
    p.add_argument("--config", type=Path, default=None, help="stack TOML (deploy/stack.toml)")
    p.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                   help="config folder: its files override the shipped deploy/ files one by "
                        "one (stack.toml, <service>.toml, bus.toml, zenoh/router.json5); the "
                        "services get theirs from it")
    p.add_argument("--run-dir", type=Path, default=DEFAULT_RUN_DIR)
    p.add_argument("--services", nargs="+", default=None,
                   help="run only these programs on this host (multi-host)")
    p.add_argument("--print", action="store_true",
                   help="print the programs and their command lines and exit")
    p.add_argument("--maze", default=None, help="maze file (default: the stack config's)")
    p.add_argument("--planner", default=None, help="a planner (mazebot run --help)")
    p.add_argument("--sensing", choices=SENSING_MODES, default=None)
    p.add_argument("--task", choices=(*TASKS, "map"), default=None,
                   help="reach, competition; map: a fleet's (--robots)")
    p.add_argument("--objective", choices=OBJECTIVES, default=None, help=OBJECTIVE_HELP)
    p.add_argument("--diagonal", action="store_true", default=None)
    p.add_argument("--until", choices=("goal", "forever"), default=None,
                   help="goal (default): once the run has ended, stop the programs (the "
                        "recording complete, summary.json written) and keep supervisord up "
                        "for mazebot status; forever: keep the stack running")
    add_fleet_args(p, robots_help="a fleet of N robots sharing one map (docs/fleet.md; "
                                  "--task map, reach or competition)")
    return p


def up_single(a: argparse.Namespace) -> int:
    """``mazebot up`` of one robot's stack."""
    try:
        if a.maze is not None:
            # A file, or a shipped maze's name; "no such file", or why it cannot be opened.
            a.maze = str(check_maze_path(maze_file(a.maze), what="--maze"))
        cfg = stack_config(load_stack_config(a.config, config_dir=a.config_dir),
                           services=a.services or None, maze=a.maze, planner=a.planner,
                           sensing=a.sensing, task=a.task, diagonal=a.diagonal,
                           objective=a.objective,
                           until=a.until)
        run_dir = a.run_dir.resolve()
        # The run is followed and ended here when this host has its clock and router.
        monitor = cfg.until == "goal" and {"sim", "router"} <= set(cfg.services)
        if monitor:
            cfg = awaiting_the_monitor(cfg)
        plan = stack_plan(cfg, run_dir, monitor=monitor)
        if a.print:
            print_graph(plan)
            return 0
        sup = free_run_dir(run_dir, given=a.run_dir)
        if "router" in cfg.services:
            check_listen_free(plan.router, what="router")
        check_maze(cfg.maze_path(), what="maze")
        plan.write()
        (run_dir / "router.endpoint").write_text(plan.connect + "\n")
        (run_dir / "stack.json").write_bytes(msgspec.json.encode(cfg))
        for old in ("summary.json", "run.mcap", PROGRESS_FILE):  # an earlier run's
            (run_dir / old).unlink(missing_ok=True)
        sup.start(foreground=False)
        try:
            sup.wait_running(list(cfg.services), timeout_s=30)
        except LaunchError:
            sup.shutdown()  # do not leave half a stack running
            raise
        print(f"stack up: {', '.join(cfg.services)}; logs in {run_dir / 'logs'}; "
              f"supervisorctl -c {plan.conf_path} status")
        if monitor:
            print(f"it stops once the run has ended (--until goal): mazebot status "
                  f"--run-dir {a.run_dir} shows the outcome")
        if "view" in cfg.services:
            url = wait_view_url(run_dir / "logs" / "view.log", timeout_s=10)
            print(view_line(url) if url
                  else f"live view: not serving yet; see {run_dir / 'logs' / 'view.log'}")
        return 0
    except MazebotError as e:
        print(f"mazebot up: error: {e}", file=sys.stderr)
        return 2


def free_run_dir(run_dir: Path, *, given: Path) -> Supervisor:
    """The run folder's supervisor, once no stack is up there and no process of an earlier
    one is left (else a LaunchError saying how to stop it)."""
    sup = Supervisor(run_dir)
    if sup.socket.exists():
        try:
            sup.rpc().supervisor.getState()
            raise LaunchError(f"a stack is already up in {run_dir} (mazebot down "
                              f"--run-dir {given})")
        except (OSError, xmlrpc.client.Fault):
            pass  # a stale socket of a supervisord that is gone
    sid = supervisord_session(run_dir)
    left = session_processes(sid, sup.socket) if sid is not None else []
    if left:
        raise LaunchError(f"processes of an earlier stack in {run_dir} still run: "
                          f"{', '.join(map(str, left))} (mazebot down --run-dir "
                          f"{given} stops them)")
    return sup


#: The line ``mazebot view`` prints once it serves (services.view.node.serve).
_VIEW_READY = re.compile(r"view ready: \S+ on (wss?://\S+)")


def view_url_in_log(path: Path) -> str:
    """The URL a view program's log says it serves on, or "" (no such line yet)."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    m = _VIEW_READY.search(text)
    return m.group(1) if m else ""


def wait_view_url(path: Path, *, timeout_s: float) -> str:
    """The view program's URL once its log has it, or "" after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:  # bounded by the deadline
        url = view_url_in_log(path)
        if url or time.monotonic() >= deadline:
            return url
        time.sleep(0.1)  # a file written by another process: nothing to wait on


def print_graph(plan: StackPlan) -> None:
    """The process graph as data: each program and its command line, before anything runs."""
    for prog in plan.programs:
        mark = "" if prog.autostart else "  (not on this host)"
        print(f"{prog.name}: {prog.command_line()}{mark}")


def cli_status(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot status")
    p.add_argument("--run-dir", type=Path, default=DEFAULT_RUN_DIR)
    p.add_argument("--config", type=Path, default=None)
    a = p.parse_args(argv)
    sup = Supervisor(a.run_dir.resolve())
    try:
        procs = sup.processes()
    except OSError as e:
        sid = supervisord_session(a.run_dir.resolve())
        left = session_processes(sid, sup.socket) if sid is not None else []
        if left:
            # Killed, its programs live on: say which, and how to stop them.
            print(f"mazebot status: supervisord of {a.run_dir} is gone, its programs still "
                  f"run: {', '.join(map(str, left))}; mazebot down --run-dir {a.run_dir} "
                  "stops them", file=sys.stderr)
            return 1
        print(f"mazebot status: no supervisord on {sup.socket}: {e}", file=sys.stderr)
        return 1
    for proc in procs:
        print(f"{proc['name']:<13} {proc['statename']:<9} {proc['description']}")
    for line in run_lines(a.run_dir.resolve()):
        print(line)
    services = {s.name for s in P.PIPELINE}
    if not any(p["statename"] in ("RUNNING", "STARTING") and p["name"] in services
               for p in procs):
        return 0  # the run has ended and its services are stopped: no bus to ask
    cfg = load_stack_config(a.config)
    saved = a.run_dir.resolve() / "router.endpoint"  # what `mazebot up` resolved
    endpoint = saved.read_text().strip() if saved.exists() else connectable(cfg.router)
    # Read-only, as the observer: the stack's own secrets (its run folder's or the
    # deployment's).
    creds = secrets_folder(cfg, a.run_dir) / "observer.cred"
    try:
        with Bus(BusConfig(connect=[endpoint], namespace=cfg.namespace,
                           credentials=str(creds) if creds.exists() else ""), "status",
                 connect_timeout_s=3.0) as bus:
            alive = sorted(bus.alive_services(timeout_s=2.0) - {"status"})
    except MazebotError as e:
        print(f"mazebot status: the bus is not reachable: {e}", file=sys.stderr)
        return 1
    print(f"alive on the bus ({cfg.namespace}): {', '.join(alive) or 'none'}")
    return 0


def run_lines(run_dir: Path) -> list[str]:
    """What ``mazebot status`` says of the run: its outcome once it has ended (the
    monitor's summary.json), while it goes on how far it is (its progress file), and the
    recording's size."""
    lines = []
    summary = run_dir / "summary.json"
    fleet = (run_dir / "fleet.json").exists()
    if summary.exists() and fleet:
        from .fleetresult import read_fleet_summary

        try:
            f = read_fleet_summary(summary)
        except MazebotError as e:
            lines.append(f"run: {e}")
        else:
            robots = ", ".join(f"{p.name} {p.moves} moves{' (lost)' if p.lost else ''}"
                               for p in f.per_robot)
            lines.append(f"run (fleet of {f.robots}): {f.task} {f.status} in {f.rounds} "
                         f"rounds, {f.sim_time_s:.1f} s simulated; {robots}; "
                         f"{f.robot_contacts} robot contacts, {f.collisions} wall collisions")
    elif summary.exists():
        from .result import read_summary

        try:
            s = read_summary(summary)
        except MazebotError as e:
            lines.append(f"run: {e}")
        else:
            phase = f", phases {', '.join(s.phases)}" if s.phases else ""
            lines.append(f"run: {s.outcome}: {s.moves} moves, {s.sim_time_s:.1f} s "
                         f"simulated{phase}; {s.message}")
    elif fleet:
        lines.append("run (fleet): going on (no outcome yet)")
    elif (run_dir / "stack.json").exists():
        lines.append(progress_line(run_dir / PROGRESS_FILE)
                     or "run: going on (no outcome yet)")
    mcaps = sorted(run_dir.glob("run*.mcap"))
    if mcaps:
        size = sum(p.stat().st_size for p in mcaps)
        lines.append(f"recording: {', '.join(p.name for p in mcaps)}, {size / 1e6:.1f} MB")
    return lines


def cli_down(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot down")
    p.add_argument("--run-dir", type=Path, default=DEFAULT_RUN_DIR)
    a = p.parse_args(argv)
    run_dir = a.run_dir.resolve()
    sup = Supervisor(run_dir)
    sid = supervisord_session(run_dir)
    running: list[str] = []
    stopped = False
    if sup.socket.exists():
        try:
            running = [p["name"] for p in sup.processes()
                       if p["statename"] in ("RUNNING", "STARTING", "BACKOFF")]
        except (OSError, xmlrpc.client.Fault):
            sup.socket.unlink(missing_ok=True)  # a supervisord that is gone left it
        else:
            sup.shutdown()
            stopped = True
            # With --until goal the programs stopped when the run ended: only supervisord.
            print(f"stack down: stopped {', '.join(running) or 'no running program'} "
                  f"and supervisord")
    # Programs left behind by a supervisord that was killed (or that missed them).
    orphans = session_processes(sid, sup.socket) if sid is not None else []
    if orphans:
        left = stop_orphans(orphans)
        print(f"stack down: supervisord of {a.run_dir} was gone; stopped its orphans "
              f"{', '.join(str(o) for o in orphans if o not in left)}")
        if left:
            print(f"mazebot down: still running: {', '.join(map(str, left))}",
                  file=sys.stderr)
            return 1
    elif not stopped and not sup.socket.exists():
        if sid is None or not (run_dir / "supervisord.pid").exists():
            print(f"mazebot down: no stack running in {a.run_dir}", file=sys.stderr)
            return 1
    (run_dir / "supervisord.pid").unlink(missing_ok=True)
    return 0
