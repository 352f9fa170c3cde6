"""The public Python API (docs/api.md): what `import mazebot` gives, that it agrees with the
CLI, and that its examples print what the page says they print."""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import msgspec
import pytest

import mazebot
from tests.helpers import ROOT, mazebot_cmd, python_env


def test_every_public_name_resolves_and_unknown_ones_raise() -> None:
    for name in mazebot.__all__:
        assert getattr(mazebot, name) is not None, name
    assert mazebot.__version__ == "0.1.0"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = mazebot.nope  # type: ignore[attr-defined]


def test_load_maze_takes_a_name_a_path_a_text_or_a_maze(tmp_path: Path) -> None:
    seed = mazebot.load_maze("seed")
    assert (seed.width, seed.height, seed.name) == (6, 8, "seed")
    assert mazebot.load_maze(seed) is seed
    assert mazebot.load_maze(Path(seed.source)).name == "seed"
    text = "o---o---o\n| S   G |\no---o---o\n"
    assert mazebot.load_maze(text).width == 2
    with pytest.raises(mazebot.MazeFormatError, match=r"nothere\.txt:0:0: no such maze file"):
        mazebot.load_maze(str(tmp_path / "nothere.txt"))
    with pytest.raises(mazebot.MazeFormatError, match=r"<text>:\d+:\d+"):
        mazebot.load_maze("o---o\n| S \n")
    with pytest.raises(mazebot.ConfigError, match="braid must be in"):
        mazebot.generate_maze(4, 4, seed=1, braid=2.0)


