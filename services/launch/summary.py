"""A run's summary, computed from what was recorded (the MCAP is the source of truth)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mazebot.common import topics as T
from mazebot.common.maze import Maze
from mazebot.common.messages import Cell, Event, Odometry, Plan, WallMap
from mazebot.common.recording import iter_decoded
from mazebot.common.timemodel import ModelLimits, fastest, path_s
from mazebot.services.controller.metrics import cross_track, time_per_cell_s
from mazebot.services.planner.competition import PHASES, prove_state, segments
from mazebot.services.planner.explore import shortest_in
from mazebot.services.planner.timeproof import prove_time_state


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


#: The robot's limits the speed run is measured against (TurtleBot3 Burger).
#: The speed run's limits: the shipped controller.toml's (a test keeps them equal).
LIMITS = ModelLimits()


def speed_path_m(maze: Maze, path: list[Cell]) -> tuple[float, float]:
    """``(length m, total turn rad)`` of a path: the turning counts each corner's turn."""
    corners = segments(path)
    length = sum(math.dist(a, b) for a, b in zip(path, path[1:], strict=False)) * \
        maze.cell_size_m
    turn, heading = 0.0, None
    for a, b in zip(corners, corners[1:], strict=False):
        h = math.atan2(b[1] - a[1], b[0] - a[0])
        if heading is not None:
            turn += abs((h - heading + math.pi) % (2 * math.pi) - math.pi)
        heading = h
    return length, turn


def competition(rec: RunRecord, maze: Maze, known: Maze, goal: Event | None, *,
                diagonal: bool = False, objective: str = "cells") -> dict[str, Any]:
    """The competition task's figures from a recording: phases (moves and simulated time,
    from the plans' ``phase`` and the ``phase`` events), the speed run's path and time."""
    starts: dict[str, int] = {"search": 0}
    for e in rec.events:
        if e.kind == "phase" and e.source == "planner":
            name = e.message.split()[1] if e.message.startswith("phase ") else ""
            if name in PHASES and name not in starts:
                starts[name] = e.stamp_ns
    end_ns = goal.stamp_ns if goal else (rec.odoms[-1].stamp_ns if rec.odoms else 0)
    moves = {p: 0 for p in PHASES}
    driven: dict[str, list[Cell]] = {p: [] for p in PHASES}
    last_cell: Cell | None = None
    driving = "search"
    speed: list[Cell] = []
    for plan in sorted(rec.plans, key=lambda p: p.stamp_ns):
        cell = (int(plan.arrived[0]), int(plan.arrived[1]))
        if last_cell is not None and cell != last_cell and driving in moves:
            moves[driving] += 1  # the move belongs to the phase it was driven in
            if not driven[driving]:
                driven[driving].append(last_cell)
            driven[driving].append(cell)
        last_cell = cell
        driving = plan.phase or driving
        if plan.phase == "speed_run" and not speed:
            speed = [(int(c[0]), int(c[1])) for c in plan.path]
    phases: dict[str, dict[str, float]] = {}
    for i, p in enumerate(PHASES):
        model = round(path_s(driven[p], LIMITS), 3)
        if p not in starts:
            phases[p] = {"moves": moves[p], "sim_s": 0.0, "model_s": model}
            continue
        nxt = next((starts[q] for q in PHASES[i + 1:] if q in starts), end_ns)
        phases[p] = {"moves": moves[p], "sim_s": round((nxt - starts[p]) / 1e9, 3),
                     "model_s": model}
    out: dict[str, Any] = {
        "proven": (prove_time_state(known, maze.start, maze.goals, diagonal=diagonal).proven
                   if objective == "time" else prove_state(known, maze.start, maze.goals).proven),
        "speed_path": [list(c) for c in speed],
        "speed_moves": max(len(speed) - 1, 0),
        "speed_run_s": phases["speed_run"]["sim_s"] if goal is not None and speed else 0.0,
        "phases": phases,
        "objective": objective,
        "search_model_s": round(sum(phases[p]["model_s"] for p in PHASES[:3]), 3),
        "optimal_model_s": round(fastest(maze, maze.start, maze.goals, LIMITS,
                                         diagonal=diagonal).time_s, 3),
    }
    if speed and "speed_run" in starts:
        odom = min(rec.odoms, key=lambda o: abs(o.stamp_ns - starts["speed_run"]),
                   default=None)
        # The path's model time counts no first turn, as optimal_model_s; what the robot
        # drove started with one, from its heading then: the ratio takes that one in.
        model = path_s(speed, LIMITS)
        driven_model = path_s(speed, LIMITS, yaw0_rad=odom.yaw_rad if odom else 0.0)
        length, turn = speed_path_m(maze, speed)
        out.update(speed_path_m=round(length, 3), speed_turn_rad=round(turn, 3),
                   speed_run_model_s=round(model, 3),
                   speed_ratio=(round(out["speed_run_s"] / driven_model, 3)
                                if driven_model > 0 else 0.0))
    return out


