"""``mazebot up`` runs a job and finishes it: the run's flags, then, once the run has ended,
its programs stopped in order, the recording complete, the outcome in ``mazebot status``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mazebot.common.cli import main
from mazebot.common.recording import read_bag
from mazebot.services.launch.supervise import Supervisor
from tests.helpers import free_port, wait_until


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(180)
def test_up_runs_the_job_stops_at_its_end_and_status_says_how_it_went(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "corridor.txt").write_text("o---o---o---o\n| S       G |\no---o---o---o\n")
    (tmp_path / "stack.toml").write_text(f'router = "tcp/127.0.0.1:{free_port()}"\n')
    assert main(["up", "--config", "stack.toml", "--maze", "corridor.txt", "--planner",
                 "astar"]) == 0, capsys.readouterr().err
    run_dir = tmp_path / "runs" / "stack"
    sup = Supervisor(run_dir)
    try:
        def ended() -> bool:
            return all(p["statename"] not in ("RUNNING", "STARTING") for p in sup.processes())

        wait_until(ended, timeout_s=120, what="the stack's programs to stop at the run's end")
        summary = json.loads((run_dir / "summary.json").read_text())
        # The monitor's last progress file (status reads it while the run goes on).
        progress = json.loads((run_dir / "progress.json").read_text())
        assert progress["moves"] == 2 and progress["sim_time_s"] > 0, progress
        assert summary["reached"] and summary["moves"] == 2 and summary["planner"] == "astar"
        assert summary["bus"] == "zenoh" and summary["messages"]["bot/odom"] > 10, summary
        bag = read_bag(run_dir / "run.mcap")
        assert bag.complete, "the recorder finished its file"
        states = {p["name"]: (p["statename"], p["exitstatus"]) for p in sup.processes()}
        assert states["monitor"] == ("EXITED", 0), states
        assert all(st == "STOPPED" for n, (st, _) in states.items() if n != "monitor"), states
        capsys.readouterr()
        assert main(["status"]) == 0
        out = capsys.readouterr().out
        assert "run: reached: 2 moves" in out and "recording: run.mcap" in out, out
    finally:
        capsys.readouterr()
        assert main(["down"]) == 0, capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(120)
def test_under_up_a_planner_that_raises_ends_the_run_and_status_names_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Not restarted forever by the supervisor: the monitor program ends the run at the
    second identical failure, stops the programs, and status says which and why."""
    from tests.test_api import _install_broken_plugin

    _install_broken_plugin(tmp_path, monkeypatch)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "stack.toml").write_text(f'router = "tcp/127.0.0.1:{free_port()}"\n')
    assert main(["up", "--config", "stack.toml", "--planner", "broken"]) == 0, \
        capsys.readouterr().err
    sup = Supervisor(tmp_path / "runs" / "stack")
    try:
        def ended() -> bool:
            return all(p["statename"] not in ("RUNNING", "STARTING") for p in sup.processes())

        wait_until(ended, timeout_s=60, what="the stack's programs to stop after the failure")
        capsys.readouterr()
        main(["status"])
        out = capsys.readouterr().out
        assert "run: failed: " in out and "planner failed twice on the same error" in out \
            and "ZeroDivisionError: the broken planner divides by zero" in out, out
        assert "logs/planner.log" in out, out
    finally:
        capsys.readouterr()
        assert main(["down"]) == 0, capsys.readouterr().err
