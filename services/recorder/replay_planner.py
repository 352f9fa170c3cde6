"""``mazebot replay FILE --into planner [--planner P] [--no-compare]``: the offline-debugging loop.

A planner (started here as ``python -m mazebot.common.cli planner --connect ... --namespace NS
--planner P --maze M``, or the one already alive in NS) is fed exactly its recorded inputs in
lockstep: for each tick k with a recorded plan, the recorded ``odom`` k and ``obstacles`` k
bytes (first copy of each, in file order), then we wait for its ``planner`` k (re-sending the
tick after ``resend_s`` like the simulator). Every plan is compared with the recorded plan k
(unless ``--no-compare``), field by field, nothing ignored unless ``--ignore FIELD`` is given
or ``--planner`` names another planner than the recorded one (then the ``planner`` field,
which would differ in every plan, is left out, and the output says so): "N/N plans
identical" and exit 0, or the first differences and exit 1.

Without ``--connect`` (and ``--bus-config``) the replay starts a private router on a free
loopback port (``python -m mazebot.common.cli router --listen tcp/127.0.0.1:PORT``), runs the
planner against it and stops it at the end, so it needs nothing else running. With ``--connect``, no
router answering within ``--connect-timeout`` seconds is an error (exit 2) naming the
endpoint. A planner name not in the registry is an error up front; a started planner that
exits before declaring its liveliness token fails the replay at once with its exit code and
the tail of its output."""

from __future__ import annotations

import contextlib
import logging
import queue
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.errors import MazebotError
from mazebot.common.localrouter import local_router, stop_process
from mazebot.common.maze import Maze
from mazebot.common.mazeio import check_maze_path, save_maze
from mazebot.common.messages import Plan
from mazebot.common.procwait import Child, ProcessWaitError
from mazebot.common.recording import Bag, bag_screen, iter_decoded
from mazebot.services.planner.registry import PLANNERS

from .playback import DEFAULT_CONNECT_TIMEOUT_S, Progress, wait_matching

log = logging.getLogger("mazebot.replay")

INPUTS = (T.ODOM, T.OBSTACLES)
DEFAULT_NAMESPACE = "replay"


# ----- pure core -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Tick:
    """One recorded planner tick: its inputs (topic name, bytes) in file order and the plan."""

    stamp_ns: int
    inputs: list[tuple[str, bytes]]
    plan: Plan


@dataclass
class PlannerTicks:
    ticks: list[Tick] = field(default_factory=list)
    #: recorded plans whose inputs are not both in the recording (not replayed)
    skipped: list[int] = field(default_factory=list)
    #: recorded plans and inputs that do not decode (left out: a planner would refuse them
    #: and a recorded plan that does not decode cannot be compared)
    malformed: int = 0
    #: recorded plans and inputs the recording's Screen left out (a number not finite or
    #: huge, a stamp far outside the run), and why, on one line
    screened: int = 0
    screen_note: str = ""


def planner_ticks(bag: Bag, *, realtime: bool = False) -> PlannerTicks:
    """The planner's recorded inputs cut into ticks to feed, in file order.

    Each input message is fed once (the first copy of each (topic, stamp): a re-sent tick
    repeats the same bytes). Lockstep: a tick is ready once ``odom`` k and ``obstacles`` k
    have both been fed. Realtime (``realtime=True``): once ``odom`` k has been fed, after the
    obstacles recorded before it, as the planner then answers odom with the latest map.
    A tick whose recorded plan never becomes ready is listed in ``skipped``. Samples the
    recording's :class:`~mazebot.common.screen.Screen` does not keep are left out (and
    counted in ``screened``): a planner fed a forged extreme tests nothing recorded."""
    plans: dict[int, Plan] = {}
    inputs: list[tuple[str, int, bytes]] = []
    seen: set[tuple[str, int]] = set()
    recording = iter_decoded(bag, namespace=bag.namespace, topics=[T.PLANNER, *INPUTS])
    screen = bag_screen(bag)
    for t, m, msg in recording:
        if not screen.keep(m, msg):
            continue
        if t is T.PLANNER:
            plans.setdefault(m.log_time_ns, msg)
        elif (t.name, m.log_time_ns) not in seen:
            seen.add((t.name, m.log_time_ns))
            inputs.append((t.name, m.log_time_ns, m.data))
    out = PlannerTicks(malformed=recording.skipped_total, screened=screen.total,
                       screen_note=screen.summary())
    pending: list[tuple[str, bytes]] = []
    fed: set[tuple[str, int]] = set()
    done: set[int] = set()
    for name, stamp, data in inputs:
        pending.append((name, data))
        fed.add((name, stamp))
        ready = name == T.ODOM.name if realtime else all((t.name, stamp) in fed
                                                          for t in INPUTS)
        if ready and stamp in plans and stamp not in done:
            out.ticks.append(Tick(stamp, pending, plans[stamp]))
            done.add(stamp)
            pending = []
    out.skipped = sorted(set(plans) - done)
    return out