def competition_lines(s: dict[str, Any]) -> str:
    """The competition result lines ``mazebot run`` prints."""
    ph = s.get("phases", {})
    lines = ["  phases      " + ", ".join(
        f"{p} {int(v['moves'])} moves {v['sim_s']:.1f} s" for p, v in ph.items())]
    lines.append(f"  proven      {'yes' if s.get('proven') else 'no'}; speed run "
                 f"{s.get('speed_moves', 0)} moves (optimal {s['optimal_moves']}), "
                 f"{s.get('speed_path_m', 0):g} m in {s.get('speed_run_s', 0):.1f} s simulated"
                 + (f" = {s['speed_ratio']:.2f}x its model time {s['speed_run_model_s']:.1f} s"
                    if s.get("speed_run_model_s") else ""))
    lines.append(f"  model time  search + prove + return {s.get('search_model_s', 0):.1f} s; "
                 f"the time-optimal path {s.get('optimal_model_s', 0):.1f} s "
                 "(docs/planners.md#the-time-model)")
    return "\n".join(lines)


#: How far ahead of the simulator's clock a message may be stamped and still be believed:
#: the services answer the tick they were given, so a plan or an event stamped later than
#: the last odometry (plus this margin, for what arrives before that tick's odometry) was
#: not the pipeline's answer.
AHEAD_NS = 1_000_000_000


class SimClock:
    """The simulator's clock, from its odometry in the order it came: an odometry is believed
    when it continues the clock, stamped at most :data:`AHEAD_NS` past the newest believed
    one (the clock starts at 0). One stamped further ahead is held back, and believed with
    the next when that one continues from it: the clock did move on (a recording's gap where
    its recorder was restarted, a monitor that joined late). A lone far-future odometry (one
    that a valid credential could forge) is never believed, and the next genuine tick carries
    on; it cannot end a run at its simulated-time limit, claim a gap, or move the end."""

    def __init__(self) -> None:
        self.now_ns = 0
        #: Odometry not believed so far (a held one is counted once it is dropped), and the
        #: stamp of the last one.
        self.ignored = 0
        self.dropped_ns = 0
        self._held: Odometry | None = None

    def offer(self, odom: Odometry) -> list[Odometry]:
        """What ``odom`` makes believed, in order: ``[odom]``, ``[held, odom]`` or none."""
        held, self._held = self._held, None
        if odom.stamp_ns <= self.now_ns + AHEAD_NS:
            believed = [odom]
        elif held is not None and held.stamp_ns < odom.stamp_ns <= held.stamp_ns + AHEAD_NS:
            believed, held = [held, odom], None
        else:
            self._held = odom
            believed = []
        if held is not None:
            self.ignored += 1
            self.dropped_ns = held.stamp_ns
        self.now_ns = max([self.now_ns, *(o.stamp_ns for o in believed)])
        return believed


def believed_odoms(odoms: list[Odometry]) -> list[Odometry]:
    """``odoms`` (in recorded order) that the simulator's clock believes (:class:`SimClock`)."""
    clock = SimClock()
    return [b for o in odoms for b in clock.offer(o)]


def believable(rec: RunRecord) -> RunRecord:
    """``rec`` as a run believes it: the odometry that continues the simulator's clock
    (:class:`SimClock`), and the plans and events stamped at most :data:`AHEAD_NS` ahead of
    that clock (the last believed odometry)."""
    odoms = believed_odoms(rec.odoms)
    clock = max((o.stamp_ns for o in odoms), default=0) + AHEAD_NS
    return replace(rec, odoms=odoms, plans=[p for p in rec.plans if p.stamp_ns <= clock],
                   events=[e for e in rec.events if e.stamp_ns <= clock])


def summarize(rec: RunRecord, maze: Maze, *, planner: str, sensing: str, wall_time_s: float,
              outcome: str, diagonal: bool = False, task: str = "reach",
              objective: str = "cells") -> dict[str, Any]:
    rec = believable(rec)
    traversed = traversal(rec.plans)
    known = maze.unknown_copy()
    if rec.last_map is not None:
        known.update_from_wallmap(rec.last_map)
    # The seed's "shortest path found" (docs/seed.md#figures-reproduced: BFS in the final
    # map, unknown walls open; with diagonal moves A*), the same helper as `mazebot explore`.
    shortest = shortest_in(known, maze.start, maze.goals, diagonal=diagonal) or []
    optimal = shortest_in(maze, maze.start, maze.goals, diagonal=diagonal) or []
    collisions = sum(1 for e in rec.events if e.kind == "collision")
    goal = next((e for e in rec.events if e.kind == "goal_reached"), None)
    end_ns = goal.stamp_ns if goal else (rec.odoms[-1].stamp_ns if rec.odoms else 0)
    sim_time_s = end_ns / 1e9
    xt = cross_track(rec.odoms, rec.plans, cell_size_m=maze.cell_size_m)
    per_cell = time_per_cell_s(rec.plans)
    out = {
        "reached": goal is not None and collisions == 0,
        "outcome": outcome,
        "traversed": [list(c) for c in traversed],
        "moves": max(len(traversed) - 1, 0),
        "shortest": [list(c) for c in shortest],
        "shortest_moves": max(len(shortest) - 1, 0),
        "optimal_moves": len(optimal) - 1 if optimal else None,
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
        "task": task,
    }
    if task == "competition":
        out.update(competition(rec, maze, known, goal, diagonal=diagonal,
                               objective=objective))
    return out
