"""The run monitor: start a stack through a launcher, follow the run on the bus (progress,
goal reached / no path / collision / timeout / a failed service), stop everything, and
collect the result (:class:`~.result.RunResult`) from the recording, or from what the
monitor saw when nothing was recorded.

The same monitor serves both launchers (processes under supervisord, threads on the
in-memory bus): the outcome rules live here once.
"""

from __future__ import annotations

import heapq
import logging
import queue
import re
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec

from mazebot.common import pipeline as P
from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, StopFlag
from mazebot.common.figfile import FigureError
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import Event, Odometry, Plan, WallMap

from .config import StackConfig, sim_tick_ns
from .figures import plot_run
from .launcher import Launcher, ServiceFailure
from .progress import LiveLine
from .result import BusName, Record, RunResult, encode_summary
from .summary import AHEAD_NS, RunRecord, SimClock, believable, read_run, recordings, summarize

if TYPE_CHECKING:
    from .supervise import Supervisor

log = logging.getLogger("mazebot.run")

#: Plans and events held for the simulator's clock to reach them (:meth:`StackRun._next`):
#: a thousand is a hundred seconds of plans at 10 Hz, far more than a monitor falls behind.
MAX_AHEAD = 1024
#: The tick's time in a step error's text ("planner: step failed at t=3.1s: ValueError: x").
_STEP_FAILED = re.compile(r"^\S+: step failed at t=[-\d.e+]+s: ")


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
    #: Messages stamped ahead of the simulator's clock, not believed.
    ignored_messages: int = 0
    #: The service that failed the run (outcome "failed"), when one is to blame.
    failure: ServiceFailure | None = None
    #: The competition task's phase the planner is in ("" for reach).
    phase: str = ""


def make_launcher(cfg: StackConfig, out: Path, maze: Maze, *, bus: BusName,
                  config_dir: Path | None = None, table: P.Table = P.PIPELINE) -> Launcher:
    """The launcher of the pipeline ``table`` for ``bus``: "zenoh" (processes under
    supervisord) or "memory" (threads of this process)."""
    if bus == "memory":
        from .inproc import ThreadLauncher

        return ThreadLauncher(cfg, out, maze, config_dir=config_dir, table=table)
    if bus == "zenoh":
        from .supervised import SupervisedLauncher

        return SupervisedLauncher(cfg, out, table=table)
    raise ValueError(f"bus must be 'zenoh' or 'memory', not {bus!r}")


