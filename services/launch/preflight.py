"""Checks made before anything of a stack starts (``mazebot run``, ``mazebot up``): the maze
file within the simulator's limits, the flags' numbers, the router's port free. Each failure
is one :class:`~mazebot.common.errors.ConfigError` line naming the flag or file, so the
command exits 2 with nothing started (docs/lifecycle.md)."""

from __future__ import annotations

import errno
import math
import socket
from pathlib import Path

from mazebot.common.errors import ConfigError
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.sim.config import check_maze_size

#: Endpoint protocols whose port can be tried with a socket of that kind before a router is
#: started on it (others, e.g. unixsock-stream, are left to the router).
STREAM_PROTOCOLS = ("tcp", "tls", "ws")
DATAGRAM_PROTOCOLS = ("udp", "quic")


def check_maze(path: Path, *, what: str) -> Maze:
    """The maze at ``path``, readable and within the simulator's limits (an unsolvable maze
    is accepted: the run ends with no_path)."""
    maze = load_maze(path, check_reachable=False)
    check_maze_size(maze.width, maze.height, source=f"{what} {path}")
    return maze


def check_seconds(value: float, *, what: str) -> float:
    """A duration given by the user: a finite number of seconds above 0."""
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{what}: expected a finite number of seconds > 0, got {value:g}")
    return value


def parse_endpoint(endpoint: str, *, what: str) -> tuple[str, str, int]:
    """``(protocol, host, port)`` of a zenoh endpoint ``proto/host:port`` (IPv6 hosts in
    brackets; ``?`` or ``#`` options after it are ignored)."""
    proto, sep, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    host, colon, port = address.rpartition(":")
    if not sep or not proto or not colon or not host or not port.isdigit() \
            or not 0 < int(port) < 65536:
        raise ConfigError(f"{what} {endpoint!r}: expected PROTOCOL/HOST:PORT, e.g. "
                          "tcp/127.0.0.1:7447")
    return proto, host.strip("[]"), int(port)


def check_listen_free(endpoint: str, *, what: str) -> None:
    """Refuse an endpoint a router could not listen on: its port already in use (another
    stack's router, or anything else) or its address not one of this host's. Tried by
    binding a socket of the same kind (for TCP with address reuse, so connections of an
    earlier router still closing do not count) and closing it at once."""
    proto, host, port = parse_endpoint(endpoint, what=what)
    if proto in STREAM_PROTOCOLS:
        kind = socket.SOCK_STREAM
    elif proto in DATAGRAM_PROTOCOLS:
        kind = socket.SOCK_DGRAM  # no address reuse: two UDP sockets could share the port
    else:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=kind)
    except socket.gaierror as e:
        raise ConfigError(f"{what} {endpoint}: cannot resolve {host!r}: {e.strerror}") from e
    for family, socktype, sockproto, _, addr in infos[:1]:
        with socket.socket(family, socktype, sockproto) as s:
            if kind == socket.SOCK_STREAM:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(addr)
                if kind == socket.SOCK_STREAM:
                    s.listen(1)
            except OSError as e:
                why = ("the port is in use (another stack's router?)"
                       if e.errno == errno.EADDRINUSE else e.strerror)
                raise ConfigError(f"{what} {endpoint}: cannot listen there: {why}") from e
