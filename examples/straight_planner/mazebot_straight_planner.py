"""An example mazebot planner plugin: among the shortest paths, the one with the fewest turns.

A micromouse drives straights fast and loses time in every turn, so of two paths of the same
length it should take the straighter one. This is Dijkstra over (cell, heading) states with the
cost ``(moves, turns)`` compared lexicographically. The whole plugin is this file plus the
entry point in ``pyproject.toml``::

    [project.entry-points."mazebot.planners"]
    straight = "mazebot_straight_planner:StraightPlanner"

After ``pip install .`` it is ``mazebot explore --planner straight`` (and ``mazebot run``,
``mazebot replay --into planner``, ``mazebot bench planner``). See docs/planners.md.
"""

from __future__ import annotations

import heapq

from mazebot.services.planner.base import Planner

Cell = tuple[int, int]


class StraightPlanner(Planner):
    name = "straight"
    optimal = True  # shortest in moves first; turns only break ties

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None  # set by Planner.plan before search is called
        goal_set = set(goals)
        State = tuple[Cell, Cell]  # (cell, heading of the move into it)
        first: State = (start, (0, 0))
        best: dict[State, tuple[float, int]] = {first: (0.0, 0)}
        parent: dict[State, State] = {}
        heap: list[tuple[float, int, int, State]] = [(0.0, 0, 0, first)]
        pushed = 0
        while heap:
            cost, turns, _, state = heapq.heappop(heap)
            if best.get(state, (cost, turns)) < (cost, turns):
                continue  # a stale entry
            cell, heading = state
            if cell in goal_set:
                path = [cell]
                while state in parent:
                    state = parent[state]
                    path.append(state[0])
                return path[::-1]
            for nxt, step in self.grid.moves(cell):
                move = (nxt[0] - cell[0], nxt[1] - cell[1])
                key = (cost + step, turns + (heading not in ((0, 0), move)))
                nstate = (nxt, move)
                if key < best.get(nstate, (float("inf"), 0)):
                    best[nstate] = key
                    parent[nstate] = state
                    pushed += 1
                    heapq.heappush(heap, (key[0], key[1], pushed, nstate))
        return None  # no goal reachable: the run ends with no_path
