"""``mazebot bench sim|range|planner|stack|view``: benchmarks that print figures."""

from __future__ import annotations

import importlib
import sys

BENCHES = {
    "sim": "mazebot.sim.bench",
    "range": "mazebot.services.range_detect.bench",
    "planner": "mazebot.services.planner.bench",
    "stack": "mazebot.services.launch.bench",
    "view": "mazebot.services.view.bench",
}

USAGE = f"usage: mazebot bench {{{','.join(BENCHES)}}} [ARGS...]"
HELP = f"""{USAGE}

Benchmarks that print figures:
  sim      simulator steps and LIDAR casts per second
  range    range detection per scan
  planner  planners on generated mazes
  stack    the whole stack through the real processes: real-time factor
  view     the live Foxglove view's cost: real-time factor with and without it

mazebot bench NAME --help shows the options of one."""


def cli(argv: list[str]) -> int:
    if argv[:1] in (["-h"], ["--help"]):
        print(HELP)
        return 0
    if not argv or argv[0] not in BENCHES:
        print(USAGE, file=sys.stderr)
        return 2
    return int(importlib.import_module(BENCHES[argv[0]]).cli(argv[1:]) or 0)
