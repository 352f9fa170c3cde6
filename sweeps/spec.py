"""What a sweep runs: its inputs (:class:`SweepSpec`) and the run list they expand to, one
:class:`RunSpec` per cell of the cross product, each with a stable key.

A run carries its maze's bytes (or its generator's size, seed and braid), not a path: a
worker on another host has no access to this host's files, and the content's SHA-256 in
every row says which maze it was.
"""

from __future__ import annotations

import glob
import hashlib
import logging
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Literal, get_args

import msgspec

from mazebot.common.errors import ConfigError
from mazebot.common.maze import Maze
from mazebot.common.sensing import SENSING_MODES, Sensing
from mazebot.services.launch.result import BUS_NAMES, RECORD_MODES, BusName, Record
from mazebot.services.planner.competition import OBJECTIVES, Objective, Strategy
from mazebot.services.planner.fleet import FLEET_TASKS, MAX_ROBOTS, FleetTask

log = logging.getLogger("mazebot.sweep")

Level = Literal["grid", "physics"]
LEVELS: tuple[Level, ...] = get_args(Level)
STRATEGIES: tuple[Strategy, ...] = get_args(Strategy)
#: The maze files a folder contributes: every format mazebot reads (docs/api.md).
MAZE_SUFFIXES = (".txt", ".num", ".maz")
#: The largest run list one sweep expands to: a typo in a seed range should not make a
#: sweep of a billion runs, and the run list and the rows are held in memory (about 1 KB
#: each; split a larger sweep into several folders).
MAX_RUNS = 200_000
#: The largest generated maze (what ``mazebot maze gen`` makes and ``explore`` takes).
MAX_SIDE = 256


class MazeRef(msgspec.Struct, frozen=True, kw_only=True):
    """One maze of a sweep: a file's content and where it was read, or a generator's
    parameters (``seed`` not None)."""

    name: str
    width: int
    height: int
    #: the file as given on the command line, and the SHA-256 of its bytes ("" generated)
    path: str = ""
    sha256: str = ""
    data: bytes = b""
    seed: int | None = None
    braid: float | None = None

    @property
    def label(self) -> str:
        """The maze's part of a run key: ``<stem>@<sha256[:12]>`` for a file (two files of
        one name differ in their hash), the generated maze's name otherwise."""
        return self.name if self.seed is not None else f"{self.name}@{self.sha256[:12]}"

    def load(self) -> Maze:
        """The maze itself (generated anew from its seed, or parsed from its bytes)."""
        if self.seed is not None:
            from mazebot.common.mazegen import generate

            return generate(self.width, self.height, seed=self.seed, braid=self.braid or 0.0)
        from mazebot.common.mazeio import parse_maze

        maze = parse_maze(self.data, filename=self.path or self.name)
        maze.name = self.name
        return maze


class RunSpec(msgspec.Struct, frozen=True, kw_only=True):
    """One run of a sweep: everything a worker needs, nothing of the host it came from."""

    key: str
    maze: MazeRef
    planner: str
    sensing: Sensing
    task: FleetTask
    diagonal: bool
    level: Level
    bus: BusName
    repeat: int
    record: Record
    #: the run's folder (physics with a record mode other than "none"; "" otherwise)
    out: str = ""
    figures: bool = False
    timeout_s: float | None = None
    #: the competition's proof strategy (docs/planners.md): "home", or "line" for the
    #: reference mouse
    strategy: Strategy = "home"
    #: robots exploring together (more than 1, or the task "map": the fleet explorer)
    robots: int = 1
    #: the competition's objective: the fewest "cells" or the fastest in "time"
    objective: Objective = "cells"


