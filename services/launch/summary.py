"""A run's summary, computed from what was recorded (the MCAP is the source of truth)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mazebot.common import topics as T
from mazebot.common.maze import Maze
from mazebot.common.messages import Cell, Event, Odometry, Plan, WallMap
from mazebot.services.controller.metrics import cross_track, time_per_cell_s
from mazebot.services.planner.explore import shortest_in
from mazebot.services.recorder.reader import iter_decoded


@dataclass
class RunRecord:
    """What a recorded run holds, decoded."""

    plans: list[Plan] = field(default_factory=list)
    odoms: list[Odometry] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    last_map: WallMap | None = None
    complete: bool = True
    counts: dict[str, int] = field(default_factory=dict)
    #: payloads of the summarised topics that did not decode (left out of the summary)
    malformed: int = 0


def recordings(run_dir: Path) -> list[Path]:
    """The run's MCAP files in order: run.mcap, then run.1.mcap, run.2.mcap, ... written by a
    recorder that supervisord restarted."""
    numbered = sorted(run_dir.glob("run.*.mcap"), key=lambda p: int(p.suffixes[0][1:])
                      if p.suffixes[0][1:].isdigit() else 0)
    return [p for p in [run_dir / "run.mcap", *numbered] if p.exists()]


def read_run(paths: list[Path], namespace: str) -> RunRecord:
    """The run's plans, odometry, events and last wall map from its recordings, in order."""
    rec = RunRecord()
    recording = iter_decoded(paths, namespace=namespace,
                             topics=[T.PLANNER, T.ODOM, T.EVENTS, T.OBSTACLES])
    for _, _, msg in recording:
        if isinstance(msg, Plan):
            rec.plans.append(msg)
        elif isinstance(msg, Odometry):
            rec.odoms.append(msg)
        elif isinstance(msg, Event):
            # Only the owner's word counts for a run-ending kind (a collision is the
            # simulator's to report), as in the live run.
            if msg.source == T.EVENT_OWNERS.get(msg.kind, msg.source):
                rec.events.append(msg)
        elif isinstance(msg, WallMap):
            rec.last_map = msg
    rec.complete = recording.complete
    rec.counts = dict(recording.counts)
    rec.malformed = recording.skipped_total
    return rec


def traversal(plans: list[Plan]) -> list[Cell]:
    """Cells whose centres the robot reached, in order (distinct consecutive ``arrived``)."""
    out: list[Cell] = []
    for p in plans:
        c = (int(p.arrived[0]), int(p.arrived[1]))
        if not out or out[-1] != c:
            out.append(c)
    return out


def summarize(rec: RunRecord, maze: Maze, *, planner: str, sensing: str, wall_time_s: float,
              outcome: str, diagonal: bool = False) -> dict[str, Any]:
    traversed = traversal(rec.plans)
    known = maze.unknown_copy()
    if rec.last_map is not None:
        known.update_from_wallmap(rec.last_map)
    # The report's "shortest path found" (BFS in the final map, unknown walls open; with
    # diagonal moves A*), the same helper as `mazebot explore`.
    shortest = shortest_in(known, maze.start, maze.goals, diagonal=diagonal) or []
    optimal = shortest_in(maze, maze.start, maze.goals, diagonal=diagonal) or []
    collisions = sum(1 for e in rec.events if e.kind == "collision")
    goal = next((e for e in rec.events if e.kind == "goal_reached"), None)
    end_ns = goal.stamp_ns if goal else (rec.odoms[-1].stamp_ns if rec.odoms else 0)
    sim_time_s = end_ns / 1e9
    xt = cross_track(rec.odoms, rec.plans)
    per_cell = time_per_cell_s(rec.plans)
    return {
        "reached": goal is not None and collisions == 0,
        "outcome": outcome,
        "traversed": [list(c) for c in traversed],
        "moves": max(len(traversed) - 1, 0),
        "shortest": [list(c) for c in shortest],
        "shortest_moves": max(len(shortest) - 1, 0),
        "optimal_moves": max(len(optimal) - 1, 0),
        "sim_time_s": round(sim_time_s, 3),
        "wall_time_s": round(wall_time_s, 3),
        "realtime_factor": round(sim_time_s / wall_time_s, 2) if wall_time_s > 0 else 0.0,
        "collisions": collisions,
        "cross_track_mean_m": round(xt.mean_m, 4),
        "cross_track_max_m": round(xt.max_m, 4),
        "time_per_cell_mean_s": round(sum(per_cell) / len(per_cell), 2) if per_cell else 0.0,
        "time_per_cell_max_s": round(max(per_cell, default=0.0), 2),
        "planner": planner,
        "sensing": sensing,
        "maze": maze.name,
        "ticks": len(rec.odoms),
        "recording_complete": rec.complete,
        "messages": rec.counts,
    }
