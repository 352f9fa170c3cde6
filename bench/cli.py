"""``mazebot bench NAME``: benchmarks that print figures (docs/performance.md).

Each benchmark is imported only when it runs, so ``mazebot bench --help`` imports none.
"""

from __future__ import annotations

import sys

from mazebot.common.cli import call, listing

#: name -> (module, function, summary). Functions take argv (list[str]) and return an exit
#: code.
BENCHES: dict[str, tuple[str, str, str]] = {
    "sim": ("mazebot.sim.bench", "cli", "simulator steps and LIDAR casts per second"),
    "range": ("mazebot.services.range_detect.bench", "cli", "range detection per scan"),
    "planner": ("mazebot.bench.planner", "cli", "planners on generated mazes"),
    "explorer_speed": ("mazebot.bench.explorer_speed", "main",
                       "grid competition runs per second in one process (a sweep's unit)"),
    "sweep": ("mazebot.bench.sweep", "main",
              "the sweep engine: runs/s per job, --jobs 2 and Dask against one job, physics"),
    "stack": ("mazebot.bench.stack", "cli",
              "the whole stack through the real processes: real-time factor"),
    "view": ("mazebot.bench.view", "cli",
             "the live Foxglove view's cost: real-time factor with and without it"),
    "ceiling": ("mazebot.bench.ceiling", "main",
                "the stack's ceiling: real-time factor and latency with stub services"),
    "competition_bounds": ("mazebot.bench.competition_bounds", "main",
                           "what a competition run's choices are worth: true-maze rollouts"),
    "lifecycle": ("mazebot.bench.lifecycle", "main",
                  "signal to exit while connecting, failing starts, mazebot down"),
    "recorder_throughput": ("mazebot.bench.recorder_throughput", "main",
                            "messages per second recorded without loss, MB per minute"),
    "fleet": ("mazebot.bench.fleet", "main",
              "a fleet in physics: contacts, collisions, rounds, a planner killed mid-run"),
    "security": ("mazebot.bench.security", "main",
                 "what the access-control list costs, and a hijacked run"),
}

USAGE = "usage: mazebot bench NAME [ARGS...]"
HELP = "\n".join([USAGE, "", "Benchmarks that print figures:", *listing(BENCHES),
                  "", "mazebot bench NAME --help shows the options of one."])


def cli(argv: list[str]) -> int:
    if argv[:1] in (["-h"], ["--help"]):
        print(HELP)
        return 0
    if not argv or argv[0] not in BENCHES:
        print(f"{USAGE}\nNAME: {', '.join(BENCHES)}", file=sys.stderr)
        return 2
    module, func, _ = BENCHES[argv[0]]
    return call(module, func, argv[1:])
