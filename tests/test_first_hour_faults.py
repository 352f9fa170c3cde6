"""What a new user meets in a first hour, and must get one clear line for: a full disk under
the figures, a maze path that is a symlink loop or a device, a maze too large for
``mazebot explore``, a message stamped in the far future from a valid credential, a
``mazebot status`` asked while the run goes on, and help texts that name the package's
internal modules. In-process and without a stack (the run monitor is driven by hand on the
in-memory bus), so the whole file takes a few seconds."""

from __future__ import annotations

import errno
import json
import logging
import re
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest
from matplotlib.figure import Figure

import mazebot
from mazebot.common import topics as T
from mazebot.common.bus import BaseBus
from mazebot.common.cli import COMMANDS, main
from mazebot.common.errors import MazebotError
from mazebot.common.figfile import FigureError, save_figure
from mazebot.common.helptext import module_file, plain
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze, save_maze
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import Event, Odometry, Plan
from mazebot.services.launch.attached import ProgressWriter
from mazebot.services.launch.config import load_stack_config
from mazebot.services.launch.figures import plot_run
from mazebot.services.launch.launcher import ServiceFailure
from mazebot.services.launch.monitor import Progress, StackRun, gaps_line
from mazebot.services.launch.result import RunResult
from mazebot.services.launch.summary import AHEAD_NS, SimClock, believed_odoms
from mazebot.services.launch.supervise import PROGRESS_FILE, progress_line, run_lines
from mazebot.services.planner.explore import MAX_EXPLORE_SIDE
from mazebot.services.recorder.writer import BagWriter
from tests.helpers import wait_until

TICK_NS = 100_000_000
FAR_FUTURE_NS = 10**15
CORRIDOR = "o---o---o---o---o\n| S           G |\no---o---o---o---o\n"


# ----- 1. a figure on a full disk ------------------------------------------------------------
def _no_space(self: Figure, fname: object, **kw: object) -> None:
    """savefig on a full disk: some bytes written, then ENOSPC."""
    assert hasattr(fname, "write"), fname
    fname.write(b"\x89PNG partial")  # type: ignore[attr-defined]
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_figure_on_a_full_disk_is_one_error_and_leaves_no_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    maze = load_maze(None)
    out = tmp_path / "run.png"
    plot_run(maze, None, [], [], out)
    written = out.read_bytes()
    assert written.startswith(b"\x89PNG") and len(written) > 1000
    monkeypatch.setattr(Figure, "savefig", _no_space)
    with pytest.raises(FigureError) as e:
        plot_run(maze, None, [], [], out)
    assert str(e.value) == f"cannot write figure {out}: No space left on device"
    assert isinstance(e.value, MazebotError)
    # The older figure is kept whole; no temporary file is left beside it.
    assert out.read_bytes() == written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.png"]
    fresh = tmp_path / "fresh.png"
    with pytest.raises(FigureError):
        plot_run(maze, None, [], [], fresh)
    assert not fresh.exists(), "a 0-byte or partial figure was left"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.png"]


