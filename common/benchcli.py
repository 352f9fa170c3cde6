"""``mazebot bench sim|range|planner``: benchmarks that print figures."""

from __future__ import annotations

import importlib
import sys

BENCHES = {
    "sim": "mazebot.sim.bench",
    "range": "mazebot.services.range_detect.bench",
    "planner": "mazebot.services.planner.bench",
    "stack": "mazebot.services.launch.bench",
}


def cli(argv: list[str]) -> int:
    if not argv or argv[0] not in BENCHES:
        print(f"usage: mazebot bench {{{','.join(BENCHES)}}} [ARGS...]", file=sys.stderr)
        return 2
    return int(importlib.import_module(BENCHES[argv[0]]).cli(argv[1:]) or 0)
