"""What the stack tests check on a finished run, on either bus: the seed's traversal
(docs/seed.md#figures-reproduced), the recording, the map built, a clean stop."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

from mazebot.common.maze import Maze, edge_index
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import UNKNOWN
from mazebot.services.launch.summary import read_run
from tests.helpers import mazebot_cmd, python_env

REPORT_TRAVERSAL = [(0, 0), (1, 0), (1, 1), (2, 1), (3, 1), (4, 1), (5, 1), (4, 1), (3, 1),
                    (2, 1), (2, 2), (2, 3), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4), (1, 4),
                    (2, 4), (2, 5), (2, 6), (2, 7), (3, 7), (4, 7), (4, 6), (4, 7), (3, 7),
                    (3, 6), (3, 5), (4, 5), (4, 4)]
REPORT_SHORTEST = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4),
                   (1, 4), (2, 4), (2, 5), (2, 6), (2, 7), (3, 7), (3, 6), (3, 5), (4, 5),
                   (4, 4)]
SUMMARY_KEYS = {"reached", "traversed", "moves", "shortest", "sim_time_s", "wall_time_s",
                "collisions", "planner", "sensing"}


def cells(rows: list[list[int]]) -> list[tuple[int, int]]:
    return [(int(x), int(y)) for x, y in rows]


def assert_clean_stop(out: Path) -> None:
    """Every service stopped cleanly (exit status 0) under supervisord."""
    log = (out / "logs" / "supervisord.log").read_text()
    for name in ("router", "sim", "range_detect", "planner", "controller", "recorder"):
        assert f"stopped: {name} (exit status 0)" in log, log


def run_cli(out: Path, *args: str, timeout: str = "240"
            ) -> tuple[subprocess.CompletedProcess[str], dict]:
    proc = subprocess.run(mazebot_cmd("run", "--out", str(out), "--timeout", timeout, *args),
                          capture_output=True, text=True, env=python_env(),
                          timeout=float(timeout) + 60)
    summary_path = out / "summary.json"
    assert summary_path.exists(), f"no summary.json; stdout:\n{proc.stdout}\n{proc.stderr}"
    return proc, json.loads(summary_path.read_text())


def final_map(out: Path) -> Maze:
    rec = read_run([out / "run.mcap"], "bot")
    assert rec.last_map is not None, "no obstacles recorded"
    known = load_maze().unknown_copy()
    known.update_from_wallmap(rec.last_map)
    return known


def wrong_known_edges(out: Path) -> int:
    truth, known = load_maze(), final_map(out)
    mask_h, mask_v = known.h != UNKNOWN, known.v != UNKNOWN
    return int((known.h[mask_h] != truth.h[mask_h]).sum()
               + (known.v[mask_v] != truth.v[mask_v]).sum())


def known_edges(out: Path) -> int:
    return final_map(out).known_count()


def cell_edges(c: tuple[int, int]) -> list[tuple[str, int, int]]:
    return [edge_index(c, d) for d in "ENWS"]


#: The cells of :func:`corridor`'s maze, start to goal.
CORRIDOR = [(i, 0) for i in range(6)]


def corridor(folder: Path) -> Path:
    """A 6 x 1 corridor, start at one end and goal at the other: a short run that is still
    long enough for something to happen mid-run even when the test reads the bus late."""
    path = folder / "corridor.txt"
    edge = "o" + "---o" * len(CORRIDOR)
    path.write_text(f"{edge}\n| S{' ' * (4 * len(CORRIDOR) - 5)}G |\n{edge}\n")
    return path


def finish_along_the_corridor(stack: Any, outcome: str) -> dict[str, Any]:
    """The summary of a corridor run (figures off), checked: reached, along the corridor."""
    s: dict[str, Any] = stack.finish(figures=False).as_dict()
    assert outcome == "reached", stack.progress.message
    assert cells(s["traversed"]) == CORRIDOR
    return s



def view_program_client(out: Path, *, timeout_s: float) -> Any:
    """A Foxglove client on the view program of the stack running in ``out``, once the
    program's log says where it serves (entered with ``with``)."""
    from mazebot.services.launch.supervise import view_url_in_log
    from mazebot.services.view.wsclient import FoxgloveClient
    from tests.helpers import wait_until

    log = out / "logs" / "view.log"
    wait_until(lambda: view_url_in_log(log) != "", timeout_s=timeout_s,
               what="the view program to say it serves")
    return FoxgloveClient(view_url_in_log(log), open_timeout_s=timeout_s)