class StackRun:
    """One run of the stack; usable from tests (start, watch, inspect, stop, finish)."""

    def __init__(self, cfg: StackConfig, out_dir: Path, *, quiet: bool = False,
                 bus: BusName = "zenoh", config_dir: Path | None = None,
                 record: Record = "full", table: P.Table = P.PIPELINE,
                 launcher: Launcher | None = None) -> None:
        self.cfg = cfg
        self.out = out_dir.resolve()
        self.record = record
        # An unsolvable maze is a legitimate run: it ends with no_path when the queue runs
        # empty (docs/seed.md#replanning-and-end-conditions).
        self.maze: Maze = load_maze(cfg.maze_path(), check_reachable=False)
        self.launcher = launcher or make_launcher(cfg, self.out, self.maze, bus=bus,
                                                  config_dir=config_dir, table=table)
        self.quiet = quiet
        self.progress = Progress()
        self.bus: BaseBus | None = None
        self.t0 = 0.0
        # On a terminal, one progress line redrawn in place; else a line per cell.
        self.live = LiveLine(enabled=not quiet and sys.stdout.isatty(),
                             cells=self.maze.width * self.maze.height, t0=lambda: self.t0)
        self._odom: Odometry | None = None
        self._goal_claim: Event | None = None
        #: The newest plan's stamp (the goal's tick's plan may come after its event).
        self._plan_ns = -1
        #: Wall instants of the first and the last odometry seen: the stepping's span.
        self.first_tick_t: float | None = None
        self.last_tick_t = 0.0
        #: What the monitor saw, summarised when nothing was recorded.
        self.seen: RunRecord | None = None if record == "full" else RunRecord()
        #: Each service's last step error (its text without the tick's time).
        self._last_error: dict[str, str] = {}
        #: The simulator's clock, from the odometry it believes; what comes out of the inbox
        #: believed and not yet acted on (a held-back odometry comes out with its next).
        self.clock = SimClock()
        self._pending: deque[object] = deque()
        #: Plans and events stamped ahead of the simulator's clock here, in stamp order (see
        #: :meth:`_next`), at most :data:`MAX_AHEAD`.
        self._ahead: list[tuple[int, int, Plan | Event]] = []
        self._ahead_seq = 0

    @property
    def bus_name(self) -> BusName:
        return self.launcher.bus_name

    @property
    def supervisor(self) -> Supervisor | None:
        """The run's supervisor (processes; None on the in-memory bus or once stopped)."""
        from .supervised import SupervisedLauncher

        return self.launcher.supervisor if isinstance(self.launcher, SupervisedLauncher) \
            else None

    # ----- lifecycle -----------------------------------------------------------------------
    def start(self) -> None:
        self.t0 = time.monotonic()
        self.out.mkdir(parents=True, exist_ok=True)
        self.bus = self.launcher.start(self._say, self._subscribe)

    def _subscribe(self, bus: BaseBus) -> None:
        bus.subscribe_many((T.EVENTS, T.PLANNER, T.ODOM), ordered=False)
        bus.subscribe(T.OBSTACLES)  # cells known, for the progress line
        bus.declare_alive()  # subscribed: a simulator awaiting the monitor may start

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
                failed = self.launcher.failed(now)
                if failed is not None:
                    p.failure = failed
                    return self._end("failed", failed.message())
                self.launcher.poll(self._say)
            try:
                msg = self._next(timeout_s=0.2)
            except queue.Empty:
                continue
            self.live.on_message(msg, max(len(p.arrived) - 1, 0))
            self._keep(msg)
            if isinstance(msg, Plan):
                if self._on_plan(msg) and until_arrived is not None and \
                        len(p.arrived) >= until_arrived:
                    return ""
            elif isinstance(msg, Odometry):
                # Simulated time is the simulator's clock alone (its odometry), never a
                # stamp another service put on its message.
                self._odom = msg
                p.sim_s = msg.stamp_ns / 1e9
                if p.sim_s >= self.cfg.max_sim_s:
                    return self._end("timeout", f"simulated-time limit {self.cfg.max_sim_s:g}s")
                self.last_tick_t = time.monotonic()
                if self.first_tick_t is None:
                    self.first_tick_t = self.last_tick_t
                if self._goal_claim is not None and msg.stamp_ns >= self._goal_claim.stamp_ns:
                    claim, self._goal_claim = self._goal_claim, None
                    if self._robot_at_goal(msg, claim):
                        p.goal_wall_s = time.monotonic() - self.t0
                        self._drain_plans(claim.stamp_ns)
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
                        p.failure = ServiceFailure("recorder", msg.message)
                        return self._end("failed", f"{msg.message} (run folder {self.out})")
                    repeated = self._repeated_error(msg)
                    if repeated is not None:
                        p.failure = repeated
                        return self._end("failed", repeated.message())
                if msg.kind == "goal_reached":
                    # Believed once the simulator's own pose is in a goal cell at that tick.
                    odom = self._odom
                    if odom is not None and odom.stamp_ns >= msg.stamp_ns:
                        if self._robot_at_goal(odom, msg):
                            p.goal_wall_s = time.monotonic() - self.t0
                            self._drain_plans(msg.stamp_ns)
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

    def _repeated_error(self, event: Event) -> ServiceFailure | None:
        """A service whose step failed with the same error as its last one: a fault that
        repeats on the same input is a bug, and retrying it (a re-sent tick, the next tick)
        would only repeat it until the timeout. None for a first or a different error."""
        what = _STEP_FAILED.sub("", event.message)
        last = self._last_error.get(event.source)
        self._last_error[event.source] = what
        if last != what:
            return None
        return ServiceFailure(event.source, f"failed twice on the same error, a bug (not "
                              f"retried): {what}", self.launcher.log_of(event.source))

    def _on_plan(self, msg: Plan) -> bool:
        """A plan into the progress (status, phase, the cells arrived at); True when it
        arrived at a new cell."""
        p = self.progress
        self._plan_ns = max(self._plan_ns, msg.stamp_ns)
        p.status, p.phase = msg.status, msg.phase or p.phase
        cell = (int(msg.arrived[0]), int(msg.arrived[1]))
        if p.arrived and p.arrived[-1] == cell:
            return False
        p.arrived.append(cell)
        if not self.live.enabled:
            self._say(f"  t_sim={p.sim_s:7.1f}s  cell {cell}  moves "
                      f"{len(p.arrived) - 1}  plan "
                      f"{len(msg.path) - 1 if msg.path else '-'} to go")
        return True

    def _drain_plans(self, stamp_ns: int, *, timeout_s: float = 5.0) -> None:
        """Take what is still on its way until the plan of the goal's tick is in (each key
        has its own subscriber through a router, so the goal event can come before that
        tick's plan): the progress (and, with nothing recorded, the summary) ends with the
        goal's cell; at most ``timeout_s``."""
        if self.bus is None:
            return
        deadline = time.monotonic() + timeout_s
        while self._plan_ns < stamp_ns:
            left = deadline - time.monotonic()
            if left <= 0:
                log.warning("the plan of the goal's tick (stamp %d) did not arrive within "
                            "%.0f s; the summary ends at the last plan seen", stamp_ns,
                            timeout_s)
                return
            try:
                msg = self._next(timeout_s=min(left, 0.2))
            except queue.Empty:
                continue
            self._keep(msg)
            if isinstance(msg, Plan):
                self._on_plan(msg)

    def _next(self, *, timeout_s: float) -> object:
        """The next message the monitor believes: an odometry that continues the simulator's
        clock (:class:`~.summary.SimClock`; a held-back jump comes out with the odometry that
        confirms it), a plan or an event once that clock is within
        :data:`~.summary.AHEAD_NS` of its stamp, anything else as it came. Raises
        ``queue.Empty`` when nothing arrived within ``timeout_s``, or what arrived is not
        believed yet (the caller's checks run before the next wait).

        A plan or an event stamped further ahead waits for the clock rather than being
        dropped: each key has its own subscriber, events travel at a higher priority than
        odometry, and this monitor is not in the lockstep loop, so when it falls behind
        (a loaded machine) the planner's goal event overtakes ten ticks of odometry still on
        their way to it; dropped, it would leave the run going to its time limit. One
        stamped ahead of every tick the simulator makes (forged) never comes out, and cannot
        end a run: the goal is believed only with the simulator's pose in a goal cell."""
        if not self._pending:
            assert self.bus is not None
            _topic, msg = self.bus.inbox.get(timeout=timeout_s)
            if isinstance(msg, Odometry):
                ignored = self.clock.ignored
                self._pending.extend(self.clock.offer(msg))
                if self.clock.ignored > ignored:  # a held-back one the clock did not follow
                    self._ignored(self.clock.dropped_ns)
                self._release_ahead()
            elif isinstance(msg, Plan | Event) and \
                    msg.stamp_ns > self.clock.now_ns + AHEAD_NS:
                self._hold_ahead(msg)
            else:
                self._pending.append(msg)
            if not self._pending:
                raise queue.Empty
        return self._pending.popleft()

    def _hold_ahead(self, msg: Plan | Event) -> None:
        """Keep ``msg`` until the clock reaches it; past :data:`MAX_AHEAD` held, the one
        stamped furthest ahead is counted and dropped (memory stays bounded whatever a
        sender stamps)."""
        self._ahead_seq += 1
        heapq.heappush(self._ahead, (msg.stamp_ns, self._ahead_seq, msg))
        if len(self._ahead) > MAX_AHEAD:
            furthest = max(self._ahead)
            self._ahead.remove(furthest)
            heapq.heapify(self._ahead)
            self._ignored(furthest[0])

    def _release_ahead(self) -> None:
        """The held plans and events the clock has now reached, in stamp order, after the
        odometry that moved it."""
        limit = self.clock.now_ns + AHEAD_NS
        while self._ahead and self._ahead[0][0] <= limit:
            self._pending.append(heapq.heappop(self._ahead)[2])

    def _ignored(self, stamp_ns: int) -> None:
        self.progress.ignored_messages += 1
        if self.progress.ignored_messages == 1:
            log.warning("ignored a message stamped %d, ahead of the simulator's clock (%d); "
                        "further ones are only counted", stamp_ns, self.clock.now_ns)

    def _keep(self, msg: object) -> None:
        """Keep what the summary needs when nothing is recorded (the recording is the
        source of truth otherwise)."""
        seen = self.seen
        if seen is None:
            return
        if isinstance(msg, Plan):
            seen.plans.append(msg)
        elif isinstance(msg, Odometry):
            seen.odoms.append(msg)
        elif isinstance(msg, WallMap):
            seen.last_map = msg
        elif isinstance(msg, Event) and msg.source == T.EVENT_OWNERS.get(msg.kind, msg.source):
            seen.events.append(msg)

    def _robot_at_goal(self, odom: Odometry, claim: Event) -> bool:
        cell = self.maze.cell_at(odom.x_m, odom.y_m)
        if cell in self.maze.goals:
            return True
        self.progress.ignored_events += 1
        log.warning("ignored goal_reached stamped %d: the simulator has the robot in cell %s "
                    "at %d, not in a goal cell", claim.stamp_ns, cell, odom.stamp_ns)
        return False

    def _end(self, outcome: str, message: str) -> str:
        # What waited for a tick the run never reached was stamped ahead of every tick the
        # simulator made: not believed.
        for stamp_ns, _, _ in sorted(self._ahead):
            self._ignored(stamp_ns)
        self._ahead.clear()
        self.live.newline()
        self.progress.outcome, self.progress.message = outcome, message
        if not self.progress.goal_wall_s:
            self.progress.goal_wall_s = time.monotonic() - self.t0
        return outcome

    def stop(self) -> None:
        """Stop every service and close the monitor's session; idempotent."""
        try:
            self.launcher.stop()
        finally:
            if self.bus is not None:
                self.bus.close()
                self.bus = None

    def _say(self, text: str) -> None:
        if not self.quiet:
            self.live.newline()
            print(text, flush=True)

    # ----- results -------------------------------------------------------------------------
    def finish(self, *, figures: bool = True) -> RunResult:
        """The run's result, from the recording (or, when nothing was recorded, from what the
        monitor saw); writes summary.json unless ``record`` is "none", and with ``figures``
        run.png (and pid.png from a recording)."""
        # What the run believes: the gaps, the trail and the summary leave out odometry that
        # does not continue the simulator's clock, and what is stamped ahead of it.
        rec = believable(self.seen if self.seen is not None else read_run(
            recordings(self.out), self.cfg.namespace))
        summary = summarize(rec, self.maze, planner=self.cfg.planner + (
            "+diagonal" if self.cfg.diagonal else ""), sensing=self.cfg.sensing,
            wall_time_s=self.progress.goal_wall_s, outcome=self.progress.outcome,
            diagonal=self.cfg.diagonal, task=self.cfg.task, objective=self.cfg.objective)
        result = msgspec.convert(summary, RunResult)
        result = msgspec.structs.replace(
            result, message=self.progress.message,
            ignored_events=self.progress.ignored_events, error_events=self.progress.errors,
            recording_gaps=recording_gaps(rec.odoms, tick_ns=sim_tick_ns(self.cfg))
            if self.seen is None else [],
            wall_time_total_s=round(time.monotonic() - self.t0, 3),
            stepping_wall_s=round(self.last_tick_t - (self.first_tick_t or self.last_tick_t),
                                  3),
            restarts=self.launcher.restarts(),
            maze_path=str(self.cfg.maze_path()), bus=self.bus_name, record=self.record,
            out=str(self.out) if self.record != "none" else "")
        if self.record == "none":
            return result
        (self.out / "summary.json").write_text(encode_summary(result))
        if figures:
            self._figures(result, rec)
        return result

    def _figures(self, result: RunResult, rec: RunRecord) -> None:
        known = self.maze.unknown_copy()
        if rec.last_map is not None:
            known.update_from_wallmap(rec.last_map)
        try:
            plot_run(self.maze, known, [list(c) for c in result.traversed],
                     [list(c) for c in result.shortest], self.out / "run.png",
                     trail=[(o.x_m, o.y_m) for o in rec.odoms[::5]],
                     speed_path=[list(c) for c in result.speed_path or []] or None,
                     title=f"{self.maze.name}: {result.planner}, {self.cfg.sensing} sensing, "
                           f"{result.moves} moves, {result.collisions} collisions")
        except FigureError as e:  # e.g. a full disk: the run's result stands without it
            log.warning("no run.png: %s", e)
        if self.seen is not None:
            return  # the controller's plot reads its errors from the recording
        from mazebot.common.errors import BagError
        from mazebot.services.controller.plot import plot_pid
        from mazebot.services.controller.plot import read_run as read_pid_run

        try:
            plot_pid(read_pid_run(self.out / "run.mcap", namespace=self.cfg.namespace),
                     self.out / "pid.png", title=f"{self.maze.name}: controller")
        except (BagError, FigureError) as e:  # the controller never spoke, or a full disk
            log.warning("no pid.png: %s", e)


def gaps_line(result: RunResult) -> str:
    """The line that ends a run whose recording has gaps ("" when it has none)."""
    gaps = result.recording_gaps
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
