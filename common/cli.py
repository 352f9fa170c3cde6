"""The ``mazebot`` command: one entry point, each subcommand in the module that owns it.

Subcommands are imported lazily so ``mazebot maze show`` does not import pybullet.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Mapping

from .pipeline import PIPELINE

#: subcommand -> (module, function, summary). Functions take argv (list[str]) and return an
#: exit code. The tools are listed here; each service of the pipeline is a command of its
#: own name (common.pipeline), added below.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("mazebot.services.launch.run", "cli", "run the whole stack on a maze (the main job)"),
    "up": ("mazebot.services.launch.upcli", "cli", "start the stack under supervisord"),
    "status": ("mazebot.services.launch.supervise", "cli_status",
               "supervisor states and live services"),
    "down": ("mazebot.services.launch.supervise", "cli_down", "stop the stack"),
    "monitor": ("mazebot.services.launch.attached", "cli",
                "follow a stack mazebot up started, and end it with its run (its program)"),
    "certs": ("mazebot.common.security", "cli_certs",
              "a deployment's secrets: CA, host certificates, credentials, ACL"),
    "maze": ("mazebot.common.mazecli", "cli", "show or generate maze files"),
    "explore": ("mazebot.services.planner.explorecli", "cli",
                "grid-level exploration without physics"),
    "bag": ("mazebot.services.recorder.baginfo", "cli",
            "inspect a recorded MCAP (bag info); bag export --ros2: a rosbag2 bag; bag "
            "reindex: complete a killed recorder's rosbag2 bag"),
    "replay": ("mazebot.services.recorder.replay", "cli", "replay a recording onto the bus"),
    "plot": ("mazebot.services.controller.plot", "cli", "plots from a recorded run (plot pid)"),
    "sweep": ("mazebot.sweeps.cli", "cli",
              "run planners over many mazes, grid or physics, local cores or Dask"),
    "bench": ("mazebot.bench.cli", "cli",
              "benchmarks that print figures (mazebot bench --help lists them)"),
    "topic": ("mazebot.services.introspect", "cli",
              "bus introspection: topic list, echo, hz (like ros2 topic)"),
    "ros2": ("mazebot.services.ros2.bridge", "cli",
             "bridge to ROS 2: observe the run, or drive a ROS 2 robot (docs/ros2.md)"),
    "fleet": ("mazebot.services.launch.fleetzenoh", "cli",
              "a fleet's programs (fleet sim, planner, recorder) and fleet replay"),
}

COMMANDS.update({s.name: (s.module, "cli", s.summary) for s in PIPELINE if s.command})

#: ``mazebot <command> <sub> ...`` handled by another module than the command's.
SUBCOMMANDS: dict[tuple[str, str], tuple[str, str]] = {
    ("bag", "export"): ("mazebot.services.ros2.bag", "cli"),
    ("bag", "reindex"): ("mazebot.services.ros2.bag", "reindex_cli"),
    ("fleet", "sim"): ("mazebot.sim.fleetnode", "cli"),
    ("fleet", "planner"): ("mazebot.services.planner.fleetnode", "cli"),
    ("fleet", "recorder"): ("mazebot.services.recorder.fleetrec", "cli"),
    ("fleet", "replay"): ("mazebot.services.recorder.fleetreplay", "cli"),
    ("fleet", "monitor"): ("mazebot.services.launch.fleetzenoh", "monitor_cli"),
}


def version() -> str:
    """The installed distribution's version."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("mazebot")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "0+unknown"


def listing(table: Mapping[str, tuple[str, str, str]]) -> list[str]:
    """A command table's lines for a help text: each name and its summary, aligned."""
    width = max(map(len, table))
    return [f"  {name:<{width}}  {summary}" for name, (_, _, summary) in table.items()]


def call(module: str, func: str, argv: list[str]) -> int:
    """Run a table's entry: import ``module`` (only now) and call ``func(argv)``."""
    return int(getattr(importlib.import_module(module), func)(argv) or 0)


def usage() -> str:
    lines = ["usage: mazebot [--version] COMMAND [ARGS...]", "", "commands:"]
    lines += listing(COMMANDS)
    lines += ["", "mazebot COMMAND --help shows the options of one command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(usage(), file=sys.stderr)
        return 2
    if args[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    if args[0] in ("-V", "--version"):
        print(f"mazebot {version()}")
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"mazebot: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    from .helptext import install

    install()  # the commands' --help without reST markup
    module, func, _ = COMMANDS[name]
    if rest and (name, rest[0]) in SUBCOMMANDS:  # e.g. bag export: rosbag2 (services/ros2)
        (module, func), rest = SUBCOMMANDS[(name, rest[0])], rest[1:]
    from .pipes import quiet_broken_pipe

    # `mazebot ... | head`: the reader leaving is no error.
    try:
        return quiet_broken_pipe(lambda: call(module, func, rest))
    except KeyboardInterrupt as e:  # Ctrl-C before a command's own handler, or a forced stop
        print(f"mazebot {name}: interrupted{f' ({e})' if str(e) else ''}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