def plan_differences(recorded: Plan, replayed: Plan, *, ignore: Sequence[str] = ()
                     ) -> list[tuple[str, Any, Any]]:
    """(field, recorded value, replayed value) for each field that differs."""
    a, b = msgspec.structs.asdict(recorded), msgspec.structs.asdict(replayed)
    return [(k, a[k], b[k]) for k in a if k not in ignore and a[k] != b[k]]


@dataclass
class Comparison:
    total: int = 0
    identical: int = 0
    diffs: list[tuple[int, list[tuple[str, Any, Any]]]] = field(default_factory=list)

    def add(self, stamp_ns: int, recorded: Plan, replayed: Plan, *,
            ignore: Sequence[str] = ()) -> None:
        self.total += 1
        d = plan_differences(recorded, replayed, ignore=ignore)
        if d:
            self.diffs.append((stamp_ns, d))
        else:
            self.identical += 1

    def report(self, *, max_diffs: int = 5, ignore: Sequence[str] = ()) -> str:
        lines = [f"{self.identical}/{self.total} plans identical"
                 + (f" (ignoring {', '.join(ignore)})" if ignore else "")]
        if self.diffs:
            fields = sorted({f for _, d in self.diffs for f, _, _ in d})
            lines.append(f"{len(self.diffs)} plans differ, in: {', '.join(fields)}; "
                         f"first {min(max_diffs, len(self.diffs))}:")
            for stamp, d in self.diffs[:max_diffs]:
                for f, a, b in d:
                    lines.append(f"  tick {stamp / 1e9:.3f} s: {f}: recorded {_short(a)} "
                                 f"!= replayed {_short(b)}")
        return "\n".join(lines)


def _short(v: Any, limit: int = 120) -> str:
    s = repr(v)
    return s if len(s) <= limit else s[:limit - 3] + "..."


# ----- planner process -----------------------------------------------------------------------
def recorded_planner_flags(bag: Bag) -> list[str]:
    """The planner flags recorded in the metadata (``planner_flags``; empty for none, or
    "none" in recordings of earlier versions)."""
    flags = bag.meta("planner_flags") or ""
    return [] if flags.strip() in ("", "none") else flags.split()


def _maze_file(bag: Bag, maze: str | None, tmp: Path) -> Path:
    candidates = [maze] if maze else [bag.meta("maze")]
    for c in candidates:
        if c:
            p = Path(c)
            if maze:  # given: it must be there ("no such file", a symlink loop, ...)
                return check_maze_path(p, what="--maze")
            if p.exists():
                return p
            log.warning("replay: recorded maze path %s does not exist here", c)
    for _, _, info in iter_decoded(bag, namespace=bag.namespace, topics=[T.MAZE]):
        out = tmp / "recorded-maze.txt"
        save_maze(Maze.from_info(info), out)
        log.info("replay: planner gets the recorded true maze (%s)", out)
        return out
    raise MazebotError(f"{bag.path}: no maze in the recording's metadata nor a recorded "
                       "true maze; pass --maze FILE")


def start_planner(bus_cfg: BusConfig, namespace: str, planner: str, maze: Path,
                  log_path: Path, extra: Sequence[str] = (), *, credentials: str = ""
                  ) -> Child:
    """The planner process, its output piped to ``log_path`` (waited on by line)."""
    args = [sys.executable, "-m", "mazebot.common.cli", "planner", "--namespace", namespace,
            "--planner", planner, "--maze", str(maze), "--bus-mode", bus_cfg.mode]
    for ep in bus_cfg.connect:
        args += ["--connect", ep]
    if credentials:
        args += ["--credentials", credentials]
    args += list(extra)
    log.info("replay: starting %s", " ".join(args))
    return Child("the planner", args, log_path=log_path)


