"""The pipeline on both buses: the in-memory pipeline (one process) and the Zenoh stack (real
processes under a real supervisord, through a real router) give the same run, tick for tick;
what only the pipeline decides (planners, sensing, diagonal moves, no path, timeouts,
realtime stepping) is tested on the in-memory bus, where a run costs a second or two."""

from __future__ import annotations

import re
import subprocess
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import pytest

from mazebot.common.messages import Plan
from mazebot.common.recording import read_bag
from mazebot.services.launch.config import StackConfig, load_stack_config
from mazebot.services.launch.monitor import StackRun
from mazebot.services.launch.summary import read_run
from tests.helpers import mazebot_cmd, python_env
from tests.stackcheck import (
    REPORT_SHORTEST,
    REPORT_TRAVERSAL,
    SUMMARY_KEYS,
    assert_clean_stop,
    cell_edges,
    cells,
    known_edges,
    run_cli,
    wrong_known_edges,
)

VARIANTS: dict[str, tuple[str, ...]] = {
    "seed/cell": (),
    "dstar/lidar": ("--planner", "dstar", "--sensing", "lidar"),
}


@dataclass
class Run:
    out: Path
    summary: dict[str, Any]
    stdout: str = ""
    returncode: int = 0

    def plans(self) -> list[Plan]:
        """The first plan of each tick, in tick order (a re-sent tick's copy left out), up
        to the one that ends the run: the ticks stepped while the run stops depend on how
        fast the stop reaches the simulator, not on the pipeline."""
        seen: dict[int, Plan] = {}
        for p in read_run([self.out / "run.mcap"], "bot").plans:
            seen.setdefault(p.stamp_ns, p)
        out = []
        for k in sorted(seen):
            out.append(seen[k])
            if seen[k].status != "exploring":
                break
        return out


def memory_run(out: Path, *, quiet: bool = True, **changes: Any
               ) -> tuple[str, StackRun, dict[str, Any]]:
    """One in-memory run in this process (no signal handlers installed): its outcome, the
    run and its summary (summary.json and the figures written)."""
    cfg: StackConfig = msgspec.structs.replace(load_stack_config(None), timeout_s=120,
                                               **changes)
    stack = StackRun(cfg, out, quiet=quiet, bus="memory")
    outcome = stack.execute()
    return outcome, stack, stack.finish(figures=False).as_dict()


_FLAGS = {"--planner": "planner", "--sensing": "sensing"}


def _changes(args: tuple[str, ...]) -> dict[str, str]:
    return {_FLAGS[k]: v for k, v in zip(args[::2], args[1::2], strict=True)}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[[str, str], Run]]:
    """``runs(bus, variant)``: each run made once per module, on first use."""
    cache: dict[tuple[str, str], Run] = {}

    def get(bus: str, variant: str) -> Run:
        if (bus, variant) not in cache:
            out = tmp_path_factory.mktemp(f"{bus}-{variant.replace('/', '-')}") / "run"
            if bus == "zenoh":
                proc, s = run_cli(out, *VARIANTS[variant])
                assert proc.returncode == 0, proc.stdout + proc.stderr
                cache[bus, variant] = Run(out, s, proc.stdout, proc.returncode)
            else:
                outcome, stack, s = memory_run(out, **_changes(VARIANTS[variant]))
                assert outcome == "reached", stack.progress.message
                cache[bus, variant] = Run(out, s)
        return cache[bus, variant]

    yield get


# ----- both buses, the same run --------------------------------------------------------------
@pytest.mark.system
@pytest.mark.timeout(320)
@pytest.mark.parametrize("variant", [
    # The default run (the report's) stays in the quick suite: the main job end to end,
    # through a real router, supervisord, pybullet and an MCAP file read back.
    "seed/cell", pytest.param("dstar/lidar", marks=pytest.mark.slow)])
def test_memory_and_zenoh_pipelines_give_the_same_run(runs: Callable[[str, str], Run],
                                                      variant: str) -> None:
    zen, mem = runs("zenoh", variant), runs("memory", variant)
    assert mem.summary["traversed"] == zen.summary["traversed"]
    assert mem.summary["shortest"] == zen.summary["shortest"]
    zp, mp = zen.plans(), mem.plans()
    assert len(mp) == len(zp) > 100
    assert mp == zp, next(f"first difference at t={a.stamp_ns / 1e9}s: {a} != {b}"
                          for a, b in zip(mp, zp, strict=True) if a != b)
    assert zen.summary["collisions"] == mem.summary["collisions"] == 0


