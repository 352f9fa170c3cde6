"""What every service process shares: the bus flags, config loading, the lifecycle."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from .bus import BusConfig, configure_logging
from .config import deploy_path, load_config, override
from .errors import MazebotError

T = TypeVar("T")


def add_bus_args(p: argparse.ArgumentParser) -> None:
    """The flags every service takes to join the bus."""
    g = p.add_argument_group("bus")
    g.add_argument("--bus-config", type=Path, default=None,
                   help="bus TOML (default deploy/bus.toml)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (peer mode)")
    # --bus-mode, not --mode: services use --mode for lockstep|realtime.
    g.add_argument("--bus-mode", dest="bus_mode", choices=("client", "peer"), default=None,
                   help="zenoh session mode (default client of a router)")
    g.add_argument("--namespace", "--ns", default=None, help="robot namespace (default bot)")
    g.add_argument("--credentials", type=Path, default=None, metavar="FILE",
                   help="this service's credentials file (<identity>.cred, docs/security.md; "
                        "default: its file in $MAZEBOT_SECRETS)")
    g.add_argument("--log-level", default="INFO")


def add_mode_args(p: argparse.ArgumentParser) -> None:
    """The time mode every service takes: ``--mode lockstep|realtime``, with the shortcuts
    ``--lockstep`` and ``--realtime``; unset keeps the service's config value."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--mode", dest="time_mode", choices=("lockstep", "realtime"), default=None,
                   help="lockstep: answer each tick once, in step with the simulator; "
                        "realtime: answer each odom with the latest inputs")
    g.add_argument("--lockstep", dest="time_mode", action="store_const", const="lockstep",
                   help="same as --mode lockstep")
    g.add_argument("--realtime", dest="time_mode", action="store_const", const="realtime",
                   help="same as --mode realtime")


def lockstep_flag(args: argparse.Namespace) -> bool | None:
    """``--mode`` as a config value: True for lockstep, False for realtime, None if unset."""
    mode = getattr(args, "time_mode", None)
    return None if mode is None else mode == "lockstep"


def bus_config(args: argparse.Namespace) -> BusConfig:
    path = args.bus_config or deploy_path("bus.toml")
    cfg = load_config(path, BusConfig) if path.exists() else BusConfig()
    creds = getattr(args, "credentials", None)
    return override(cfg, source="command line", connect=args.connect, listen=args.listen,
                    mode=args.bus_mode, namespace=args.namespace,
                    credentials=None if creds is None else str(creds))


def service_config(path: Path | None, default_name: str, typ: type[T]) -> T:
    """A service's typed config from ``path`` or ``deploy/<default_name>``."""
    p = path or deploy_path(default_name)
    return load_config(p, typ)


def run_cli(prog: str, main: Callable[[argparse.Namespace], int],
            parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    """Parse flags, set up logging, run ``main``; a MazebotError becomes a clear message and
    exit code 2."""
    args = parser.parse_args(argv)
    configure_logging(getattr(args, "log_level", "INFO"))
    try:
        return int(main(args) or 0)
    except MazebotError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2


def lower_priority(increment: int) -> None:
    """Add ``increment`` to this process's nice value (0: nothing), for a program off the
    tick's path. Call it before any thread starts: on Linux the nice value is a thread's,
    and threads created afterwards (zenoh's, a server's) inherit it."""
    if increment:
        os.nice(increment)
