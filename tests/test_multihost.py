"""Multi-host: the simulator on one host and the other services on a second, each host with
its own router, the routers joined over a veth pair between two network namespaces, over
mutual TLS with the deployment's certificates and the access-control list on both routers."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from mazebot.common.recording import read_bag
from mazebot.common.security import SECRETS_ENV
from tests.helpers import free_port, python_env

pytestmark = pytest.mark.system


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=20)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str, str, str]]:
    """Two network namespaces joined by a veth pair; yields (ns_a, ns_b, addr_a, addr_b)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 to create network namespaces")
    tag = f"{os.getpid() % 100000}"
    ns_a, ns_b = f"mzbot-a{tag}", f"mzbot-b{tag}"
    va, vb = f"mza{tag}", f"mzb{tag}"
    addr_a, addr_b = "10.203.77.1", "10.203.77.2"  # only inside these two namespaces
    try:
        _ip("netns", "add", ns_a)
    except subprocess.CalledProcessError as e:
        pytest.skip(f"cannot create a network namespace here: {e.stderr!r}")
    try:
        _ip("netns", "add", ns_b)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", va, "netns", ns_a)
        _ip("link", "set", vb, "netns", ns_b)
        for ns, dev, addr in ((ns_a, va, addr_a), (ns_b, vb, addr_b)):
            _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield ns_a, ns_b, addr_a, addr_b
    finally:
        for ns in (ns_a, ns_b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)


def _in(ns: str, *cmd: str, timeout: float,
        secrets: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = python_env()
    if secrets is not None:  # the deployment's, not the test worker's
        env[SECRETS_ENV] = str(secrets)
    return subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-m", *cmd],
                          capture_output=True, text=True, env=env, timeout=timeout)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sim_on_one_host_the_rest_on_another_reach_the_goal(
        two_hosts: tuple[str, str, str, str], tmp_path: Path) -> None:
    ns_a, ns_b, addr_a, _ = two_hosts
    port_a, port_b, port_tls = free_port(), free_port(), free_port()
    # The deployment's secrets, made once and shared by both hosts: a CA, a certificate per
    # host (the robot's valid for its address), credentials per identity, the ACL.
    secrets = tmp_path / "secrets"
    made = subprocess.run([sys.executable, "-m", "mazebot.common.cli", "certs", "--out",
                           str(secrets), "--names", "robot", "workstation",
                           "--san", f"robot={addr_a}"],
                          capture_output=True, text=True, env=python_env(), timeout=60)
    assert made.returncode == 0, made.stderr
    # A short corridor: the test is about crossing hosts, not about exploring a maze.
    maze = tmp_path / "corridor.txt"
    maze.write_text("o---o---o---o\n| S       G |\no---o---o---o\n")
    robot = tmp_path / "robot.toml"
    robot.write_text(
        f'router = "tcp/127.0.0.1:{port_a}"\nlisten = ["tls/{addr_a}:{port_tls}"]\n'
        f'router_config = "deploy/zenoh/robot.json5"\n'
        f'secrets = "{secrets}"\nhost = "robot"\n'
        f'maze = "{maze}"\nservices = ["router", "sim"]\n'
        'await_services = ["range_detect", "planner", "controller", "recorder", "watch"]\n')
    workstation = tmp_path / "workstation.toml"
    workstation.write_text(
        f'router = "tcp/127.0.0.1:{port_b}"\nrouter_config = "deploy/zenoh/workstation.json5"\n'
        f'secrets = "{secrets}"\nhost = "workstation"\n'
        f'maze = "{maze}"\n'
        f'connect = ["tls/{addr_a}:{port_tls}"]\n'
        'services = ["router", "recorder", "range_detect", "planner", "controller"]\n')
    # The robot's router listens beyond loopback: never without TLS.
    plain = tmp_path / "plain.toml"
    plain.write_text(robot.read_text().replace(f"tls/{addr_a}", f"tcp/{addr_a}"))
    refused = _in(ns_a, "mazebot.common.cli", "up", "--config", str(plain), "--run-dir",
                  str(tmp_path / "plain"), timeout=60)
    assert refused.returncode == 2 and "without TLS" in refused.stderr, refused.stderr
    run_a, run_b = tmp_path / "robot", tmp_path / "workstation"
    up = []
    try:
        for ns, conf, run_dir in ((ns_a, robot, run_a), (ns_b, workstation, run_b)):
            r = _in(ns, "mazebot.common.cli", "up", "--config", str(conf), "--run-dir",
                    str(run_dir), timeout=90)
            assert r.returncode == 0, f"mazebot up in {ns}: {r.stdout}{r.stderr}"
            up.append((ns, run_dir))
        # The robot host's simulator is seen across the two routers once their TLS link is
        # up and every token has crossed it: status again until then (at most 10 times).
        # ... and the robot host's run monitor (mazebot up --until goal, the default).
        everyone = ("alive on the bus (bot): controller, planner, range_detect, recorder, run, "
                    "sim")
        for _ in range(10):
            st = _in(ns_b, "mazebot.common.cli", "status", "--run-dir", str(run_b),
                     "--config", str(workstation), timeout=60)
            assert st.returncode == 0, st.stdout + st.stderr
            if everyone in st.stdout:
                break
        for name in ("router", "recorder", "range_detect", "planner", "controller"):
            assert re.search(rf"^{name}\s+RUNNING", st.stdout, re.M), st.stdout
        assert everyone in st.stdout, st.stdout
        w = _in(ns_b, "mazebot.services.launch.watch", "--connect", f"tcp/127.0.0.1:{port_b}",
                "--timeout", "200", timeout=230, secrets=secrets)
        assert w.returncode == 0, f"watch on the workstation:\n{w.stdout}{w.stderr}"
        assert "goal_reached" in w.stdout
    finally:
        for ns, run_dir in reversed(up):
            d = _in(ns, "mazebot.common.cli", "down", "--run-dir", str(run_dir), timeout=90)
            assert d.returncode == 0, d.stdout + d.stderr
    # The workstation's recorder saw the robot host's messages across the routers.
    bag = read_bag(run_b / "run.mcap")
    counts: dict[str, int] = {}
    for m in bag.messages:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    # Two cells of driving: about 100 ticks, each with its odometry and command.
    assert counts.get("bot/odom", 0) > 50 and counts.get("bot/cmd_vel", 0) > 50, counts
    sim_log = (run_a / "logs" / "sim.log").read_text()
    assert "0 collisions" in sim_log, sim_log