@pytest.mark.system
@pytest.mark.timeout(320)
def test_default_run_reproduces_the_report(runs: Callable[[str, str], Run]) -> None:
    run = runs("zenoh", "seed/cell")
    out, s = run.out, run.summary
    assert SUMMARY_KEYS <= set(s)
    assert (s["planner"], s["sensing"]) == ("seed", "cell")
    assert s["reached"] is True and s["collisions"] == 0
    assert cells(s["traversed"]) == REPORT_TRAVERSAL and s["moves"] == 30
    assert cells(s["shortest"]) == REPORT_SHORTEST and len(s["shortest"]) - 1 == 18
    assert s["sim_time_s"] > 0 and s["wall_time_s"] > 0
    # The controller on the seed's traversal (docs/seed.md#figures-reproduced): close to the
    # straight segments between cell centres.
    assert s["cross_track_mean_m"] <= 0.05 and s["cross_track_max_m"] <= 0.15, s
    assert 0 < s["time_per_cell_mean_s"] <= s["time_per_cell_max_s"] < 15, s
    for figure in ("run.png", "pid.png"):
        png = (out / figure).read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000, figure
    bag = read_bag(out / "run.mcap")
    assert bag.complete, bag.error
    topics = {c.topic for c in bag.channels.values()}
    assert {"bot/odom", "bot/scan", "bot/obstacles", "bot/planner", "bot/cmd_vel"} <= topics
    # Nothing lost at the fastest lockstep rate: one message per topic per tick, as many
    # ticks as the simulator ran (the last tick may be cut by the shutdown).
    counts = {t: s["messages"].get(f"bot/{t}", 0) for t in
              ("odom", "scan", "obstacles", "planner", "cmd_vel")}
    sim_ticks = int(re.search(r"sim: (\d+) ticks", (out / "logs" / "sim.log").read_text())[1])
    # Which ticks (simulated seconds) each topic lacks that another one has: what the check
    # says when it fails.
    stamps = {t: {m.log_time_ns for m in bag.messages if m.topic == f"bot/{t}"} for t in counts}
    every = set().union(*stamps.values())
    missing = {t: sorted(round(x / 1e9, 1) for x in every - got)[:10]
               for t, got in stamps.items() if every - got}
    assert all(sim_ticks - 1 <= n <= sim_ticks + 1 for n in counts.values()), \
        (sim_ticks, counts, missing)
    # The map the robot built through the real sim's noisy LIDAR: no false or missed walls.
    assert wrong_known_edges(out) == 0
    assert_clean_stop(out)
    # supervisord was given a generated configuration: supervisorctl reads it as it is.
    assert (out / "supervisord.conf").exists()


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(320)
def test_dstar_lidar_run_needs_18_moves_and_maps_more_than_it_visits(
        runs: Callable[[str, str], Run]) -> None:
    run = runs("zenoh", "dstar/lidar")
    s = run.summary
    assert s["reached"] is True and s["collisions"] == 0
    assert s["moves"] == 18, s["traversed"]
    assert wrong_known_edges(run.out) == 0
    visited = set(cells(s["traversed"]))
    assert known_edges(run.out) > len({e for c in visited for e in cell_edges(c)})


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(200)
def test_the_memory_recording_replays_into_the_planner_identically(
        runs: Callable[[str, str], Run]) -> None:
    run = runs("memory", "seed/cell")
    n = len(read_run([run.out / "run.mcap"], "bot").plans)
    done = subprocess.run(mazebot_cmd("replay", str(run.out / "run.mcap"), "--into",
                                      "planner", "--no-progress"),
                          capture_output=True, text=True, timeout=150, env=python_env())
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"{n}/{n} plans identical" in done.stdout, done.stdout


