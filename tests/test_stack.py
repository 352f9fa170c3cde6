"""The whole stack through the real processes under a real supervisord (issue 8)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
from pathlib import Path

import pytest
from mazebot.common.maze import Maze, edge_index
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import UNKNOWN
from mazebot.services.launch.config import load_stack_config
from mazebot.services.launch.run import StackRun
from mazebot.services.launch.summary import read_run
from mazebot.services.recorder.reader import read_bag

from tests.helpers import mazebot_cmd, python_env, start_process, wait_until

REPORT_TRAVERSAL = [(0, 0), (1, 0), (1, 1), (2, 1), (3, 1), (4, 1), (5, 1), (4, 1), (3, 1),
                    (2, 1), (2, 2), (2, 3), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4), (1, 4),
                    (2, 4), (2, 5), (2, 6), (2, 7), (3, 7), (4, 7), (4, 6), (4, 7), (3, 7),
                    (3, 6), (3, 5), (4, 5), (4, 4)]
REPORT_SHORTEST = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4),
                   (1, 4), (2, 4), (2, 5), (2, 6), (2, 7), (3, 7), (3, 6), (3, 5), (4, 5),
                   (4, 4)]
SUMMARY_KEYS = {"reached", "traversed", "moves", "shortest", "sim_time_s", "wall_time_s",
                "collisions", "planner", "sensing"}


def cells(rows: list[list[int]]) -> list[tuple[int, int]]:
    return [(int(x), int(y)) for x, y in rows]


def assert_clean_stop(out: Path) -> None:
    """Every service stopped cleanly (exit status 0) under supervisord."""
    log = (out / "logs" / "supervisord.log").read_text()
    for name in ("router", "sim", "range_detect", "planner", "controller", "recorder"):
        assert f"stopped: {name} (exit status 0)" in log, log


def run_cli(out: Path, *args: str, timeout: str = "240"
            ) -> tuple[subprocess.CompletedProcess[str], dict]:
    proc = subprocess.run(mazebot_cmd("run", "--out", str(out), "--timeout", timeout, *args),
                          capture_output=True, text=True, env=python_env(),
                          timeout=float(timeout) + 60)
    summary_path = out / "summary.json"
    assert summary_path.exists(), f"no summary.json; stdout:\n{proc.stdout}\n{proc.stderr}"
    return proc, json.loads(summary_path.read_text())


@pytest.mark.system
@pytest.mark.timeout(320)
def test_default_run_reproduces_the_report(tmp_path: Path) -> None:
    out = tmp_path / "seed"
    proc, s = run_cli(out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert SUMMARY_KEYS <= set(s)
    assert (s["planner"], s["sensing"]) == ("seed", "cell")
    assert s["reached"] is True and s["collisions"] == 0
    assert cells(s["traversed"]) == REPORT_TRAVERSAL and s["moves"] == 30
    assert cells(s["shortest"]) == REPORT_SHORTEST and len(s["shortest"]) - 1 == 18
    assert s["sim_time_s"] > 0 and s["wall_time_s"] > 0
    # The controller on the report's traversal (issue 6): close to the straight segments
    # between cell centres.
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
    assert all(sim_ticks - 1 <= n <= sim_ticks + 1 for n in counts.values()), (sim_ticks, counts)
    # The map the robot built through the real sim's noisy LIDAR: no false or missed walls.
    assert wrong_known_edges(out) == 0
    assert_clean_stop(out)


@pytest.mark.system
@pytest.mark.timeout(320)
def test_lidar_run_with_the_best_planner_needs_at_most_20_moves(tmp_path: Path) -> None:
    proc, s = run_cli(tmp_path / "lidar", "--planner", "astar", "--sensing", "lidar")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert s["reached"] is True and s["collisions"] == 0
    assert s["moves"] <= 20, s["traversed"]
    assert cells(s["traversed"])[-1] == (4, 4)
    assert wrong_known_edges(tmp_path / "lidar") == 0
    # LIDAR sensing knows more of the maze than the seed's four walls per visited cell.
    visited = {c for c in cells(s["traversed"])}
    assert known_edges(tmp_path / "lidar") > len({edge for c in visited for edge in
                                                   cell_edges(c)})


@pytest.mark.system
@pytest.mark.timeout(320)
def test_diagonal_moves_through_known_cells_cut_the_run_without_touching_a_wall(
        tmp_path: Path) -> None:
    proc, s = run_cli(tmp_path / "diag", "--planner", "astar", "--sensing", "lidar",
                      "--diagonal")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert s["reached"] is True and s["collisions"] == 0, s
    steps = list(zip(cells(s["traversed"]), cells(s["traversed"])[1:], strict=False))
    assert any(abs(a[0] - b[0]) == 1 and abs(a[1] - b[1]) == 1 for a, b in steps), steps
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in steps), steps
    assert s["moves"] < 18 and s["shortest_moves"] <= s["moves"], s
    assert s["planner"] == "astar+diagonal"


def final_map(out: Path) -> Maze:
    rec = read_run([out / "run.mcap"], "bot")
    assert rec.last_map is not None, "no obstacles recorded"
    known = load_maze().unknown_copy()
    known.update_from_wallmap(rec.last_map)
    return known


def wrong_known_edges(out: Path) -> int:
    truth, known = load_maze(), final_map(out)
    mask_h, mask_v = known.h != UNKNOWN, known.v != UNKNOWN
    return int((known.h[mask_h] != truth.h[mask_h]).sum()
               + (known.v[mask_v] != truth.v[mask_v]).sum())


def known_edges(out: Path) -> int:
    return final_map(out).known_count()


def cell_edges(c: tuple[int, int]) -> list[tuple[str, int, int]]:
    return [edge_index(c, d) for d in "ENWS"]


@pytest.mark.system
@pytest.mark.timeout(200)
def test_a_maze_without_a_path_ends_with_no_path_and_a_clear_message(tmp_path: Path) -> None:
    maze = tmp_path / "walled.txt"
    maze.write_text("o---o---o---o\n| S     | G |\no---o---o---o\n")
    proc, s = run_cli(tmp_path / "nopath", "--maze", str(maze), timeout="120")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert s["outcome"] == "no_path" and s["reached"] is False, s
    assert "goal not reached: no path to the goal" in proc.stderr
    # It drove to the wall, sensed it from the next cell and stopped there.
    assert "no path from cell (1, 0)" in s["message"], s["message"]


@pytest.mark.system
@pytest.mark.timeout(200)
def test_a_run_past_its_timeout_stops_cleanly_and_fails(tmp_path: Path) -> None:
    proc, s = run_cli(tmp_path / "short", timeout="4")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert s["outcome"] == "timeout" and s["reached"] is False, s
    assert "goal not reached: timed out" in proc.stderr


@pytest.mark.system
@pytest.mark.timeout(320)
@pytest.mark.parametrize("victim", ["planner", "range_detect"])
def test_a_service_killed_mid_run_is_restarted_and_the_run_still_reaches_the_goal(
        tmp_path: Path, victim: str) -> None:
    cfg = load_stack_config(None)
    import msgspec

    cfg = msgspec.structs.replace(cfg, router="auto", timeout_s=240)
    out = tmp_path / "kill"
    stack = StackRun(cfg, out, quiet=True)
    try:
        stack.start()
        assert stack.watch(until_arrived=8) == "", "robot did not reach 8 cell centres"
        assert stack.supervisor is not None
        stack.supervisor.wait_running([victim], timeout_s=10)  # past startsecs
        before = stack.supervisor.process(victim)
        assert before["statename"] == "RUNNING"
        os.kill(before["pid"], signal.SIGKILL)
        outcome = stack.watch()
        after = stack.supervisor.process(victim)
    finally:
        stack.stop()
    s = stack.finish()
    assert outcome == "reached", stack.progress.message
    assert after["pid"] != before["pid"], f"supervisord did not restart {victim}"
    assert s["collisions"] == 0
    assert cells(s["traversed"]) == REPORT_TRAVERSAL, f"the restarted {victim} lost its place"
    sup_log = (out / "logs" / "supervisord.log").read_text()
    assert f"exited: {victim} (terminated by SIGKILL; not expected)" in sup_log, sup_log
    guard_log = (out / "logs" / "crashguard.log").read_text()
    assert f"{victim} exited unexpectedly" in guard_log and "restarting in 1 s (1/5)" in \
        guard_log and f"started {victim} again" in guard_log, guard_log
    victim_log = (out / "logs" / f"{victim}.log").read_text()
    assert victim_log.count(f"{victim} ready") == 2, victim_log
    assert "picked up the latched wall map" in victim_log, victim_log
    assert wrong_known_edges(out) == 0


@pytest.mark.system
@pytest.mark.timeout(200)
def test_realtime_run_steps_on_the_wall_clock(tmp_path: Path) -> None:
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o---o\n| S       G |\no---o---o---o\n")
    proc, s = run_cli(tmp_path / "rt", "--maze", str(maze), "--mode", "realtime",
                      "--planner", "astar", timeout="120")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert cells(s["traversed"]) == [(0, 0), (1, 0), (2, 0)] and s["collisions"] == 0
    # Simulated time cannot run ahead of the wall clock in realtime mode (startup included).
    assert 5.0 < s["sim_time_s"] <= s["wall_time_s"] * 1.05, s


@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_killed_run_leaves_no_process_behind_and_its_recording_finished(
        tmp_path: Path) -> None:
    out = tmp_path / "killed"
    run = start_process("run", mazebot_cmd("run", "--out", str(out)), log_dir=tmp_path)
    run.wait_for_line("t_sim=", timeout_s=60)
    pid = int((out / "supervisord.pid").read_text())
    run.popen.kill()
    run.popen.wait(timeout=10)

    def gone() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return False

    wait_until(gone, timeout_s=60, what=f"supervisord (pid {pid}) to stop with its parent")
    bag = read_bag(out / "run.mcap")
    assert bag.complete, bag.error
    assert_clean_stop(out)


@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_killed_simulator_fails_the_run_naming_it(tmp_path: Path) -> None:
    """The simulator is never restarted (its world and clock would start again at tick 0):
    the run ends as failed, naming it, instead of waiting for its timeout."""
    import msgspec

    cfg = msgspec.structs.replace(load_stack_config(None), router="auto", timeout_s=90)
    out = tmp_path / "simkill"
    stack = StackRun(cfg, out, quiet=True)
    try:
        stack.start()
        assert stack.watch(until_arrived=3) == "", "robot did not reach 3 cell centres"
        assert stack.supervisor is not None
        # Past supervisord's startsecs: a crash while starting is retried by supervisord's
        # own back-off, which is not what this test is about.
        stack.supervisor.wait_running(["sim"], timeout_s=10)
        os.kill(stack.supervisor.process("sim")["pid"], signal.SIGKILL)
        outcome = stack.watch()
    finally:
        stack.stop()
    assert outcome == "failed", stack.progress.message
    assert stack.progress.message.startswith("sim exited and was not restarted"), \
        stack.progress.message
    guard_log = (out / "logs" / "crashguard.log").read_text()
    assert "sim exited unexpectedly" in guard_log and "not restarted by design" in guard_log
    s = stack.finish()
    assert s["reached"] is False and s["outcome"] == "failed"


def test_run_refuses_a_folder_holding_an_earlier_run(tmp_path: Path) -> None:
    (tmp_path / "run.mcap").write_bytes(b"old")
    proc = subprocess.run(mazebot_cmd("run", "--out", str(tmp_path)), capture_output=True,
                          text=True, env=python_env(), timeout=60)
    assert proc.returncode == 2
    assert f"--out {tmp_path}: holds an earlier run (run.mcap)" in proc.stderr
