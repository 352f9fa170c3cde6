"""Fixtures: a real zenoh router on a free loopback port, bus sessions and service processes
connected to it.

Every test router authenticates and enforces the access-control list, as in production:
one secrets folder per test worker (credentials for every identity, an ACL for any
one-chunk namespace), named by $MAZEBOT_SECRETS so that routers, services and tools started
by a test take their own identity's credentials from it. Sessions with a name of no
identity (``pytest``, ``probe``, ...) join as ``pytest``, allowed everything: a test driver
plays any service."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from mazebot.common import security as S
from mazebot.common.bus import Bus, BusConfig
from tests.helpers import Proc, free_port, mazebot_cmd, start_process


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--slow", action="store_true",
                     help="also run the tests marked slow (whole stacks of processes under "
                          "supervisord, long physics runs: a few minutes more; CI runs "
                          "them all)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The quick suite leaves the tests marked slow out, unless asked for with --slow or
    chosen with a -m expression of one's own (``-m slow`` runs only them)."""
    if config.getoption("--slow") or config.getoption("markexpr"):
        return
    slow = [item for item in items if item.get_closest_marker("slow") is not None]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if item.get_closest_marker("slow") is None]


@pytest.fixture(scope="session", autouse=True)
def secrets(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """This worker's secrets folder, named by $MAZEBOT_SECRETS for the whole session."""
    folder = S.write_secrets(tmp_path_factory.mktemp("bus") / "secrets", namespace="*",
                             extra={"pytest": S.full_access()}, default="pytest")
    before = os.environ.get(S.SECRETS_ENV)
    os.environ[S.SECRETS_ENV] = str(folder)
    yield folder
    if before is None:
        os.environ.pop(S.SECRETS_ENV, None)
    else:
        os.environ[S.SECRETS_ENV] = before


@pytest.fixture
def router(tmp_path: Path) -> Iterator[str]:
    """A real zenoh router (``mazebot router``) on 127.0.0.1:<free port>, multicast and
    gossip off, authenticating with the worker's secrets and enforcing their ACL; yields its
    endpoint and stops it cleanly (exit code checked)."""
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