class SweepSpec(msgspec.Struct, frozen=True, kw_only=True):
    """A sweep's inputs: mazes (files, folders, globs) and/or generated ones, crossed with
    planners, sensing modes, tasks and diagonal settings, each run ``repeat`` times."""

    mazes: list[str] = msgspec.field(default_factory=list)
    #: generated mazes: ``(width, height)``, their seeds and braid
    generate: tuple[int, int] | None = None
    seeds: list[int] = msgspec.field(default_factory=list)
    braid: float = 0.0
    planners: list[str] = msgspec.field(default_factory=lambda: ["dstar"])
    sensing: list[Sensing] = msgspec.field(default_factory=lambda: ["lidar"])
    tasks: list[FleetTask] = msgspec.field(default_factory=lambda: ["reach"])
    diagonal: list[bool] = msgspec.field(default_factory=lambda: [False])
    level: Level = "grid"
    bus: BusName = "memory"
    repeat: int = 1
    #: None: "summary" at physics level, "none" on the grid (which has no recording)
    record: Record | None = None
    figures: bool = False
    timeout_s: float | None = None
    #: competition runs: the proof strategies (reach runs take the first)
    strategies: list[Strategy] = msgspec.field(default_factory=lambda: ["home"])
    #: fleet sizes (grid level): each run once per size
    robots: list[int] = msgspec.field(default_factory=lambda: [1])
    #: competition runs: the objectives (docs/planners.md#the-time-model)
    objectives: list[Objective] = msgspec.field(default_factory=lambda: ["cells"])


def parse_seeds(text: str) -> list[int]:
    """``"1-100"``, ``"3,5,8"``, ``"1-10,20-25"``: the seeds, in order, each once."""
    seeds: dict[int, None] = {}
    for part in (p.strip() for p in text.split(",")):
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if not m:
            raise ConfigError(f"--seeds: {part!r} is not a seed or a range like 1-100")
        lo, hi = int(m[1]), int(m[2] if m[2] is not None else m[1])
        if hi < lo:
            raise ConfigError(f"--seeds: the range {part!r} ends before it starts")
        if hi - lo >= MAX_RUNS:
            raise ConfigError(f"--seeds: {part!r} is more than {MAX_RUNS} seeds")
        seeds.update(dict.fromkeys(range(lo, hi + 1)))
    return list(seeds)


def parse_size(text: str) -> tuple[int, int]:
    """``"16x16"`` -> (16, 16)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise ConfigError(f"--generate: {text!r} is not a size like 16x16")
    w, h = int(m[1]), int(m[2])
    if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
        raise ConfigError(f"--generate: {w}x{h} is outside 1x1 to {MAX_SIDE}x{MAX_SIDE}")
    return w, h


def maze_paths(patterns: Iterable[str]) -> list[Path]:
    """The maze files named by files, folders (their maze files, recursively, by suffix) and
    globs, in the order given, sorted within a folder or glob, each once."""
    out: dict[Path, None] = {}
    for pattern in patterns:
        p = Path(pattern).expanduser()
        if p.is_dir():
            found = sorted(f for f in p.rglob("*")
                           if f.suffix.lower() in MAZE_SUFFIXES and f.is_file())
            if not found:
                raise ConfigError(f"--mazes: {pattern}: a folder with no maze files "
                                  f"({', '.join(MAZE_SUFFIXES)})")
        elif glob.has_magic(pattern):
            found = sorted(Path(f) for f in glob.glob(str(p), recursive=True)
                           if Path(f).is_file())
            if not found:
                raise ConfigError(f"--mazes: {pattern}: no file matches")
        else:
            from mazebot.common.mazeio import maze_file

            found = [maze_file(pattern)]
        out.update(dict.fromkeys(found))
    return list(out)


def read_maze_ref(path: Path, *, given: str) -> MazeRef:
    """One maze file read once, checked (a bad file is an error naming it, before any run)."""
    from mazebot.common.mazeio import parse_maze, read_maze_bytes

    if not path.exists() and not path.is_symlink():
        raise ConfigError(f"--mazes: no such file {given}")
    data = read_maze_bytes(path)
    maze = parse_maze(data, filename=str(path))
    return MazeRef(name=maze.name or path.stem, width=maze.width, height=maze.height,
                   path=str(path), sha256=hashlib.sha256(data).hexdigest(), data=data)


def maze_refs(spec: SweepSpec) -> list[MazeRef]:
    """The sweep's mazes: the files, then the generated ones. A file whose name and content
    are another's (a copy in a second folder) is the same maze: it is run once, under the
    first one's path, and logged."""
    refs: list[MazeRef] = []
    seen: dict[str, MazeRef] = {}
    for p in maze_paths(spec.mazes):
        ref = read_maze_ref(p, given=str(p))
        if ref.label in seen:
            log.warning("sweep: %s is the same maze as %s (name and SHA-256): run once",
                        ref.path, seen[ref.label].path)
            continue
        seen[ref.label] = ref
        refs.append(ref)
    if spec.generate is not None:
        if not spec.seeds:
            raise ConfigError("--generate needs --seeds (e.g. --seeds 1-100)")
        if not 0.0 <= spec.braid <= 1.0:
            raise ConfigError(f"--braid: {spec.braid:g} is not in [0, 1]")
        w, h = spec.generate
        refs += [MazeRef(name=f"gen-{w}x{h}-s{s}-b{spec.braid:g}", width=w, height=h,
                         seed=s, braid=spec.braid) for s in spec.seeds]
    elif spec.seeds:
        raise ConfigError("--seeds needs --generate WxH")
    if not refs:
        raise ConfigError("no mazes: give --mazes FILES|FOLDERS|GLOBS and/or --generate WxH "
                          "--seeds A-B")
    return refs