def _exit_flag(proc: subprocess.Popen[bytes] | None) -> StopFlag:
    """A flag set as soon as ``proc`` exits (never, for no process)."""
    flag = StopFlag()
    if proc is not None:
        def watch() -> None:
            proc.wait()
            flag.set()

        threading.Thread(target=watch, daemon=True).start()
    return flag


def _check_planner_name(name: str, what: str) -> None:
    if name not in PLANNERS:
        raise MazebotError(f"{what} {name!r}: unknown planner; known: "
                           f"{', '.join(sorted(PLANNERS))}")


def replay_into_planner(bag: Bag, bus_cfg: BusConfig, *, namespace: str | None = None,
                        planner: str | None = None, maze: str | None = None,
                        compare: bool = True, ignore: Sequence[str] = (),
                        max_diffs: int = 5, resend_s: float = 1.0, max_resends: int = 10,
                        extra_args: Sequence[str] = (), progress: bool = True,
                        start_timeout_s: float = 60.0, private_router: bool = False,
                        connect_timeout_s: float | None = DEFAULT_CONNECT_TIMEOUT_S) -> int:
    """Feed a planner the recording's planner inputs; returns the exit code.

    ``private_router``: run against a router of our own (``bus_cfg.connect`` is replaced by
    its endpoint); otherwise a router must answer at ``bus_cfg.connect`` within
    ``connect_timeout_s``."""
    ignore = list(ignore)
    bad = [f for f in ignore if f not in Plan.__struct_fields__]
    if bad:
        raise MazebotError(f"--ignore {', '.join(bad)}: not Plan fields "
                           f"({', '.join(Plan.__struct_fields__)})")
    if planner is not None:
        _check_planner_name(planner, "--planner")
    realtime = bag.meta("mode") == "realtime"
    pt = planner_ticks(bag, realtime=realtime)
    if pt.screened:
        print(f"replay: left out {pt.screened} recorded planner message"
              f"{'s' if pt.screened > 1 else ''}: {pt.screen_note}", file=sys.stderr)
    if not pt.ticks:
        raise MazebotError(f"{bag.path}: no recorded plan with its odom and obstacles inputs")
    if pt.skipped:
        log.warning("replay: %d recorded plans lack a recorded input and are skipped",
                    len(pt.skipped))
    ns = namespace or DEFAULT_NAMESPACE
    cfg = msgspec.structs.replace(bus_cfg, namespace=ns)
    comparison = Comparison()
    # The planner started here joins as the planner: with the private router's credentials,
    # or planner.cred beside the replay's own, else $MAZEBOT_SECRETS's (never the replay's,
    # which may not put plans).
    planner_credentials = ""
    if bus_cfg.credentials and not Path(bus_cfg.credentials).is_dir():
        sibling = Path(bus_cfg.credentials).with_name("planner.cred")
        planner_credentials = str(sibling) if sibling.exists() else ""
    elif bus_cfg.credentials:
        planner_credentials = bus_cfg.credentials  # a secrets folder: its planner.cred
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mazebot-replay-")))
        if private_router:
            endpoint = stack.enter_context(local_router(namespace=ns))
            cfg = msgspec.structs.replace(cfg, connect=[endpoint.endpoint],
                                          credentials=endpoint.credentials("replay"))
            planner_credentials = endpoint.credentials("planner")
            print(f"replay: private router on {endpoint}", flush=True)
        bus = stack.enter_context(Bus(cfg, "replay", connect_timeout_s=connect_timeout_s))
        plans: queue.Queue[Plan] = queue.Queue()
        bus.subscribe(T.PLANNER, lambda t, m: plans.put(m))
        pubs = {t.name: bus.publisher(t) for t in INPUTS}
        proc: subprocess.Popen[bytes] | None = None
        if not private_router and "planner" in bus.alive_services(timeout_s=1.0):
            print(f"replay: using the planner already running in {ns}", flush=True)
        else:
            name = planner or bag.meta("planner")
            if not name:
                raise MazebotError(f"{bag.path}: no planner in the recording's metadata; "
                                   "pass --planner NAME")
            if planner is None:
                _check_planner_name(name, f"{bag.path}: the recorded planner")
            recorded = bag.meta("planner")
            if compare and recorded and name != recorded and "planner" not in ignore:
                ignore.append("planner")
                print(f"replay: into {name}, recorded with {recorded}: the plans' planner "
                      "field is left out of the comparison", flush=True)
            # The recorded flags (e.g. --diagonal) plus the user's extra ones.
            flags = recorded_planner_flags(bag) + list(extra_args)
            if realtime and "--realtime" not in flags:
                flags.append("--realtime")
            child = start_planner(cfg, ns, name, _maze_file(bag, maze, tmp),
                                  tmp / "planner.log", flags, credentials=planner_credentials)
            proc = child.popen
            stack.callback(_stop_planner, proc)
            try:  # its ready line; fails at once, with its exit code, if it exits first
                child.wait_for("planner ready", timeout_s=start_timeout_s)
            except ProcessWaitError as e:
                raise MazebotError(
                    (f"the planner exited {e.exit_code} before coming up" if e.exit_code
                     is not None else f"the planner did not come up in {start_timeout_s:.0f} s")
                    + _tail(tmp, proc)) from None
        exited = _exit_flag(proc)
        missing = bus.wait_alive(["planner"], timeout_s=start_timeout_s, stop=exited)
        if missing:
            if proc is not None and proc.poll() is not None:
                raise MazebotError(f"the planner exited {proc.returncode} before coming up"
                                   f"{_tail(tmp, proc)}")
            raise MazebotError("the planner did not come up in "
                               f"{start_timeout_s:.0f} s{_tail(tmp, proc)}")
        unmatched = wait_matching(pubs.values(), timeout_s=10.0, stop=exited)
        if unmatched:
            raise MazebotError(f"the planner does not subscribe to {', '.join(unmatched)}"
                               f"{_tail(tmp, proc)}")
        print(f"replay ready: {len(pt.ticks)} planner ticks into {ns}/planner", flush=True)
        bar = Progress(len(pt.ticks), label="replay planner") if progress else None
        for n, tick in enumerate(pt.ticks, 1):
            got = _feed(tick, pubs, plans, resend_s, max_resends, proc)
            if got is None:
                raise MazebotError(f"the planner did not answer tick {tick.stamp_ns / 1e9:.3f}"
                                   f" s after {max_resends} re-sends{_tail(tmp, proc)}")
            if compare:
                comparison.add(tick.stamp_ns, tick.plan, got, ignore=ignore)
            if bar is not None:
                bar.update(n, tick.stamp_ns)
        if bar is not None:
            bar.close()
    if not compare:
        print(f"replayed {len(pt.ticks)} ticks into the planner; {len(pt.ticks)} plans received")
        return 0
    print(comparison.report(max_diffs=max_diffs, ignore=ignore))
    return 0 if comparison.identical == comparison.total else 1


def _stop_planner(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is not None:
        return  # it exited by itself: the error raised then says so, with its output
    code = stop_process(proc)
    if code not in (0, -2):
        log.warning("replay: the planner exited %d", code)


def _feed(tick: Tick, pubs: dict[str, Any], plans: queue.Queue[Plan], resend_s: float,
          max_resends: int, proc: subprocess.Popen[bytes] | None) -> Plan | None:
    for _ in range(max_resends + 1):
        for name, data in tick.inputs:
            pubs[name].put_raw(data)
        deadline = time.monotonic() + resend_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                p = plans.get(timeout=min(left, 0.2))
            except queue.Empty:
                if proc is not None and proc.poll() is not None:
                    return None
                continue
            if p.stamp_ns == tick.stamp_ns:
                return p
    return None


def _tail(tmp: Path, proc: subprocess.Popen[bytes] | None) -> str:
    if proc is None:
        return ""
    try:
        text = (tmp / "planner.log").read_text(errors="replace")
    except OSError:
        return ""
    state = "running" if proc.poll() is None else f"exited {proc.returncode}"
    return f"\nplanner ({state}) log tail:\n{text[-2000:]}"
