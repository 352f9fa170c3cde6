"""``mazebot up``: one robot's stack (services.launch.supervise), or a fleet's with
``--robots N`` (services.launch.fleetzenoh), under a daemonised supervisord."""

from __future__ import annotations

from .fleetzenoh import up_fleet
from .supervise import up_parser, up_single


def cli(argv: list[str]) -> int:
    a = up_parser().parse_args(argv)
    if a.robots is not None or a.starts is not None:
        return up_fleet(a)
    return up_single(a)
