"""Fixtures: a real zenoh router on a free loopback port, bus sessions and service processes
connected to it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from mazebot.common.bus import Bus, BusConfig

from tests.helpers import Proc, free_port, mazebot_cmd, start_process


@pytest.fixture
def router(tmp_path: Path) -> Iterator[str]:
    """A real zenoh router (``mazebot router``) on 127.0.0.1:<free port>, multicast and
    gossip off; yields its endpoint and stops it cleanly (exit code checked)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_process("router", mazebot_cmd("router", "--listen", endpoint),
                         log_dir=tmp_path)
    proc.wait_for_line("router ready", timeout_s=20)
    yield endpoint
    code = proc.stop()
    assert code == 0, f"router exited {code}:\n{proc.log_text()[-2000:]}"


@pytest.fixture
def bus_config(router: str) -> BusConfig:
    return BusConfig(connect=[router], namespace="test")


@pytest.fixture
def bus(bus_config: BusConfig) -> Iterator[Bus]:
    with Bus(bus_config, "pytest") as b:
        yield b


@pytest.fixture
def service(tmp_path: Path, router: str) -> Iterator[object]:
    """Start service processes connected to the test router: ``service("planner", *args)``.
    Each is stopped with SIGINT (escalating) at the end of the test."""
    procs: list[Proc] = []

    def start(name: str, *args: str, ns: str = "test") -> Proc:
        p = start_process(f"{name}-{len(procs)}",
                          mazebot_cmd(name, "--connect", router, "--namespace", ns, *args),
                          log_dir=tmp_path)
        procs.append(p)
        return p

    yield start
    for p in reversed(procs):
        p.stop()