def test_a_figure_in_a_folder_that_cannot_be_written_names_the_path(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("not a folder")
    out = tmp_path / "file" / "run.png"
    fig = Figure()
    with pytest.raises(FigureError, match=re.escape(f"cannot write figure {out}: Not a "
                                                    "directory")):
        save_figure(fig, out, dpi=50)


# ----- the run monitor, driven by hand on the in-memory bus ---------------------------------
class BusOnly:
    """A launcher that starts nothing: the test plays the stack on the same router."""

    bus_name = "memory"
    endpoint = ""

    def __init__(self, router: MemoryRouter) -> None:
        self.router = router

    def start(self, say: Callable[[str], None],
              on_bus: Callable[[BaseBus], None]) -> BaseBus:
        bus = MemoryBus(self.router, "run", namespace="bot")
        on_bus(bus)
        return bus

    def failed(self, now: float) -> ServiceFailure | None:
        return None

    def poll(self, say: Callable[[str], None]) -> None:
        return None

    def stop(self) -> None:
        return None

    def log_of(self, service: str) -> str:
        return ""

    def restarts(self) -> dict[str, int]:
        return {}


Published = tuple[str, T.Topic, msgspec.Struct]  # (service, topic, message)


def corridor_run(forged: Published | None = None, *, after_tick: int = 10) -> list[Published]:
    """A run along the 4-cell corridor as the services publish it: the robot 0.1 m a tick
    from (0,0)'s centre to (3,0)'s (31 ticks), the planner's plan each tick and its
    goal_reached at the last; ``forged`` is put after tick ``after_tick``'s messages."""
    out: list[Published] = []
    for k in range(31):
        stamp, x = k * TICK_NS, 0.5 + 0.1 * k
        arrived = (int(x - 0.5 + 1e-9), 0)
        out.append(("sim", T.ODOM, Odometry(stamp_ns=stamp, x_m=x, y_m=0.5, yaw_rad=0.0)))
        out.append(("planner", T.PLANNER, Plan(
            stamp_ns=stamp, status="reached" if k == 30 else "exploring",
            path=[(i, 0) for i in range(arrived[0], 4)], next_x_m=min(arrived[0] + 1.5, 3.5),
            next_y_m=0.5, planner="astar", cell=(int(x), 0), arrived=arrived)))
        if k == 30:
            out.append(("planner", T.EVENTS, Event(stamp_ns=stamp, kind="goal_reached",
                                                   source="planner", message="goal (3, 0)")))
        if k == after_tick and forged is not None:
            out.append(forged)
    return out


FORGED: dict[str, Published] = {
    "odom": ("sim", T.ODOM, Odometry(stamp_ns=FAR_FUTURE_NS, x_m=3.5, y_m=0.5, yaw_rad=0.0)),
    "plan": ("planner", T.PLANNER, Plan(stamp_ns=FAR_FUTURE_NS, status="reached", path=[],
                                        next_x_m=0.5, next_y_m=0.5, planner="astar",
                                        arrived=(0, 0))),
    "goal_reached": ("planner", T.EVENTS, Event(stamp_ns=FAR_FUTURE_NS, kind="goal_reached",
                                                source="planner", message="forged")),
}


def _stack(tmp_path: Path, name: str, *, record: str) -> tuple[StackRun, MemoryRouter]:
    maze = tmp_path / "corridor.txt"
    maze.write_text(CORRIDOR)
    cfg = msgspec.structs.replace(load_stack_config(None), maze=str(maze), timeout_s=10.0)
    router = MemoryRouter()
    stack = StackRun(cfg, tmp_path / name, quiet=True, launcher=BusOnly(router),
                     record=record)  # type: ignore[arg-type]
    return stack, router


def live_run(tmp_path: Path, name: str, forged: Published | None, *,
             messages: list[Published] | None = None) -> tuple[str, StackRun, RunResult]:
    """The monitor following ``corridor_run`` (or ``messages``, in that order) live, nothing
    recorded (it summarises what it saw)."""
    stack, router = _stack(tmp_path, name, record="summary")
    stack.start()
    buses: dict[str, MemoryBus] = {}
    for service, topic, msg in corridor_run(forged) if messages is None else messages:
        bus = buses.setdefault(service, MemoryBus(router, service, namespace="bot"))
        bus.publisher(topic).put(msg)
    try:
        outcome = stack.watch()
    finally:
        stack.stop()
    return outcome, stack, stack.finish(figures=False)


def recorded_run(tmp_path: Path, name: str, forged: Published | None) -> RunResult:
    """The summary of ``corridor_run`` from its recording (the monitor saw the goal)."""
    stack, _ = _stack(tmp_path, name, record="full")
    stack.out.mkdir(parents=True)
    w = BagWriter(stack.out / "run.mcap", namespace="bot", foxglove=False)
    for service, topic, msg in corridor_run(forged):
        w.record(topic.publish_key("bot", service), msgspec.json.encode(msg))
    w.finish()
    stack.progress.outcome, stack.progress.message = "reached", "goal (3, 0)"
    return stack.finish(figures=False)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", list(FORGED))
def test_a_far_future_stamp_changes_neither_outcome_nor_time_nor_claims_a_gap(
        tmp_path: Path, kind: str) -> None:
    plain_outcome, _, plain_live = live_run(tmp_path, "plain", None)
    outcome, stack, live = live_run(tmp_path, "forged", FORGED[kind])
    assert (plain_outcome, outcome) == ("reached", "reached"), stack.progress.message
    assert stack.progress.sim_s == pytest.approx(3.0), "the clock jumped"
    assert stack.progress.ignored_messages == 1
    for forged_run, plain_run in ((live, plain_live),
                                  (recorded_run(tmp_path, "rec-forged", FORGED[kind]),
                                   recorded_run(tmp_path, "rec-plain", None))):
        assert (forged_run.sim_time_s, forged_run.traversed, forged_run.moves) == \
            (plain_run.sim_time_s, plain_run.traversed, plain_run.moves) == \
            (3.0, [(0, 0), (1, 0), (2, 0), (3, 0)], 3)
        assert forged_run.recording_gaps == [] and gaps_line(forged_run) == "", \
            "the summary claims the recorder was restarted"
        assert forged_run.ticks == 31 and forged_run.reached


def test_the_clock_follows_a_real_jump_but_not_a_lone_spike() -> None:
    def odoms(*stamps_s: float) -> list[Odometry]:
        return [Odometry(stamp_ns=round(s * 1e9), x_m=0.5, y_m=0.5, yaw_rad=0.0)
                for s in stamps_s]

    def stamps(believed: list[Odometry]) -> list[float]:
        return [o.stamp_ns / 1e9 for o in believed]

    # A recorder restarted: ticks missing, then the clock goes on from further ahead.
    assert stamps(believed_odoms(odoms(0.0, 0.1, 0.2, 7.5, 7.6, 7.7))) == \
        [0.0, 0.1, 0.2, 7.5, 7.6, 7.7]
    # One forged far-future stamp between ticks, or at the end: never believed.
    assert stamps(believed_odoms(odoms(0.0, 0.1, 1e6, 0.2, 0.3, 1e6))) == [0.0, 0.1, 0.2, 0.3]
    clock = SimClock()
    for o in odoms(0.0, 1e6, 0.1, 0.2):
        clock.offer(o)
    assert (clock.now_ns, clock.ignored, clock.dropped_ns) == (200_000_000, 1, 10**15)
    assert AHEAD_NS == 1_000_000_000  # the margin the services drop future input at, too


# ----- 1 (continued): the run goes on without its figure -----------------------------------
@pytest.mark.timeout(30)
def test_a_run_whose_figure_cannot_be_written_ends_with_one_warning(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    stack, router = _stack(tmp_path, "full-disk", record="summary")
    stack.start()
    buses: dict[str, MemoryBus] = {}
    for service, topic, msg in corridor_run():
        buses.setdefault(service, MemoryBus(router, service, namespace="bot")).publisher(
            topic).put(msg)
    try:
        assert stack.watch() == "reached"
    finally:
        stack.stop()
    monkeypatch.setattr(Figure, "savefig", _no_space)
    with caplog.at_level(logging.WARNING, logger="mazebot.run"):
        result = stack.finish()
    assert result.reached and (stack.out / "summary.json").exists()
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert [r.getMessage() for r in warnings] == [
        f"no run.png: cannot write figure {stack.out / 'run.png'}: No space left on device"]
    assert warnings[0].exc_info is None, "a traceback with the line"
    assert not (stack.out / "run.png").exists()
    assert not list(stack.out.glob(".*.tmp"))


# ----- 2. maze paths that are not files ---------------------------------------------------
@pytest.fixture
def loop(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A symlink loop (a -> b -> a); the cli runs in its folder (no runs/ made)."""
    (tmp_path / "a.txt").symlink_to(tmp_path / "b.txt")
    (tmp_path / "b.txt").symlink_to(tmp_path / "a.txt")
    monkeypatch.chdir(tmp_path)
    return tmp_path / "a.txt"


LOOP_CASES = [["maze", "show"], ["explore", "--maze"], ["run", "--maze"],
              ["up", "--print", "--maze"]]


@pytest.mark.parametrize("argv", LOOP_CASES, ids=[" ".join(a) for a in LOOP_CASES])
def test_a_symlink_loop_is_called_one(loop: Path, capsys: pytest.CaptureFixture[str],
                                      argv: list[str]) -> None:
    t0 = time.monotonic()
    assert main([*argv, str(loop)]) == 2
    assert time.monotonic() - t0 < 2.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "symlink loop" in err[0] and str(loop) in err[0], err
    assert "no such file" not in err[0].lower(), err
    assert not (loop.parent / "runs").exists()


DEVICE_CASES = [["maze", "show"], ["explore", "--maze"], ["run", "--maze"],
                ["up", "--print", "--maze"], ["up", "--maze"]]


@pytest.mark.parametrize("argv", DEVICE_CASES, ids=[" ".join(a) for a in DEVICE_CASES])
def test_a_device_as_a_maze_ends_at_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str],
                                         argv: list[str]) -> None:
    monkeypatch.chdir(tmp_path)
    t0 = time.monotonic()
    assert main([*argv, "/dev/zero"]) == 2
    assert time.monotonic() - t0 < 2.0, "read /dev/zero"
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mazebot {argv[0]}: error: /dev/zero:0:0: not a regular file"], err
    assert not (tmp_path / "runs").exists()


# ----- 3. explore's size limit -----------------------------------------------------------
def test_explore_refuses_a_maze_above_its_limit_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    side = MAX_EXPLORE_SIDE + 1
    big = tmp_path / "big.txt"
    save_maze(Maze.empty(side, 2, fill=0, boundary=1), big)
    t0 = time.monotonic()
    assert main(["explore", "--maze", str(big)]) == 2
    assert time.monotonic() - t0 < 2.0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mazebot explore: error: --maze {big}: a {side}x2 maze is above explore's "
                   f"limit of {MAX_EXPLORE_SIDE}x{MAX_EXPLORE_SIDE} cells (--max-size N "
                   "raises it)"], err
    # The override: the open maze is explored (its goal is the centre, found at once).
    assert main(["explore", "--maze", str(big), "--max-size", str(side), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reached"]
    assert main(["explore", "--max-size", "0"]) == 2
    assert "--max-size: expected a number of cells >= 1, got 0" in capsys.readouterr().err


# ----- 5. mazebot status while the run goes on --------------------------------------------
def test_status_shows_time_moves_and_phase_while_the_run_goes_on(tmp_path: Path) -> None:
    (tmp_path / "stack.json").write_text("{}")
    assert run_lines(tmp_path) == ["run: going on (no outcome yet)"]
    progress = Progress(arrived=[(0, 0), (1, 0), (1, 1)], status="exploring", sim_s=12.34,
                        phase="search")
    with ProgressWriter(tmp_path, progress, every_s=0.05):
        line = run_lines(tmp_path)[0]
        assert line == "run: going on: 12.3 s simulated, 2 moves, exploring, phase search, " \
                       "cell (1, 1)", line
        progress.arrived.append((2, 1))
        progress.sim_s = 15.0
        wait_until(lambda: "3 moves" in run_lines(tmp_path)[0], timeout_s=5.0,
                   what="the progress file rewritten while the run goes on")
    assert run_lines(tmp_path)[0].startswith("run: going on: 15.0 s simulated, 3 moves")
    assert not list(tmp_path.glob(".*.tmp"))
    path = tmp_path / PROGRESS_FILE
    later = path.stat().st_mtime + 60
    assert progress_line(path, now=later).endswith("(written 60 s ago)")
    path.write_text("{not json")
    assert run_lines(tmp_path) == ["run: going on (no outcome yet)"]


# ----- 6. help texts without internal module names ------------------------------------------
#: ``mazebot.<x>.<y>``: a module path; ``mazebot.<name>`` is allowed when it is the public API.
_DOTTED = re.compile(r"\bmazebot\.([A-Za-z_]\w*)(\.\w+)?")
#: A module's own file names (``.replay_planner``, ``.config``), not a file extension.
_MODULES = {p.stem for d in Path(mazebot.__file__).parent.iterdir() if d.is_dir()
            for p in d.resolve().rglob("*.py")} - {"__init__"}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_names_no_internal_module(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main([command, "--help"])
    except SystemExit as e:  # argparse's --help
        code = int(e.code or 0)
    assert code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: mazebot {command}"), text[:200]
    for m in _DOTTED.finditer(text):
        assert m.group(2) is None and m.group(1) in mazebot.__all__, \
            f"mazebot {command} --help names {m.group(0)!r}"
    for m in re.finditer(r"(?<![\w/.<>*-])\.([a-z_]\w*)", text):
        assert m.group(1) not in _MODULES, f"mazebot {command} --help names .{m.group(1)}"


def test_module_roles_become_files_a_reader_can_open() -> None:
    assert module_file("mazebot.common.security") == "common/security.py"
    assert module_file("mazebot.services.launch") == "services/launch/"
    assert module_file(".replay_planner") == "replay_planner.py"
    assert plain("see :mod:`mazebot.common.security` and :func:`mazebot.run`, "
                 ":func:`mazebot.common.security.roles`, :meth:`~.recording.Bag.read`") == \
        "see common/security.py and mazebot.run, roles, read"


@pytest.mark.timeout(60)
def test_a_goal_event_that_overtakes_the_odometry_still_ends_the_run(tmp_path: Path) -> None:
    """On a loaded machine the monitor (not in the lockstep loop) falls behind, and the
    planner's events, at a higher priority than odometry and each key on its own subscriber,
    overtake ticks of odometry still on their way: the goal event of the last tick arrives
    while the monitor's clock is 1.5 s behind it. It waits for the clock, and ends the run
    at the goal, nothing ignored (dropped, the run went on to its time limit)."""
    messages = corridor_run()
    late_odom = [m for m in messages if m[1] is T.ODOM and m[2].stamp_ns > 15 * TICK_NS]
    early = [m for m in messages if not any(m is o for o in late_odom)]
    outcome, stack, result = live_run(tmp_path, "overtaken", None,
                                      messages=early + late_odom)
    assert outcome == "reached", stack.progress.message
    assert stack.progress.sim_s == pytest.approx(3.0)
    assert stack.progress.ignored_messages == 0
    assert result.moves == 3
