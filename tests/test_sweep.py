"""Sweeps: the run list, the executors (this process, a process pool, a Dask LocalCluster)
giving the same rows, failed runs as rows, --resume after a kill, the tables."""

from __future__ import annotations

import hashlib
import io
import json
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest

import mazebot
from mazebot.common.errors import ConfigError
from mazebot.sweeps import progress as P
from mazebot.sweeps.results import RESULTS, read_rows
from mazebot.sweeps.spec import SweepSpec, maze_paths, parse_seeds, run_list
from tests.helpers import ROOT, mazebot_cmd, python_env, wait_until

SEED = ROOT / "common" / "mazes" / "seed.txt"


def _grid(out: Path, **kw: object) -> mazebot.SweepResult:
    args: dict[str, object] = dict(generate="8x8", seeds="1-4", braid=0.3,
                                   planners=["dstar", "astar"], tasks=["competition"],
                                   out=out)
    args.update(kw)
    return mazebot.sweep(**args)  # type: ignore[arg-type]


def test_the_run_list_is_the_cross_product_with_stable_keys(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "one.txt").write_bytes(SEED.read_bytes())
    (tmp_path / "a" / "notes.md").write_text("not a maze")
    spec = SweepSpec(mazes=[str(tmp_path / "a"), str(SEED)], generate=(8, 8),
                     seeds=parse_seeds("1-3,7"), braid=0.3, planners=["dstar", "astar"],
                     sensing=["cell", "lidar"], tasks=["reach"], diagonal=[False, True],
                     repeat=2)
    runs = run_list(spec)
    assert len(runs) == (2 + 4) * 2 * 2 * 2 * 2
    keys = [r.key for r in runs]
    assert len(set(keys)) == len(keys), "every run has its own key"
    assert keys == [r.key for r in run_list(spec)], "the same spec gives the same keys"
    sha = hashlib.sha256(SEED.read_bytes()).hexdigest()
    assert keys[0] == f"one@{sha[:12]}/dstar/cell/reach/orth/grid/0"
    assert "gen-8x8-s7-b0.3/astar/lidar/reach/diag/grid/1" in keys
    assert [p.name for p in maze_paths([str(tmp_path / "a" / "*.txt")])] == ["one.txt"]
    assert parse_seeds("1-3,2,9") == [1, 2, 3, 9]


