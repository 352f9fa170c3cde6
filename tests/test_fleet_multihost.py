"""A fleet across two hosts: the world and robot 1's services on one, robot 2's services on
the other, each host with its own router, the routers joined over mutual TLS through a veth
pair between two network namespaces, each enforcing the fleet's access-control list."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers import Proc, free_port, python_env, start_process
from tests.test_multihost import two_hosts  # noqa: F401 - the fixture

pytestmark = pytest.mark.system

ROBOTS = "bot1,bot2"
STARTS = "0,0;1,0"


def _cli(ns: str, *args: str) -> list[str]:
    return ["ip", "netns", "exec", ns, sys.executable, "-m", "mazebot.common.cli", *args]


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.stop()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_robots_services_on_two_hosts_map_the_maze_together(
        two_hosts: tuple[str, str, str, str], tmp_path: Path,  # noqa: F811
        procs: list[Proc]) -> None:
    ns_a, ns_b, addr_a, _ = two_hosts
    port_a, port_b, port_tls = free_port(), free_port(), free_port()
    secrets = tmp_path / "secrets"
    made = subprocess.run([sys.executable, "-m", "mazebot.common.cli", "certs", "--out",
                           str(secrets), "--names", "robot", "workstation",
                           "--san", f"robot={addr_a}", "--robots", ROBOTS],
                          capture_output=True, text=True, env=python_env(), timeout=60)
    assert made.returncode == 0, made.stderr
    maze = tmp_path / "maze.txt"
    maze.write_text("o---o---o---o\n|         G |\no   o---o   o\n| S         |\n"
                    "o---o---o---o\n")
    logs = tmp_path / "logs"
    logs.mkdir()

    def start(name: str, ns: str, *args: str) -> Proc:
        p = start_process(name, _cli(ns, *args), log_dir=logs)
        procs.append(p)
        return p

    def bus(port: int, robot: str, identity: str) -> list[str]:
        return ["--connect", f"tcp/127.0.0.1:{port}", "--namespace", robot,
                "--credentials", str(secrets / f"{identity}.cred")]

    start("router-robot", ns_a, "router", "--config", "deploy/zenoh/robot.json5",
          "--listen", f"tcp/127.0.0.1:{port_a}", "--listen", f"tls/{addr_a}:{port_tls}",
          "--secrets", str(secrets), "--name", "robot").wait_for_line("router ready",
                                                                      timeout_s=30)
    start("router-workstation", ns_b, "router", "--config", "deploy/zenoh/workstation.json5",
          "--listen", f"tcp/127.0.0.1:{port_b}", "--connect", f"tls/{addr_a}:{port_tls}",
          "--secrets", str(secrets), "--name", "workstation").wait_for_line(
        "router ready", timeout_s=30)
    hosts = {"bot1": (ns_a, port_a), "bot2": (ns_b, port_b)}
    planners: dict[str, Proc] = {}
    for robot, (ns, port) in hosts.items():
        start(f"{robot}-range_detect", ns, "range_detect",
              *bus(port, robot, f"{robot}-range_detect"), "--maze", str(maze),
              "--sensing", "lidar", "--mode", "lockstep")
        start(f"{robot}-controller", ns, "controller",
              *bus(port, robot, f"{robot}-controller"), "--mode", "lockstep")
        planners[robot] = start(
            f"{robot}-planner", ns, "fleet", "planner",
            *bus(port, robot, f"{robot}-planner"), "--robot", robot, "--robots", ROBOTS,
            "--starts", STARTS, "--maze", str(maze), "--task", "map",
            "--out", str(tmp_path / f"fleet-{robot}.json"))
    sim = start("sim", ns_a, "fleet", "sim", *bus(port_a, "bot1", "sim"),
                "--maze", str(maze), "--robots", ROBOTS, "--starts", STARTS,
                "--summary", str(tmp_path / "fleet-sim.json"))
    # Robot 2's planner, on the other host, announces the fleet's outcome: its replica took
    # the same decisions as robot 1's from inputs that crossed the routers.
    for robot, p in planners.items():
        line = p.wait_for_line("fleet: ", timeout_s=200)
        assert "fleet: done" in line, (robot, line)
    assert sim.stop() == 0, sim.log_text()[-2000:]
    for p in planners.values():
        assert p.stop() == 0, p.log_text()[-2000:]
    counters = json.loads((tmp_path / "fleet-sim.json").read_text())
    assert counters["robot_contacts"] == [0, 0] and counters["collisions"] == [0, 0], counters
    one, two = (json.loads((tmp_path / f"fleet-{r}.json").read_text()) for r in hosts)
    assert one["status"] == two["status"] == "done"
    assert one["fleet"] == two["fleet"], "both replicas, one per host, decided alike"
    assert one["fleet"]["known_edges"] == one["fleet"]["reachable_edges"]