# ----- what the pipeline decides, on the memory bus -------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_lidar_run_with_astar_needs_at_most_20_moves(tmp_path: Path) -> None:
    outcome, stack, s = memory_run(tmp_path / "astar", planner="astar", sensing="lidar")
    assert outcome == "reached" and s["collisions"] == 0
    assert s["moves"] <= 20 and cells(s["traversed"])[-1] == (4, 4), s["traversed"]
    assert wrong_known_edges(stack.out) == 0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_diagonal_moves_through_known_cells_cut_the_run_without_touching_a_wall(
        tmp_path: Path) -> None:
    outcome, stack, s = memory_run(tmp_path / "diag", planner="astar", sensing="lidar",
                                diagonal=True)
    assert outcome == "reached" and s["collisions"] == 0, s
    steps = list(zip(cells(s["traversed"]), cells(s["traversed"])[1:], strict=False))
    assert any(abs(a[0] - b[0]) == 1 and abs(a[1] - b[1]) == 1 for a, b in steps), steps
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in steps), steps
    assert s["moves"] < 18 and s["shortest_moves"] <= s["moves"], s
    assert s["planner"] == "astar+diagonal"
    # Measured against the segment driven, a replan mid-move does not read as a cell off.
    assert s["cross_track_max_m"] <= 0.15, s["cross_track_max_m"]


@pytest.mark.timeout(120)
def test_a_maze_without_a_path_ends_with_no_path_and_a_clear_message(tmp_path: Path) -> None:
    maze = tmp_path / "walled.txt"
    maze.write_text("o---o---o---o\n| S     | G |\no---o---o---o\n")
    outcome, stack, s = memory_run(tmp_path / "nopath", maze=str(maze))
    assert outcome == "no_path" and s["outcome"] == "no_path" and s["reached"] is False, s
    # It drove to the wall, sensed it from the next cell and stopped there.
    assert "no path from cell (1, 0)" in s["message"], s["message"]


@pytest.mark.timeout(120)
def test_a_run_past_its_timeout_stops_cleanly_and_fails(tmp_path: Path) -> None:
    cfg = msgspec.structs.replace(load_stack_config(None), timeout_s=0.5)
    stack = StackRun(cfg, tmp_path / "short", quiet=True, bus="memory")
    outcome = stack.execute()
    s = stack.finish(figures=False).as_dict()
    assert outcome == "timeout" and s["outcome"] == "timeout" and s["reached"] is False, s
    assert not [w.service for w in stack.launcher.workers if w.is_alive()], "a service kept running"
    assert read_bag(tmp_path / "short" / "run.mcap").complete, "the recording was finished"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_realtime_run_steps_on_the_wall_clock(tmp_path: Path) -> None:
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o\n| S   G |\no---o---o\n")
    outcome, stack, s = memory_run(tmp_path / "rt", maze=str(maze), mode="realtime",
                                planner="astar")
    assert outcome == "reached", stack.progress.message
    assert cells(s["traversed"]) == [(0, 0), (1, 0)] and s["collisions"] == 0
    # Simulated time cannot run ahead of the wall clock in realtime mode.
    assert 2.0 < s["sim_time_s"] <= s["wall_time_s"] * 1.05, s


def test_run_cli_with_the_memory_bus_reports_the_run(tmp_path: Path) -> None:
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o\n| S   G |\no---o---o\n")
    proc, s = run_cli(tmp_path / "cli", "--bus", "memory", "--maze", str(maze),
                      "--planner", "astar", timeout="60")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "memory bus" in proc.stdout and "reached:" in proc.stdout, proc.stdout
    assert cells(s["traversed"]) == [(0, 0), (1, 0)]
    assert not (tmp_path / "cli" / "logs").exists(), "no supervisord, no process logs"


@pytest.mark.system
def test_a_real_run_records_only_what_the_table_says_each_service_publishes(
        runs: Callable[[str, str], Run]) -> None:
    """Every key the zenoh run recorded has a publisher (or, for latched state, a server)
    in the pipeline table (the router's access control, built from the table, refuses
    anything else), and every service of the tick path published what the table says."""
    from mazebot.common import pipeline as P

    counts = Counter(m.topic for m in read_bag(runs("zenoh", "seed/cell").out / "run.mcap")
                     .messages)
    served = {k for s in P.PIPELINE for k in s.serves}  # latched state the recorder fetched
    for key in counts:
        if key.startswith("bot/foxglove/"):  # the recorder's own channels, not from the bus
            continue
        suffix = key.removeprefix("bot/")
        assert P.publishers_of(suffix) or suffix in served, \
            f"{key} was recorded, but no service publishes or serves it"
    for name, suffix in P.tick_chain():
        assert counts.get(f"bot/{suffix}", 0) > 0, f"{name} published no {suffix}"
    assert counts.get("bot/recorder/ack", 0) > 0
