"""``mazebot bench fleet``: a fleet in physics against the floors of docs/fleet.md.

1. **Physics**: 2 and 4 robots, ``--task map``, LIDAR, on the seed maze and generated
   16x16 braided mazes: every run must end with its task done, with 0 robot-robot contacts
   and 0 wall collisions, and its recording must hold every robot's odometry, map, plan
   and command of every tick. Printed per run: rounds, simulated and wall seconds, each
   robot's moves, contacts, collisions; and the grid's rounds for the same maze and starts
   (the same decisions without physics, so the two should be close).
2. **A planner killed mid-run**: 3 robots, one's planner stops answering: the others finish
   the task and the result names the lost robot.
3. **One robot**: the single-robot run of the seed maze is unchanged (30 moves traversed,
   18 in the shortest path), through the usual stack.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

FLOOR_FAILED = "FLOOR FAILED"


def _mazes(seeds: list[int]) -> list[tuple[str, object]]:
    import mazebot

    out: list[tuple[str, object]] = [("seed", mazebot.load_maze("seed"))]
    out += [(f"gen16 seed {s}", mazebot.generate_maze(16, 16, seed=s, braid=0.3))
            for s in seeds]
    return out


def _unrecorded(mcap: Path, names: list[str]) -> list[str]:
    """Each robot's ticks with no odometry, obstacles, plan or command in the recording
    (every tick of the run has each, published by the robot's simulator clock, range
    detection, planner and controller), as "robot/key: N missing"; [] when all are there."""
    import mazebot

    stamps: dict[str, set[int]] = {}
    for m in mazebot.read_recording(mcap):
        robot, _, what = m.key.partition("/")
        key = f"{robot}/{what.split('/')[0]}"
        stamps.setdefault(key, set()).add(m.message.stamp_ns)  # type: ignore[attr-defined]
    out = []
    for robot in names:
        ticks = stamps.get(f"{robot}/odom", set())
        for what in ("obstacles", "planner", "cmd_vel"):
            # The last tick's answers may be cut by the run's end: up to the one before.
            want = {t for t in ticks if t < max(ticks, default=0)}
            gap = len(want - stamps.get(f"{robot}/{what}", set()))
            if gap:
                out.append(f"{robot}/{what}: {gap} missing")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench fleet", description=__doc__)
    p.add_argument("--seeds", default="1,2", help="generated 16x16 mazes (comma list)")
    p.add_argument("--robots", default="2,4", help="fleet sizes (comma list)")
    p.add_argument("--no-kill", action="store_true", help="skip the killed-planner run")
    a = p.parse_args(argv)
    import mazebot
    from mazebot.services.launch.fleetrun import run_fleet
    from mazebot.services.planner.fleet import explore_fleet, start_cells
    from mazebot.services.planner.registry import make_planner

    fails: list[str] = []
    print(f"{'maze':<14} {'robots':>6} {'status':>8} {'rounds':>6} {'grid':>5} {'sim s':>7} "
          f"{'wall s':>7} {'contacts':>8} {'walls':>5} {'recorded':>9}  moves per robot",
          flush=True)
    for name, maze in _mazes([int(s) for s in a.seeds.split(",") if s]):
        assert isinstance(maze, mazebot.Maze)
        for n in (int(k) for k in a.robots.split(",") if k):
            with tempfile.TemporaryDirectory() as tmp:
                r = run_fleet(maze, robots=n, task="map", sensing="lidar", timeout_s=900,
                              out=Path(tmp), record="full", figures=False)
                missing = _unrecorded(Path(tmp) / "run.mcap", [p.name for p in r.per_robot])
            g = explore_fleet(maze, [make_planner("dstar") for _ in range(n)],
                              sensing="lidar", task="map", starts=start_cells(maze, n))
            print(f"{name:<14} {n:>6} {r.status:>8} {r.rounds:>6} {g.rounds:>5} "
                  f"{r.sim_time_s:>7.1f} {r.wall_s:>7.1f} {r.robot_contacts:>8} "
                  f"{r.collisions:>5} {'all' if not missing else 'GAPS':>9}  "
                  f"{[p.moves for p in r.per_robot]}", flush=True)
            if not r.done or r.robot_contacts or r.collisions or missing:
                fails.append(f"{name}, {n} robots: {r.status}, {r.robot_contacts} contacts, "
                             f"{r.collisions} collisions, unrecorded {missing}")
    if not a.no_kill:
        maze = mazebot.load_maze("seed")
        r = run_fleet(maze, robots=3, task="map", sensing="lidar", halt={"bot2": 20.0},
                      lost_after_s=30.0)
        print(f"\nkilled planner: 3 robots on seed, bot2's planner stops at 20 s simulated: "
              f"{r.status} in {r.rounds} rounds, lost {r.lost}, known edges "
              f"{r.fleet.known_edges}/{r.fleet.reachable_edges}, {r.robot_contacts} "
              f"contacts, {r.collisions} collisions", flush=True)
        if not r.done or r.lost != ["bot2"]:
            fails.append(f"killed planner: {r.status}, lost {r.lost}")
    t = time.perf_counter()
    one = mazebot.run("seed", record="none", figures=False)
    print(f"\none robot, seed maze (memory bus): {one.moves} moves, shortest "
          f"{one.shortest_moves}, {time.perf_counter() - t:.1f} s wall", flush=True)
    if (one.moves, one.shortest_moves) != (30, 18):
        fails.append(f"one robot: {one.moves}/{one.shortest_moves} moves, not 30/18")
    for f in fails:
        print(f"{FLOOR_FAILED}: {f}")
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