def test_explore_agrees_with_the_cli_json_field_for_field() -> None:
    api = mazebot.explore("seed", planner="astar", sensing="lidar", task="competition")
    out = subprocess.run(mazebot_cmd("explore", "--planner", "astar", "--sensing", "lidar",
                                     "--task", "competition", "--json"),
                         capture_output=True, text=True, env=python_env(), timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == json.loads(msgspec.json.encode(api)), \
        "mazebot explore --json differs from mazebot.explore()"
    assert api.proven and api.speed_moves == api.optimal_moves == 18


def test_a_summary_run_writes_its_result_as_summary_json_and_no_recording(
        tmp_path: Path) -> None:
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o---o\n| S       G |\no---o---o---o\n")
    r = mazebot.run(maze, planner="astar", bus="memory", record="summary",
                    out=tmp_path / "run")
    assert r.reached and r.moves == 2 and r.traversed == [(0, 0), (1, 0), (2, 0)], r
    assert (r.maze, r.maze_path, r.record, r.bus) == ("corridor", str(maze), "summary",
                                                      "memory")
    assert mazebot.read_summary(tmp_path / "run") == r
    assert not list((tmp_path / "run").glob("*.mcap")), "record='summary' recorded"
    assert (tmp_path / "run" / "run.png").is_file()


def test_a_generated_maze_runs_from_its_own_copy(tmp_path: Path) -> None:
    maze = mazebot.generate_maze(3, 3, seed=2)
    r = mazebot.run(maze, bus="memory", record="summary", out=tmp_path / "run",
                    figures=False)
    assert r.maze == maze.name and Path(r.maze_path).parent == tmp_path / "run"
    assert mazebot.load_maze(r.maze_path).name == maze.name
    assert r.reached, r.message


def test_bad_arguments_name_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(mazebot.ConfigError, match="planner: unknown planner 'nope'"):
        mazebot.run("seed", planner="nope", record="none")
    with pytest.raises(mazebot.ConfigError, match="record: 'all' is not one of"):
        mazebot.run("seed", record="all", out=tmp_path / "x")  # type: ignore[arg-type]
    with pytest.raises(mazebot.ConfigError, match="sensing: unknown mode 'sonar'"):
        mazebot.explore("seed", sensing="sonar")  # type: ignore[arg-type]


@pytest.mark.slow
def test_the_python_example_of_the_readme_and_docs_api_prints_what_it_says(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The example both pages show (the same text), run as it is: the physics run on the
    in-memory bus, nothing recorded, so nothing is written in the working folder."""
    blocks = [(ROOT / page).read_text().split("```python\n", 1)[1].split("```", 1)[0]
              for page in ("README.md", "docs/api.md")]
    assert blocks[0] == blocks[1], "README.md and docs/api.md show different examples"
    expected = re.findall(r"print\(.*\)\s+# (.+)", blocks[0])
    monkeypatch.chdir(tmp_path)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(blocks[0], "README.md", "exec"), {})
    lines = printed.getvalue().splitlines()
    assert lines[:1] == expected, lines
    assert len(lines) == 4 and all(ln.startswith("gen-8x8-s") for ln in lines[1:]), lines
    assert list(tmp_path.iterdir()) == [], "record='none' wrote files"


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_service_that_dies_for_good_raises_run_failed_naming_it(tmp_path: Path) -> None:
    """The planner's config is refused, it exits and is not restarted (limit 0): the run
    raises RunFailed naming it, with its log and what the run did until then."""
    from mazebot.services.launch.config import load_stack_config

    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "planner.toml").write_text("no_such_option = 1\n")
    cfg = msgspec.structs.replace(load_stack_config(None), restart_limit=0, restart_delay_s=0)
    with pytest.raises(mazebot.RunFailed) as caught:
        mazebot.run("seed", bus="zenoh", record="none", config=cfg, config_dir=conf,
                    timeout_s=90)
    e = caught.value
    assert e.service == "planner" and e.log.endswith("logs/planner.log"), (e, e.log)
    assert "no_such_option" in e.reason and "planner exited" in str(e), e.reason
    assert e.result is not None and not e.result.reached and e.result.outcome == "failed"
    log = Path(e.log)
    assert "no_such_option" in log.read_text(), "the log named is kept, with the error"
    shutil.rmtree(log.parents[2], ignore_errors=True)  # the run's scratch folder


class _BrokenPlanner(mazebot.Planner):
    """A planner plugin with a bug: every plan raises."""

    name = "broken"

    def plan(self, known, start, goals):  # type: ignore[no-untyped-def]
        raise ZeroDivisionError("the broken planner divides by zero")


def _install_broken_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``broken`` installed as a planner plugin: a distribution on PYTHONPATH for the
    service processes, and in this process's registry (read once, at its first import)."""
    from mazebot.services.planner import registry

    site = tmp_path / "site"
    (site / "broken_planner-0.1.dist-info").mkdir(parents=True)
    (site / "broken_planner-0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: broken-planner\nVersion: 0.1\n")
    (site / "broken_planner-0.1.dist-info" / "entry_points.txt").write_text(
        "[mazebot.planners]\nbroken = broken_planner:BrokenPlanner\n")
    (site / "broken_planner.py").write_text(
        "from mazebot.services.planner.base import Planner\n\n"
        "class BrokenPlanner(Planner):\n    name = 'broken'\n\n"
        "    def plan(self, known, start, goals):\n"
        "        raise ZeroDivisionError('the broken planner divides by zero')\n")
    monkeypatch.setenv("PYTHONPATH", str(site))
    monkeypatch.setitem(registry.PLANNERS, "broken", _BrokenPlanner)


@pytest.mark.system
@pytest.mark.timeout(120)
@pytest.mark.parametrize("bus", ["memory", pytest.param("zenoh", marks=pytest.mark.slow)])
def test_a_planner_that_raises_every_time_ends_the_run_at_once_naming_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, bus: str) -> None:
    """Not retried until the timeout: the second identical failure ends the run (the
    timeout here is far beyond that; a run that retried would end as "timeout")."""
    _install_broken_plugin(tmp_path, monkeypatch)
    with pytest.raises(mazebot.RunFailed) as caught:
        mazebot.run("seed", planner="broken", bus=bus, record="none", timeout_s=60)  # type: ignore[arg-type]
    e = caught.value
    assert e.service == "planner", e
    assert "ZeroDivisionError: the broken planner divides by zero" in e.reason, e.reason
    assert "failed twice on the same error" in str(e)
    assert e.result is not None and e.result.outcome == "failed", e.result
    if bus == "zenoh":
        log = Path(e.log)
        assert "Traceback" in log.read_text(), "the log named holds the traceback"
        shutil.rmtree(log.parents[2], ignore_errors=True)
    else:
        assert e.log == ""


def test_a_planner_that_raises_on_the_grid_is_named_in_one_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(mazebot.PlannerFailed,
                       match="planner broken raised ZeroDivisionError: the broken planner"):
        mazebot.explore("seed", planner=_BrokenPlanner())
    _install_broken_plugin(tmp_path, monkeypatch)
    out = subprocess.run(mazebot_cmd("explore", "--planner", "broken"), capture_output=True,
                         text=True, env=python_env(), timeout=120)
    assert out.returncode == 1, out
    assert out.stderr.strip().splitlines() == [
        "mazebot explore: planner broken raised ZeroDivisionError: the broken planner "
        "divides by zero"], out.stderr


def test_load_maze_names_a_symlink_loop_as_one(tmp_path: Path) -> None:
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(mazebot.MazeFormatError, match=r"a\.txt:0:0: cannot read maze file: "
                                                      r".*\(a symlink loop\)"):
        mazebot.load_maze(str(a))