def check(spec: SweepSpec) -> None:
    """Every choice of the spec is one mazebot knows (ConfigError naming the option)."""
    from mazebot.services.planner.registry import planner_names

    known = planner_names()
    for name, values, choices in (("--planners", spec.planners, known),
                                  ("--sensing", spec.sensing, SENSING_MODES),
                                  ("--task", spec.tasks, FLEET_TASKS),
                                  ("--strategy", spec.strategies, STRATEGIES),
                                  ("--objective", spec.objectives, OBJECTIVES)):
        if not values:
            raise ConfigError(f"{name}: none given")
        bad = [v for v in values if v not in choices]
        if bad:
            raise ConfigError(f"{name}: {', '.join(map(repr, bad))} not one of "
                              f"{', '.join(choices)}")
    if not spec.robots or any(not 1 <= n <= MAX_ROBOTS for n in spec.robots):
        raise ConfigError(f"--robots: each of {spec.robots} must be in 1..{MAX_ROBOTS}")
    if not spec.diagonal:
        raise ConfigError("--diagonal: none given")
    if spec.generate is not None:
        w, h = spec.generate
        if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
            raise ConfigError(f"--generate: {w}x{h} is outside 1x1 to {MAX_SIDE}x{MAX_SIDE}")
    if spec.level not in LEVELS:
        raise ConfigError(f"--level: {spec.level!r} is not one of {', '.join(LEVELS)}")
    if spec.bus not in BUS_NAMES:
        raise ConfigError(f"--bus: {spec.bus!r} is not one of {', '.join(BUS_NAMES)}")
    if spec.record is not None and spec.record not in RECORD_MODES:
        raise ConfigError(f"--record: {spec.record!r} is not one of {', '.join(RECORD_MODES)}")
    if spec.level == "grid" and spec.record not in (None, "none"):
        raise ConfigError("--record: the grid level records nothing (use --level physics)")
    if (max(spec.robots) > 1 or "map" in spec.tasks) and set(spec.objectives) != {"cells"}:
        raise ConfigError("--objective: a fleet proves the fewest cells only")
    if spec.level == "physics" and set(spec.strategies) != {"home"}:
        raise ConfigError("--strategy: the physics stack proves with the home strategy only")
    if (max(spec.robots) > 1 or "map" in spec.tasks) and True in spec.diagonal:
        raise ConfigError("--diagonal: a fleet moves on the four neighbours only")
    if spec.repeat < 1:
        raise ConfigError(f"--repeat: {spec.repeat} is not at least 1")
    if spec.timeout_s is not None and not spec.timeout_s > 0:
        raise ConfigError(f"--timeout: {spec.timeout_s:g} is not a positive number of seconds")


def record_mode(spec: SweepSpec) -> Record:
    if spec.record is not None:
        return spec.record
    return "summary" if spec.level == "physics" else "none"


