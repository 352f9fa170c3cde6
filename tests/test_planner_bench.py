"""``mazebot bench planner`` on small sizes: the table, the baseline and the floors."""

from __future__ import annotations

import json

import pytest

from mazebot.bench.planner import check_floors, cli, csgraph_bfs, scenario
from mazebot.common.mazegen import generate
from mazebot.services.planner.registry import make_planner


def test_baseline_bfs_is_a_shortest_path_like_the_seed_planner() -> None:
    true = generate(12, 9, seed=4, braid=0.5)
    known = true.unknown_copy()
    for cell, edge in scenario(true, 10):
        if edge is not None:
            grid, j, i = edge
            (known.h if grid == "h" else known.v)[j, i] = 1
        base = csgraph_bfs(known, cell, true.goals)
        seed = make_planner("seed").plan(known, cell, true.goals)
        assert base is not None and seed is not None
        assert len(base) == len(seed) and base[0] == cell and base[-1] in true.goals


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_bench_cli_prints_timings_and_meets_the_16x16_floor(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["--sizes", "16", "--discoveries", "8", "--repeats", "1", "--explore", "2",
                "--competition", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = [r["planner"] for r in out["timings"]]
    assert names == ["csgraph-bfs", "seed", "astar", "dstar", "floodfill"]
    assert all(r["replans"] == 8 for r in out["timings"])
    assert out["floor_failures"] == [] == check_floors(out["timings"])
    assert {(m["planner"], m["sensing"]) for m in out["explore"]} >= {("seed", "cell")}
    comp = {c["planner"]: c for c in out["competition"]}
    assert list(comp) == ["reference", "seed", "astar", "dstar", "floodfill"]
    assert comp["reference"]["strategy"] == "line" and comp["reference"]["gain"] == 0.0
    for c in comp.values():
        # search + prove + return covers at least the way there and back
        assert c["median_ratio"] >= 2.0 and c["not_proven_or_not_optimal"] == []


def test_a_planner_that_raises_is_failed_rows_and_the_bench_goes_on(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """The exploration and competition tables are sweeps: the broken planner's runs are
    failed rows, the other planners' tables are complete, and the bench says what failed."""
    from mazebot.services.planner import registry
    from tests.test_api import _BrokenPlanner

    monkeypatch.setitem(registry.PLANNERS, "broken", _BrokenPlanner)
    code = cli(["--sizes", "16", "--discoveries", "4", "--repeats", "1", "--explore", "2",
                "--competition", "2", "--jobs", "1", "--planners", "dstar", "broken"])
    out, err = capsys.readouterr()
    assert code == 1, (out, err)
    assert "broken       failed: ZeroDivisionError: the broken planner divides by zero" in out
    assert "  dstar      cell  " in out and "  broken     cell   failed: planner broken " \
        "raised ZeroDivisionError" in out, out
    assert "FLOOR FAILED: broken: 2 failed runs: planner broken raised" in err, err
    assert "Traceback" not in out + err
