"""What a run of the stack did, as one typed struct: :class:`RunResult`.

``summary.json`` in a run folder is its JSON encoding (:func:`encode_summary`), so the file
and the Python result have one schema; :func:`read_summary` reads a folder's back.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Literal, get_args

import msgspec

from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.messages import Cell

#: What a run ran on: every service a thread of one process on the in-memory bus, or a
#: process under supervisord through a zenoh router.
BusName = Literal["memory", "zenoh"]
BUS_NAMES: tuple[BusName, ...] = get_args(BusName)
#: What a run writes: everything (run.mcap, summary.json, figures), the summary and its
#: figure with no recorder, or nothing.
Record = Literal["full", "summary", "none"]
RECORD_MODES: tuple[Record, ...] = get_args(Record)
Outcome = Literal["reached", "no_path", "collision", "timeout", "failed", "interrupted"]


class Phase(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One phase of a competition run: the moves driven in it, its simulated seconds, and
    the model time of what was driven (docs/planners.md#the-time-model)."""

    moves: int
    sim_s: float
    model_s: float = 0.0


class RunResult(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One run: how it ended, what the robot drove, what it found, how long it took.

    Cells are (x, y) in the maze's grid; times are simulated seconds unless named ``wall``.
    """

    #: The goal was reached with no collision (the simulator's pose in a goal cell).
    reached: bool
    outcome: Outcome
    #: Cells whose centres the robot reached, in order, and their count less one.
    traversed: list[Cell]
    moves: int
    #: The shortest path in the map the run ended with (unknown walls open), its moves, and
    #: the optimum with the whole maze known.
    shortest: list[Cell]
    shortest_moves: int
    #: None: the goal cannot be reached, even with the whole maze known.
    optimal_moves: int | None
    sim_time_s: float
    #: Wall time from start to the run's end (start-up included), and its ratio.
    wall_time_s: float
    realtime_factor: float
    collisions: int
    cross_track_mean_m: float
    cross_track_max_m: float
    time_per_cell_mean_s: float
    time_per_cell_max_s: float
    planner: str
    sensing: str
    #: The maze's name (its file stem).
    maze: str
    ticks: int
    #: The recording was closed properly (False: a truncated file was read; True without one).
    recording_complete: bool
    #: Messages recorded per key ({} when nothing was recorded).
    messages: dict[str, int]
    task: str
    # --- the competition task's figures (None, and absent from summary.json, for "reach";
    # the speed run's length, turns and bound only once it has started) ----------------
    #: No unknown wall could give a shorter path than the one over known-open edges.
    proven: bool | None = None
    speed_path: list[Cell] | None = None
    speed_moves: int | None = None
    speed_run_s: float | None = None
    #: Per phase, in order: search, prove, return, speed_run.
    phases: dict[str, Phase] | None = None
    speed_path_m: float | None = None
    speed_turn_rad: float | None = None
    #: The speed path's model time (docs/planners.md#the-time-model; its first turn free, as
    #: the optimum's), and the simulated speed run's time over its model time from the
    #: robot's heading when it started.
    speed_run_model_s: float | None = None
    speed_ratio: float | None = None
    #: What the proof optimised ("cells" or "time"); search + prove + return in the time
    #: model; the time-optimal path's model time with the whole maze known.
    objective: str | None = None
    search_model_s: float | None = None
    optimal_model_s: float | None = None
    # --- how the run went ------------------------------------------------------------------
    #: Why it ended, in words.
    message: str = ""
    #: Run-ending events not believed (not from their owner, or the robot not at the goal).
    ignored_events: int = 0
    error_events: int = 0
    #: ``[start_s, end_s]`` of simulated time missing from the recording (a restarted
    #: recorder).
    recording_gaps: list[list[float]] = msgspec.field(default_factory=list)
    wall_time_total_s: float = 0.0
    stepping_wall_s: float = 0.0
    #: How often each service was started again after it died (processes only).
    restarts: dict[str, int] = msgspec.field(default_factory=dict)
    #: The maze file run, the bus ("zenoh" or "memory"), what was recorded ("full",
    #: "summary" or "none") and the run folder ("" when nothing was kept).
    maze_path: str = ""
    bus: BusName = "memory"
    record: Record = "full"
    out: str = ""

    def as_dict(self) -> dict[str, Any]:
        """The result as ``summary.json`` holds it: plain JSON types, cells as lists, the
        competition's fields left out where they do not apply (None); other None fields
        are null (an unreachable goal's ``optimal_moves``)."""
        d: dict[str, Any] = msgspec.json.decode(msgspec.json.encode(self))
        return {k: v for k, v in d.items() if not (v is None and k in COMPETITION_FIELDS)}


#: The fields only a competition run has: those whose default is None (left out of a reach
#: run's summary.json).
COMPETITION_FIELDS = frozenset(f.name for f in msgspec.structs.fields(RunResult)
                               if f.default is None)


def encode_summary(result: RunResult) -> str:
    """``summary.json``'s text: the result, indented, one line per cell."""
    text = json.dumps(result.as_dict(), indent=2)
    return re.sub(r"\[\s+(-?\d+),\s+(-?\d+)\s+\]", r"[\1, \2]", text) + "\n"


def read_summary(path: str | Path) -> RunResult:
    """A run folder's ``summary.json`` (or that file) as a :class:`RunResult`."""
    p = Path(path)
    if p.is_dir():
        p = p / "summary.json"
    try:
        raw = msgspec.json.decode(p.read_bytes())
        if isinstance(raw, dict):
            # Written before the time model: a bound without acceleration, another figure
            # than speed_run_model_s; left out rather than mixed with it.
            raw.pop("speed_bound_s", None)
        return msgspec.convert(raw, type=RunResult)
    except OSError as e:
        raise MazebotError(f"{p}: cannot read: {e.strerror}") from e
    except msgspec.ValidationError as e:
        raise ConfigError(f"{p}: not a mazebot summary: {e}") from e
    except msgspec.DecodeError as e:
        raise ConfigError(f"{p}: not JSON: {e}") from e


class RunFailed(MazebotError):
    """A run that could not go on: a service failed (a stack that cannot start raises
    ``LaunchError``, a bad configuration ``ConfigError``).

    ``service`` names it ("" when no one service is to blame), ``reason`` is its last error
    line, ``log`` the path of its log ("" when it has none), and ``result`` what the run
    did up to the failure (None when it failed before it started).
    """

    def __init__(self, message: str, *, service: str = "", reason: str = "", log: str = "",
                 result: RunResult | None = None) -> None:
        super().__init__(message)
        self.service = service
        self.reason = reason
        self.log = log
        self.result = result