def run_key(maze: MazeRef, planner: str, sensing: str, task: str, diagonal: bool,
            level: Level, bus: BusName, repeat: int, strategy: Strategy = "home",
            robots: int = 1, objective: Objective = "cells") -> str:
    """A run's stable key: the same inputs give the same key on every host and in every
    sweep (``--resume`` finds a run by it). A strategy other than the default is part of
    the task (``competition-line``), as is an objective other than cells
    (``competition-time``); a fleet is part of the planner (``dstar-x2``)."""
    where = level if level == "grid" else f"{level}-{bus}"
    what = task + ("" if strategy == "home" else f"-{strategy}") + \
        ("" if objective == "cells" else f"-{objective}")
    who = planner if robots == 1 else f"{planner}-x{robots}"
    return "/".join([maze.label, who, sensing, what, "diag" if diagonal else "orth",
                     where, str(repeat)])


def run_list(spec: SweepSpec, *, folder: Path | None = None,
             mazes: Sequence[MazeRef] | None = None) -> list[RunSpec]:
    """The cross product of the spec's mazes, planners, sensing modes, tasks, diagonal
    settings and repeats, maze by maze. ``folder``: the sweep's, where a physics run keeps
    what it records (``runs/<key>``)."""
    check(spec)
    refs = list(mazes) if mazes is not None else maze_refs(spec)
    record = record_mode(spec)
    total = (len(refs) * len(spec.planners) * len(spec.sensing) * len(_tasks(spec))
             * len(spec.diagonal) * len(spec.robots) * spec.repeat)
    if total > MAX_RUNS:
        raise ConfigError(f"the sweep expands to {total} runs, more than {MAX_RUNS}")
    if total == 0:
        raise ConfigError("the sweep expands to no runs (--strategy line proves the fewest "
                          "cells only: give it --objective cells)")
    runs: list[RunSpec] = []
    for maze in refs:
        for planner in dict.fromkeys(spec.planners):
            for robots in dict.fromkeys(spec.robots):
                for sensing in dict.fromkeys(spec.sensing):
                    for task, strategy, objective in _tasks(spec):
                        for diagonal in dict.fromkeys(spec.diagonal):
                            for repeat in range(spec.repeat):
                                runs.append(_run(spec, folder, record, maze, planner,
                                                 robots, sensing, task, strategy, objective,
                                                 diagonal, repeat))
    return runs


def _run(spec: SweepSpec, folder: Path | None, record: Record, maze: MazeRef, planner: str,
         robots: int, sensing: Sensing, task: FleetTask, strategy: Strategy,
         objective: Objective, diagonal: bool, repeat: int) -> RunSpec:
    key = run_key(maze, planner, sensing, task, diagonal, spec.level, spec.bus, repeat,
                  strategy, robots, objective)
    out = ""
    if spec.level == "physics" and record != "none" and folder:
        out = str(folder / "runs" / safe_name(key))
    return RunSpec(key=key, maze=maze, planner=planner, sensing=sensing, task=task,
                   diagonal=diagonal, level=spec.level, bus=spec.bus, repeat=repeat,
                   record=record, out=out, figures=spec.figures, timeout_s=spec.timeout_s,
                   strategy=strategy, robots=robots, objective=objective)


def _tasks(spec: SweepSpec) -> list[tuple[FleetTask, Strategy, Objective]]:
    """The tasks with their strategies and objectives: each of those for a competition
    (the line strategy proves fewest cells only), one otherwise."""
    out: dict[tuple[FleetTask, Strategy, Objective], None] = {}
    for task in spec.tasks:
        if task != "competition":
            out[(task, "home", "cells")] = None
            continue
        for strategy in spec.strategies:
            for objective in spec.objectives:
                if strategy == "home" or objective == "cells":
                    out[(task, strategy, objective)] = None
    return list(out)


def safe_name(key: str) -> str:
    """A run key as one folder name."""
    return re.sub(r"[^A-Za-z0-9._@-]+", "_", key.replace("/", "__"))
