"""The stack as real processes under a real supervisord, through a real router: what only
processes can show (a service killed and restarted, a killed run, a killed simulator).
The runs themselves are compared with the in-memory pipeline in ``test_pipeline.py``."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import msgspec
import pytest

from mazebot.common.recording import read_bag
from mazebot.services.launch.config import load_stack_config
from mazebot.services.launch.monitor import StackRun, gaps_line
from mazebot.services.launch.result import read_summary
from mazebot.services.launch.supervise import Supervisor
from tests.helpers import mazebot_cmd, python_env, start_process, wait_until
from tests.stackcheck import assert_clean_stop, cells, corridor, finish_along_the_corridor

SERPENTINE = """\
o---o---o---o
|         G |
o   o---o---o
|           |
o---o---o   o
| S         |
o---o---o---o
"""


def wait_restarted(sup: Supervisor, killed: dict[str, int]) -> dict[str, int]:
    """Wait until every killed program runs again under a new pid; the new pids.
    supervisord notices a death on its next loop and the crash guard waits its delay, so
    right after the kill the old pid may still be listed."""
    def restarted() -> bool:
        infos = {name: sup.process(name) for name in killed}
        return all(i["pid"] not in (0, killed[n]) and i["statename"] == "RUNNING"
                   for n, i in infos.items())

    wait_until(restarted, timeout_s=30, interval_s=0.1,
               what=f"the crash guard to restart {', '.join(sorted(killed))}")
    return {name: sup.process(name)["pid"] for name in killed}


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(320)
def test_services_killed_mid_run_are_restarted_and_the_run_still_reaches_the_goal(
        tmp_path: Path) -> None:
    """The planner is killed after 3 cells, range detection after 6: each is restarted by
    the crash guard, picks up the latched wall map from the other, and the robot goes on
    exactly as an uninterrupted run of the same maze (the in-memory pipeline's)."""
    maze = tmp_path / "serpentine.txt"
    maze.write_text(SERPENTINE)
    cfg = msgspec.structs.replace(load_stack_config(None), router="auto", timeout_s=240,
                                  maze=str(maze))
    reference = StackRun(cfg, tmp_path / "reference", quiet=True, bus="memory")
    assert reference.execute() == "reached", reference.progress.message
    expected = cells(reference.finish(figures=False).as_dict()["traversed"])
    assert len(expected) > 7, expected
    out = tmp_path / "kill"
    stack = StackRun(cfg, out, quiet=True)
    pids = {}
    try:
        stack.start()
        for victim, cells_reached in (("planner", 3), ("range_detect", 6)):
            assert stack.watch(until_arrived=cells_reached) == "", \
                f"robot did not reach {cells_reached} cell centres"
            assert stack.supervisor is not None
            stack.supervisor.wait_running([victim], timeout_s=10)  # past startsecs
            before = stack.supervisor.process(victim)
            assert before["statename"] == "RUNNING"
            os.kill(before["pid"], signal.SIGKILL)
            pids[victim] = before["pid"]
        after = wait_restarted(stack.supervisor, pids)
        outcome = stack.watch()
    finally:
        stack.stop()
    s = stack.finish(figures=False).as_dict()
    assert outcome == "reached", stack.progress.message
    assert s["collisions"] == 0
    assert cells(s["traversed"]) == expected, "a restarted service lost its place"
    assert s["restarts"] == {"planner": 1, "range_detect": 1}, s["restarts"]
    sup_log = (out / "logs" / "supervisord.log").read_text()
    guard_log = (out / "logs" / "crashguard.log").read_text()
    for victim, pid in pids.items():
        assert after[victim] != pid, f"supervisord did not restart {victim}"
        assert f"exited: {victim} (terminated by SIGKILL; not expected)" in sup_log, sup_log
        assert f"{victim} exited unexpectedly" in guard_log and \
            f"started {victim} again" in guard_log, guard_log
        victim_log = (out / "logs" / f"{victim}.log").read_text()
        assert victim_log.count(f"{victim} ready") == 2, victim_log
        assert "picked up the latched wall map" in victim_log, victim_log
    assert "restarting in 1 s (1/5)" in guard_log, guard_log


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_killed_simulator_fails_the_run_naming_it(tmp_path: Path) -> None:
    """The simulator is never restarted (its world and clock would start again at tick 0):
    the run ends as failed at once, naming it, instead of waiting for its timeout."""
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
        guard = out / "logs" / "crashguard.log"
        wait_until(lambda: "not restarted by design" in guard.read_text(), timeout_s=10,
                   what="the crash guard to log that the simulator is not restarted")
    finally:
        stack.stop()
    assert outcome == "failed", stack.progress.message
    assert stack.progress.message.startswith("sim exited and was not restarted"), \
        stack.progress.message
    assert "sim exited unexpectedly" in guard.read_text()
    s = stack.finish(figures=False).as_dict()
    assert s["reached"] is False and s["outcome"] == "failed"


def test_run_refuses_a_folder_holding_an_earlier_run(tmp_path: Path) -> None:
    (tmp_path / "run.mcap").write_bytes(b"old")
    proc = subprocess.run(mazebot_cmd("run", "--out", str(tmp_path)), capture_output=True,
                          text=True, env=python_env(), timeout=60)
    assert proc.returncode == 2
    assert f"--out {tmp_path}: holds an earlier run (run.mcap)" in proc.stderr


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(200)
def test_a_killed_recorder_loses_at_most_a_second_and_the_run_says_so(tmp_path: Path) -> None:
    """The simulator runs at most 1 s of simulated time ahead of what the recorder has
    written: a recorder killed mid-run and restarted leaves a gap of at most that, and the
    run reports it."""
    cfg = msgspec.structs.replace(load_stack_config(None), router="auto", timeout_s=120,
                                  maze=str(corridor(tmp_path)), planner="astar")
    out = tmp_path / "reckill"
    stack = StackRun(cfg, out, quiet=True)
    try:
        stack.start()
        assert stack.watch(until_arrived=2) == "", "robot did not reach its second cell"
        assert stack.supervisor is not None
        stack.supervisor.wait_running(["recorder"], timeout_s=10)  # past startsecs
        pid = stack.supervisor.process("recorder")["pid"]
        # Off the tick's path, the recorder runs niced; the simulator as started.
        own = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, pid) == min(own + 10, 19)
        assert os.getpriority(os.PRIO_PROCESS, stack.supervisor.process("sim")["pid"]) == own
        os.kill(pid, signal.SIGKILL)
        wait_restarted(stack.supervisor, {"recorder": pid})
        outcome = stack.watch()
    finally:
        stack.stop()
    s = finish_along_the_corridor(stack, outcome)
    assert (out / "run.1.mcap").exists(), "the restarted recorder writes run.1.mcap"
    lost = sum(b - a for a, b in s["recording_gaps"])
    assert lost <= 1.0 + 0.1, s["recording_gaps"]
    if s["recording_gaps"]:
        assert "its recorder was restarted" in gaps_line(read_summary(out))


@pytest.mark.system
@pytest.mark.timeout(60)
def test_a_recording_that_cannot_be_written_is_one_clear_error(tmp_path: Path) -> None:
    """/dev/full: every write fails with ENOSPC, as on a full disk."""
    proc = subprocess.run(mazebot_cmd("recorder", "--out", "/dev/full", "--overwrite",
                                      "--connect", "tcp/127.0.0.1:9"),
                          capture_output=True, text=True, env=python_env(), timeout=30)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines[-1].startswith("mazebot recorder: error: /dev/full: cannot write the "
                                "recording: No space left on device"), proc.stderr
    assert "Traceback" not in proc.stderr
