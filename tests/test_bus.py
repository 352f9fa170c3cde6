"""The bus through a real router: every registered topic crosses from one process to another
decoded; malformed payloads are counted and dropped; liveliness and latched state work."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import msgspec
import pytest

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.maze import Maze
from mazebot.common.messages import (
    Event,
    LaserScan,
    Odometry,
    Plan,
    RecorderAck,
    VelocityCommand,
)
from tests.helpers import free_port, mazebot_cmd, start_process


def sample(topic: T.Topic, stamp: int) -> object:
    m = Maze.empty(2, 2)
    return {
        "odom": Odometry(stamp_ns=stamp, x_m=0.5, y_m=0.5, yaw_rad=0.0),
        "scan": LaserScan(stamp_ns=stamp, angle_min_rad=0.0, angle_increment_rad=0.5,
                          range_min_m=0.12, range_max_m=3.5, ranges_m=[1.0, 2.0]),
        "obstacles": m.to_wallmap(stamp_ns=stamp, version=1),
        "planner": Plan(stamp_ns=stamp, status="exploring", path=[(0, 0)], next_x_m=0.5,
                        next_y_m=0.5, planner="seed"),
        "cmd_vel": VelocityCommand(stamp_ns=stamp, linear_mps=0.1, angular_radps=0.0),
        # Sent by the "pytest" session: an event says who sent it, and the key must agree.
        "events": Event(stamp_ns=stamp, kind="info", source="pytest", message="hello"),
        "recorder_ack": RecorderAck(stamp_ns=stamp),
    }[topic.name]


@pytest.mark.system
@pytest.mark.timeout(60)
def test_every_topic_crosses_processes_and_malformed_payloads_are_dropped(
        router: str, bus: Bus, tmp_path: Path) -> None:
    probe = start_process("probe", [sys.executable, "-m", "tests.bus_probe", "--connect",
                                    router, "--namespace", "test"], log_dir=tmp_path)
    try:
        probe.wait_for_line("probe ready", timeout_s=20)
        assert not bus.wait_alive(["probe"], timeout_s=10), "probe liveliness token"
        for topic in T.TOPICS:
            pub = bus.publisher(topic)
            pub.put(sample(topic, 1))
            probe.wait_for_line(f"RECV {topic.name} {topic.type.__name__} stamp=1 rejected=0",
                                timeout_s=10)
            pub.put_raw(b'{"stamp_ns": "not a number"}')
            pub.put_raw(b"\xff\x00 garbage")
            pub.put(sample(topic, 2))
            probe.wait_for_line(f"RECV {topic.name} {topic.type.__name__} stamp=2 rejected=2",
                                timeout_s=10)
    finally:
        code = probe.stop()
    log = probe.log_text()
    assert code == 0, log
    assert "probe stopped" in log
    for topic in T.TOPICS:
        assert f"dropped malformed {topic.type.__name__} on test/{topic.suffix}" in log


@pytest.mark.system
@pytest.mark.timeout(60)
def test_latched_state_and_liveliness(bus_config: BusConfig) -> None:
    maze = Maze.empty(3, 3, fill=0, boundary=1, name="m")
    with Bus(bus_config, "server") as server, Bus(bus_config, "client") as client:
        assert client.fetch(T.MAZE, timeout_s=0.5) is None  # nobody serves it yet
        server.serve(T.MAZE, lambda: maze.to_info())
        server.declare_alive()
        assert not client.wait_alive(["server"], timeout_s=10), "server liveliness token"
        info = client.fetch(T.MAZE, timeout_s=5)
        assert info is not None and Maze.from_info(info).name == "m"
        assert "server" in client.alive_services()
    with Bus(bus_config, "after") as after:
        assert after.wait_alive(["server"], timeout_s=0.5) == {"server"}


@pytest.mark.system
@pytest.mark.timeout(60)
def test_client_started_before_the_router_connects_once_it_is_up(tmp_path: Path) -> None:
    """Start order does not matter: a client process started before the router retries,
    connects once the router is up, and then receives."""
    from tests.helpers import free_port, mazebot_cmd

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    probe = start_process("probe", [sys.executable, "-m", "tests.bus_probe", "--connect",
                                    endpoint, "--namespace", "late"], log_dir=tmp_path)
    router = None
    try:
        assert probe.popen.poll() is None, "client must keep retrying, not exit"
        router = start_process("router", mazebot_cmd("router", "--listen", endpoint),
                               log_dir=tmp_path)
        router.wait_for_line("router ready", timeout_s=20)
        probe.wait_for_line("probe ready", timeout_s=20)
        with Bus(BusConfig(connect=[endpoint], namespace="late"), "pytest") as late:
            assert not late.wait_alive(["probe"], timeout_s=15), "probe liveliness token"
            late.publisher(T.EVENTS).put(sample(T.EVENTS, 7))  # type: ignore[arg-type]
            probe.wait_for_line("RECV events Event stamp=7 rejected=0", timeout_s=10)
    finally:
        assert probe.stop() == 0, probe.log_text()
        if router is not None:
            assert router.stop() == 0, router.log_text()


@pytest.mark.system
@pytest.mark.timeout(60)
def test_each_session_joins_as_its_own_identity(bus: Bus, bus_config: BusConfig,
                                                 secrets: Path) -> None:
    """A session named after a service takes that identity's credentials (from
    $MAZEBOT_SECRETS, or from a folder given as its credentials) and gets only its rights
    on the test router: the controller's odom is dropped, its cmd_vel goes through."""
    import queue

    from tests.helpers import get_from

    seen: queue.Queue[tuple[str, bytes]] = queue.Queue()
    bus.subscribe_raw("test/**", lambda key, data, _ts: seen.put((key, data)))
    bus.declare_alive()
    by_folder = msgspec.structs.replace(bus_config, credentials=str(secrets))
    for cfg in (bus_config, by_folder):
        with Bus(cfg, "controller") as ctl:
            assert not ctl.wait_alive(["pytest"], timeout_s=10), "the test's token"
            ctl.session.put("test/odom", b"forged")
            ctl.session.put("test/cmd_vel", b"allowed")
            # One session's samples arrive in order: the forged odom, had it passed, first.
            assert get_from(seen, timeout_s=10, what="the controller's cmd_vel") \
                == ("test/cmd_vel", b"allowed")