@pytest.mark.parametrize(("kw", "message"), [
    (dict(planners=["dstar", "nope"]), r"--planners: 'nope' not one of seed, astar"),
    (dict(sensing=["sonar"]), r"--sensing: 'sonar' not one of"),
    (dict(seeds="5-1"), r"--seeds: the range '5-1' ends before it starts"),
    (dict(generate="16by16"), r"--generate: '16by16' is not a size"),
    (dict(generate=None, seeds="1-2"), r"--seeds needs --generate"),
    (dict(record="full"), r"the grid level records nothing"),
    (dict(jobs=0), r"--jobs: 0 is not at least 1"),
])
def test_bad_options_are_one_error_naming_the_option_before_any_folder(
        tmp_path: Path, kw: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _grid(tmp_path / "out", **kw)
    assert not (tmp_path / "out").exists()


def test_a_bad_maze_file_is_named_with_its_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("o---o\n| S \n")
    with pytest.raises(mazebot.MazeFormatError, match=r"bad\.txt:\d+:\d+"):
        mazebot.sweep([str(bad)], out=tmp_path / "out")
    out = subprocess.run(mazebot_cmd("sweep", "--mazes", str(tmp_path / "none*.txt")),
                         capture_output=True, text=True, env=python_env(), timeout=60)
    assert out.returncode == 2, out
    assert out.stderr.strip().splitlines() == [
        f"mazebot sweep: error: --mazes: {tmp_path}/none*.txt: no file matches"], out.stderr


def test_one_process_and_a_pool_give_the_same_rows_and_every_table(tmp_path: Path) -> None:
    one = _grid(tmp_path / "one", mazes=[str(SEED)], jobs=1)
    two = _grid(tmp_path / "two", mazes=[str(SEED)], jobs=2)
    assert one.total == two.total == 10 and one.failed == two.failed == 0, (one, two)
    assert [r.comparable() for r in one.rows] == [r.comparable() for r in two.rows]
    assert {r.executor for r in two.rows} == {"local:2"}
    folder = Path(two.folder)
    for name in ("results.jsonl", "results.csv", "summary.json", "summary.md", "moves.png",
                 "sweep.json"):
        assert (folder / name).stat().st_size > 0, name
    seed_row = next(r for r in two.rows if r.maze == "seed")
    assert seed_row.maze_sha256 == hashlib.sha256(SEED.read_bytes()).hexdigest()
    assert seed_row.maze_path == str(SEED) and seed_row.maze_seed is None
    gen = next(r for r in two.rows if r.maze_seed == 3)
    assert (gen.width, gen.height, gen.maze_braid, gen.maze_sha256) == (8, 8, 0.3, "")
    assert gen.planner_dist == "mazebot" and gen.mazebot_version == mazebot.__version__
    assert all(r.proven and r.reached and r.optimal_moves for r in two.rows)
    assert seed_row.explore_ratio == pytest.approx(
        (seed_row.search_moves + seed_row.prove_moves + seed_row.return_moves)  # type: ignore[operator]
        / seed_row.optimal_moves)
    summary = json.loads((folder / "summary.json").read_text())
    assert [(g["planner"], g["runs"], g["proven_pct"]) for g in summary["groups"]] == [
        ("dstar", 5, 100.0), ("astar", 5, 100.0)]
    assert summary["provenance"]["executor"] == "local:2"
    assert summary["provenance"]["mazes"][0]["sha256"] == seed_row.maze_sha256
    assert "runs/s" in (folder / "summary.md").read_text()
    csv_lines = (folder / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 11 and csv_lines[0].startswith("key,status,error,maze,")


@pytest.mark.slow
def test_a_dask_cluster_gives_the_same_rows(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    local = _grid(tmp_path / "local", jobs=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster:
        dask = _grid(tmp_path / "dask", dask=cluster)
    assert dask.executor.startswith("dask:tcp://127.0.0.1:"), dask.executor
    assert [r.comparable() for r in local.rows] == [r.comparable() for r in dask.rows]


_FLAKY = '''
from mazebot.services.planner.astar import AStarPlanner

class FlakyPlanner(AStarPlanner):
    """Raises on the 8x8 mazes whose start cell has an east wall (a property of the maze, so
    the same maze fails on every worker)."""

    name = "flaky"

    def plan(self, known, start, goals):
        if known.width == 8 and known.height == 8 and known.wall((0, 0), "E") == 1:
            raise RuntimeError("flaky planner: east wall at the start")
        return super().plan(known, start, goals)
'''


def _install_flaky(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``flaky``, a planner plugin for this process and the workers it spawns."""
    from mazebot.services.planner import registry

    site = tmp_path / "site"
    info = site / "flaky_planner-0.2.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: flaky-planner\n"
                                   "Version: 0.2\n")
    (info / "entry_points.txt").write_text("[mazebot.planners]\n"
                                           "flaky = flaky_planner:FlakyPlanner\n")
    (site / "flaky_planner.py").write_text(_FLAKY)
    monkeypatch.syspath_prepend(str(site))
    import flaky_planner  # type: ignore[import-not-found]

    monkeypatch.setitem(registry.PLANNERS, "flaky", flaky_planner.FlakyPlanner)


def test_a_planner_that_raises_on_one_maze_is_one_failed_row(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _install_flaky(tmp_path, monkeypatch)
    result = _grid(tmp_path / "out", planners=["flaky"], seeds="1-8", jobs=2)
    failed = [r for r in result.rows if r.status == "failed"]
    ok = [r for r in result.rows if r.status == "ok"]
    assert failed and ok, "the plugin fails on some of the 8 mazes and not on others"
    assert all(r.error == "planner flaky raised RuntimeError: flaky planner: east wall at "
               "the start" for r in failed), failed[0].error
    assert all(r.outcome == "failed" and r.optimal_moves for r in failed)
    assert result.done == result.total == 8, "the sweep went on past the failures"
    assert {(r.planner_dist, r.planner_version) for r in ok} == {("flaky-planner", "0.2")}
    assert "failed_runs" in json.loads((Path(result.folder) / "summary.json").read_text())


def test_fail_fast_stops_at_the_first_failed_run(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    _install_flaky(tmp_path, monkeypatch)
    result = _grid(tmp_path / "ff", planners=["flaky"], seeds="1-8", jobs=1, fail_fast=True)
    assert result.stopped.startswith("--fail-fast: gen-8x8-s"), result.stopped
    assert result.rows[-1].status == "failed" and result.done < result.total


@pytest.mark.slow
def test_killed_sweep_resumes_with_every_run_exactly_once(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    # 16x16 runs (tens of ms each), so the kill after 5 rows finds the sweep running.
    cmd = mazebot_cmd("sweep", "--generate", "16x16", "--seeds", "1-40", "--braid", "0.3",
                      "--planners", "dstar,astar", "--task", "competition", "--jobs", "2",
                      "--out", str(out), "--progress", "quiet")
    proc = subprocess.Popen(cmd, env=python_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    results = out / RESULTS
    _await_rows(proc, results, 5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    wait_until(lambda: not _processes_naming(str(out)), timeout_s=10,
               what="the killed sweep's worker processes to end with it")
    with results.open("ab") as f:  # a row cut short by the kill
        f.write(b'{"key":"gen-16x16-s1-b0.3/dst')
    before, _ = read_rows(results)
    assert 5 <= len(before) < 80, len(before)
    again = subprocess.run([*cmd, "--resume"], env=python_env(), capture_output=True,
                           text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    rows, size = read_rows(results)
    assert size == results.stat().st_size, "no partial line is left"
    keys = [r.key for r in rows]
    assert len(keys) == len(set(keys)) == 80, (len(keys), len(set(keys)))
    assert f"({len(before)} resumed)" in again.stdout, again.stdout
    # Ctrl-C: the rows so far and the tables, exit 130. A sweep far longer than the wait for
    # its first rows (4000 16x16 runs: minutes), so that the signal finds it running.
    big = mazebot_cmd("sweep", "--generate", "16x16", "--seeds", "1-2000", "--braid", "0.3",
                      "--planners", "dstar,astar", "--task", "competition",
                      "--progress", "quiet")
    proc = subprocess.Popen([*big, "--out", str(tmp_path / "int"), "--jobs", "1"],
                            env=python_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _await_rows(proc, tmp_path / "int" / RESULTS, 2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, (proc.returncode, stderr)
    assert "interrupted; --resume finishes it" in stderr
    assert (tmp_path / "int" / "summary.md").exists()


def test_a_signal_whose_interrupt_was_swallowed_still_stops_the_sweep_at_its_next_row(
        tmp_path: Path) -> None:
    # Python runs a signal handler wherever the main thread is, a generator's finalizer
    # included, where its KeyboardInterrupt is printed and dropped: what the handler
    # remembers stops the sweep all the same.
    from mazebot.sweeps import engine

    engine.INTERRUPTED.set()
    try:
        result = mazebot.sweep(generate="4x4", seeds="1-20", planners=["seed"],
                               out=tmp_path / "sw", jobs=1, progress="quiet")
    finally:
        engine.INTERRUPTED.clear()
    assert result.stopped == "interrupted"
    rows, _ = read_rows(tmp_path / "sw" / RESULTS)
    assert len(rows) == 1 == len(result.rows), "it stopped at its first row"


def test_the_sweep_command_starts_afresh_and_gives_the_signal_handlers_back(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A stop flag left by an earlier sweep of the process does not stop the next one, and
    the caller's SIGINT and SIGTERM handlers are theirs again once the command returns."""
    from mazebot.sweeps import engine
    from mazebot.sweeps.cli import cli

    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    engine.INTERRUPTED.set()
    try:
        code = cli(["--generate", "4x4", "--seeds", "1-3", "--planners", "seed", "--jobs", "1",
                    "--out", str(tmp_path / "sw"), "--progress", "quiet", "--no-figure"])
    finally:
        engine.INTERRUPTED.clear()
    assert code == 0, capsys.readouterr().err
    rows, _ = read_rows(tmp_path / "sw" / RESULTS)
    assert len(rows) == 3, "every run, not stopped at the first row"
    assert {sig: signal.getsignal(sig) for sig in before} == before


def _await_rows(proc: subprocess.Popen[Any], results: Path, rows: int) -> None:
    """Wait until the running sweep ``proc`` has written ``rows`` rows to ``results``
    (failing at once if it ends first)."""
    def written() -> bool:
        assert proc.poll() is None, "the sweep ended before it could be stopped"
        return results.exists() and results.read_bytes().count(b"\n") >= rows

    wait_until(written, timeout_s=60, what=f"{rows} rows in {results.name}")


def _processes_naming(text: str) -> list[int]:
    """The pids of the processes whose command line holds ``text``."""
    out = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if text.encode() in (proc / "cmdline").read_bytes():
                    out.append(int(proc.name))
            except OSError:
                continue
    return out


def test_read_rows_drops_a_cut_last_line_and_names_a_bad_one(tmp_path: Path) -> None:
    result = _grid(tmp_path / "sw", seeds="1", planners=["dstar"], jobs=1)
    good = (Path(result.folder) / RESULTS).read_bytes()
    path = tmp_path / "r.jsonl"
    path.write_bytes(good + b'{"key": "x"')
    assert len(read_rows(path)[0]) == 1
    path.write_bytes(b"not json\n" + good)
    with pytest.raises(ConfigError, match=r"r\.jsonl:1: not a sweep row"):
        read_rows(path)
    with pytest.raises(ConfigError, match="holds a sweep's results already: --resume"):
        _grid(tmp_path / "sw", seeds="1", planners=["dstar"], jobs=1)


def test_plain_progress_lines_when_not_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(P, "LINE_EVERY_S", 0.0)
    buf = io.StringIO()
    shown = P.Progress(4, done=1, stream=buf)
    assert shown.mode == "lines"
    shown.update(failed=True)
    shown.update(failed=False)
    shown.close()
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("sweep: 2/4 runs, 1 failed, ") and "ETA" in lines[0], lines
    assert lines[-1].startswith("sweep: 3/4 runs, 1 failed, "), lines


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(180)
def test_a_physics_sweep_keeps_summaries_and_fails_one_row_for_a_broken_planner(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.test_api import _install_broken_plugin

    _install_broken_plugin(tmp_path, monkeypatch)
    result = mazebot.sweep([str(SEED)], planners=["seed", "broken"], sensing=["cell"],
                           level="physics", out=tmp_path / "phys", jobs=1)
    ok, bad = result.rows
    assert (ok.status, ok.outcome, ok.moves, ok.optimal_moves) == ("ok", "reached", 30, 18)
    assert ok.sim_time_s and ok.collisions == 0 and ok.realtime_factor, ok
    assert ok.out.startswith("runs/"), "a run's folder is named within the sweep's"
    summary = Path(result.folder) / ok.out / "summary.json"
    assert summary.is_file() and not (summary.parent / "run.mcap").exists()
    assert mazebot.read_summary(summary).moves == 30
    assert bad.status == "failed" and "ZeroDivisionError: the broken planner divides by " \
        "zero" in bad.error, bad.error
    assert bad.wall_s < 30, "a planner that raises ends its run at once"


def test_sweep_help_lists_the_installed_planners() -> None:
    from mazebot.sweeps.cli import parser

    text = parser().format_help()
    for name in mazebot.planners():
        assert name in text, name
    assert "--dask" in text and "--resume" in text and "--fail-fast" in text


def _dies_on_two_mazes(run, *, executor=""):  # type: ignore[no-untyped-def]
    """run_one, except that the worker dies (as a segfault would) on seeds 5 and 30."""
    import os

    from mazebot.sweeps.runner import run_one

    if run.maze.seed in (5, 30):
        os._exit(1)
    return run_one(run, executor=executor)


def test_a_worker_that_dies_fails_only_its_own_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The runs that shared the dead pool are run again alone; only those whose worker dies
    alone too are failed rows."""
    from mazebot.sweeps import executors as E

    monkeypatch.setattr(E, "start_method", lambda: "fork")  # the patch below reaches it
    monkeypatch.setattr(E, "run_one", _dies_on_two_mazes)
    runs = run_list(SweepSpec(generate=(5, 5), seeds=list(range(1, 41))))
    rows = list(E.ProcessPool(2).rows(runs))
    assert sorted(r.key for r in rows) == sorted(r.key for r in runs), "every run once"
    failed = sorted(r.maze_seed for r in rows if r.status == "failed")
    assert failed == [5, 30], failed


def test_batches_shrink_to_single_runs_as_the_run_list_empties() -> None:
    from mazebot.sweeps.executors import next_batch

    runs = [f"r{i}" for i in range(200)]
    left = runs[::-1]
    batches = []
    while left:
        batches.append(next_batch(left, 2, 4))  # type: ignore[arg-type]
    assert [r for b in batches for r in b] == runs, "every run once, in run-list order"
    sizes = [len(b) for b in batches]
    assert sizes[0] == 4 and sizes == sorted(sizes, reverse=True), sizes
    assert sizes[-8:] == [1] * 8, "the last runs go one at a time"
