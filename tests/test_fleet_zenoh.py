"""A fleet through Zenoh: every robot's range detection, controller and planner a process of
its own under supervisord, with its own identity, through the run's authenticated router;
one robot's planner killed (SIGKILL) mid-run."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import msgspec
import pytest

import mazebot
from mazebot.common.cli import main
from mazebot.services.launch.fleetrun import run_fleet
from mazebot.services.launch.supervise import Supervisor
from tests.helpers import wait_until


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(180)
def test_a_fleet_of_processes_finishes_when_one_planner_is_killed(tmp_path: Path) -> None:
    maze = mazebot.generate_maze(4, 4, seed=3, braid=0.3)
    r = run_fleet(maze, robots=3, task="map", sensing="lidar", bus="zenoh", out=tmp_path,
                  kill={"bot2": 4.0}, lost_after_s=10.0, absent_s=2.0, timeout_s=150)
    assert r.done, r.status
    assert r.lost == ["bot2"] and [p.lost for p in r.per_robot] == [False, True, False]
    assert r.robot_contacts == 0 and r.collisions == 0, r.per_robot
    assert r.fleet.known_edges > 0
    assert msgspec.json.decode((tmp_path / "summary.json").read_bytes(),
                               type=mazebot.FleetRunResult) == r
    # Each robot's services joined as themselves.
    for robot in ("bot1", "bot2", "bot3"):
        for svc in ("range_detect", "planner", "controller"):
            assert (tmp_path / "secrets" / f"{robot}-{svc}.cred").exists()
    # One recording with every robot, the killed planner's robot included: its world and
    # sensing went on without its plans.
    keys = Counter(m.key.split("/")[0] + "/" + m.key.split("/")[1]
                   for m in mazebot.read_recording(tmp_path / "run.mcap"))
    for robot in ("bot1", "bot2", "bot3"):
        assert keys[f"{robot}/odom"] >= r.sim_time_s * 10 - 1, keys
        assert keys[f"{robot}/obstacles"] >= r.sim_time_s * 10 - 2, keys
    assert keys["bot1/planner"] >= r.sim_time_s * 10 - 2
    assert keys["bot2/planner"] < keys["bot1/planner"] / 2, "bot2's planner was killed"
    assert "killed" not in (tmp_path / "logs" / "sim.log").read_text()


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(180)
def test_up_runs_a_fleet_ends_it_with_its_run_and_status_says_how_it_went(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    maze = tmp_path / "maze.txt"
    maze.write_text("o---o---o---o\n|         G |\no   o---o   o\n| S         |\n"
                    "o---o---o---o\n")
    run_dir = tmp_path / "fleet"
    assert main(["up", "--robots", "2", "--task", "map", "--maze", str(maze),
                 "--run-dir", str(run_dir)]) == 0, capsys.readouterr().err
    sup = Supervisor(run_dir)
    try:
        def ended() -> bool:
            return all(p["statename"] not in ("RUNNING", "STARTING") for p in sup.processes())

        wait_until(ended, timeout_s=150, what="the fleet's programs to stop at the run's end")
        r = msgspec.json.decode((run_dir / "summary.json").read_bytes(),
                                type=mazebot.FleetRunResult)
        assert r.done and r.robot_contacts == 0 and r.collisions == 0, r
        states = {p["name"]: (p["statename"], p["exitstatus"]) for p in sup.processes()}
        assert states["monitor"] == ("EXITED", 0), states
        capsys.readouterr()
        assert main(["status", "--run-dir", str(run_dir)]) == 0
        out = capsys.readouterr().out
        assert "run (fleet of 2): map done in" in out and "0 robot contacts" in out, out
    finally:
        assert main(["down", "--run-dir", str(run_dir)]) == 0