def publish_odom_and_plans(bus: Bus, n: int) -> float:
    """Odometry and a plan stamped 1..n, as fast as they go; the seconds it took."""
    odom, plan = bus.publisher(T.ODOM), bus.publisher(T.PLANNER)
    t0 = time.monotonic()
    for k in range(1, n + 1):
        odom.put(sample(T.ODOM, k))
        plan.put(sample(T.PLANNER, k))
    return time.monotonic() - t0


@pytest.mark.system
@pytest.mark.timeout(60)
def test_a_rate_limited_key_is_sampled_inside_zenoh_and_the_others_arrive_in_full(
        bus: Bus, bus_config: BusConfig) -> None:
    """What the live view relies on: ``max_rate_hz`` thins one key before any Python runs
    and leaves every other key alone."""
    odom_key, plan_key = T.ODOM.key(bus_config.namespace), T.PLANNER.key(bus_config.namespace)
    n, hz = 200, 5.0
    got: list[tuple[str, bytes]] = []
    last_plan = threading.Event()
    with Bus(bus_config, "sampled", max_rate_hz={odom_key: hz}) as sampled:
        def on_sample(key: str, data: bytes, _ts: int | None) -> None:
            got.append((key, data))
            if key == plan_key and msgspec.json.decode(data)["stamp_ns"] == n:
                last_plan.set()

        sampled.subscribe_raw(T.all_topics_key(bus_config.namespace), on_sample)
        sampled.declare_alive()  # after its subscription: seen once the router has both
        assert not bus.wait_alive(["sampled"], timeout_s=10), "the sampled session's token"
        elapsed = publish_odom_and_plans(bus, n)
        assert last_plan.wait(10), "the last plan at the rate-limited session"
    odoms = [k for k, _ in got if k == odom_key]
    plans = [k for k, _ in got if k == plan_key]
    assert len(plans) == n
    # zenoh passes the first sample and then at most one per 1/hz seconds.
    assert 1 <= len(odoms) <= 2 + elapsed * hz, (len(odoms), elapsed)


@pytest.mark.system
@pytest.mark.timeout(60)
def test_the_router_thins_keys_for_its_sampled_socket_only(tmp_path: Path) -> None:
    """``mazebot router --sampled-socket``: a client on the socket (the live view)
    authenticates and gets the sampled key thinned by the router; a TCP client on the same
    router gets every sample."""
    tcp, sock = f"tcp/127.0.0.1:{free_port()}", tmp_path / "view.sock"
    odom_key = T.ODOM.key("test")
    proc = start_process("router", mazebot_cmd(
        "router", "--listen", tcp, "--sampled-socket", str(sock), "--sample", f"{odom_key}=5"),
        log_dir=tmp_path)
    try:
        proc.wait_for_line("router ready", timeout_s=20)
        n = 200
        counts: dict[str, list[str]] = {"socket": [], "tcp": []}
        done = {name: threading.Event() for name in counts}
        cfgs = {"socket": BusConfig(connect=[f"unixsock-stream/{sock}"], namespace="test"),
                "tcp": BusConfig(connect=[tcp], namespace="test")}
        with Bus(cfgs["tcp"], "pytest") as pub, Bus(cfgs["socket"], "viewer") as viewer, \
                Bus(cfgs["tcp"], "listener") as listener:
            for name, b in (("socket", viewer), ("tcp", listener)):
                def on_sample(key: str, data: bytes, _ts: int | None, name: str = name) -> None:
                    counts[name].append(key)
                    if key.endswith("/planner") and msgspec.json.decode(data)["stamp_ns"] == n:
                        done[name].set()

                b.subscribe_raw("test/**", on_sample)
                b.declare_alive()
            assert not pub.wait_alive(["viewer", "listener"], timeout_s=10), "both tokens"
            elapsed = publish_odom_and_plans(pub, n)
            for name, ev in done.items():
                assert ev.wait(10), f"the last plan at the {name} client"
    finally:
        assert proc.stop() == 0, proc.log_text()[-2000:]
    for name, keys in counts.items():
        assert keys.count(T.PLANNER.key("test")) == n, name
    assert counts["tcp"].count(odom_key) == n
    assert 1 <= counts["socket"].count(odom_key) <= 2 + elapsed * 5
