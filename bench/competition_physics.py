"""The competition task in the full physics stack: the speed run against the robot's limits.

Runs the maze (default the seed maze) with ``--task competition`` on the in-memory pipeline
(the same run, tick for tick, as through Zenoh), once with 4-moves and once with
``--diagonal``, and prints per run: proven, collisions, the speed run's path (moves and
metres), its simulated time and its model time (trapezoidal segments and turns at the
robot's limits: docs/planners.md#the-time-model). Floors: proven, no collision, speed run at
most 1.15x its model time, and with diagonals a shorter path driven in less time.
``mazebot bench planner --physics`` runs it.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common.bus import StopFlag
from mazebot.services.launch.config import load_stack_config
from mazebot.services.launch.monitor import StackRun

#: The speed run may take at most this many times its model time.
SPEED_FLOOR = 1.15


def competition_run(*, planner: str = "dstar", sensing: str = "lidar", diagonal: bool = False,
                    maze: str = "", out: Path | None = None) -> dict[str, Any]:
    """One competition run in this process; its summary (``summary.json``)."""
    cfg = msgspec.structs.replace(load_stack_config(None), task="competition",
                                  planner=planner, sensing=sensing, diagonal=diagonal,
                                  maze=maze, router="auto", timeout_s=300)
    with tempfile.TemporaryDirectory() as tmp:
        stack = StackRun(cfg, out or Path(tmp) / "run", quiet=True, bus="memory")
        try:
            stack.start()
            stack.watch(StopFlag())
        finally:
            stack.stop()
        return stack.finish().as_dict()


def physics_figures(*, planner: str = "dstar", maze: str = "") -> tuple[list[dict[str, Any]],
                                                                        list[str]]:
    """The two runs' figures and the floor failures."""
    rows = []
    for diagonal in (False, True):
        s = competition_run(planner=planner, diagonal=diagonal, maze=maze)
        rows.append({"planner": planner + ("+diagonal" if diagonal else ""),
                     "reached": s["reached"], "proven": s.get("proven", False),
                     "collisions": s["collisions"], "speed_moves": s.get("speed_moves", 0),
                     "optimal_moves": s["optimal_moves"],
                     "speed_path_m": s.get("speed_path_m", 0.0),
                     "speed_turn_rad": s.get("speed_turn_rad", 0.0),
                     "speed_run_s": s.get("speed_run_s", 0.0),
                     "speed_run_model_s": s.get("speed_run_model_s", 0.0),
                     "speed_ratio": s.get("speed_ratio", 0.0),
                     "sim_time_s": s["sim_time_s"], "phases": s.get("phases", {})})
    fails = []
    for r in rows:
        if not (r["reached"] and r["proven"] and r["collisions"] == 0):
            fails.append(f"{r['planner']}: reached {r['reached']}, proven {r['proven']}, "
                         f"{r['collisions']} collisions")
        if not 0 < r["speed_ratio"] <= SPEED_FLOOR:
            fails.append(f"{r['planner']}: speed run {r['speed_ratio']:.3f}x its model time "
                         f"(> {SPEED_FLOOR})")
    four, diag = rows
    if not (diag["speed_path_m"] < four["speed_path_m"]
            and diag["speed_run_s"] < four["speed_run_s"]):
        fails.append(f"diagonal speed run not shorter and faster: {diag['speed_path_m']} m in "
                     f"{diag['speed_run_s']} s vs {four['speed_path_m']} m in "
                     f"{four['speed_run_s']} s")
    return rows, fails


def print_figures(rows: list[dict[str, Any]]) -> None:
    print("\ncompetition in the physics stack (in-memory pipeline), lidar sensing: speed run "
          "vs its model time (docs/planners.md#the-time-model)")
    for r in rows:
        ph = ", ".join(f"{p} {int(v['moves'])}/{v['sim_s']:.1f}s"
                       for p, v in r["phases"].items())
        print(f"  {r['planner']:<16} proven {r['proven']!s:<5} collisions {r['collisions']}  "
              f"speed run {r['speed_moves']} moves (optimal {r['optimal_moves']}), "
              f"{r['speed_path_m']:g} m, {r['speed_turn_rad']:.2f} rad turned: "
              f"{r['speed_run_s']:.1f} s vs model {r['speed_run_model_s']:.1f} s = "
              f"{r['speed_ratio']:.3f}x  [phases moves/sim: {ph}]")
