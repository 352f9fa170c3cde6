"""A fleet's identities and access control (:func:`mazebot.common.security.fleet_roles`):
each robot's services put only under their own robot's namespace, each robot's planner hears
every robot (it is a replica of the fleet's decisions) and plans only for its own, the one
simulator speaks for every robot, through a real router (``mazebot router``) enforcing the
ACL that :func:`~mazebot.common.security.write_fleet_secrets` writes."""

from __future__ import annotations

import json
import queue
import re
import stat
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from mazebot.common import security as S
from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.errors import ConfigError
from mazebot.services.launch.fleetresult import ROBOT_SERVICES
from tests.helpers import free_port, get_from, mazebot_cmd, start_process

ROBOTS = ("bot1", "bot2")

Got = queue.Queue[tuple[str, bytes]]


# ----- the rules -------------------------------------------------------------------------
def test_each_robot_service_has_an_identity_confined_to_its_own_namespace() -> None:
    rules = S.fleet_roles(ROBOTS)
    # The per-robot services come from the table: the ones a fleet run starts from their
    # rows, and the planner (a replica of the fleet's decisions).
    per_robot = tuple(s.name for s in S.robot_services())
    assert per_robot == ("range_detect", "planner", "controller")
    assert set(ROBOT_SERVICES) < set(per_robot)
    assert set(rules) == {*(f"{r}-{s}" for r in ROBOTS for s in per_robot),
                          "sim", "recorder", "run", "observer", "router"}
    for robot in ROBOTS:
        for svc in per_robot:
            role = rules[f"{robot}-{svc}"]
            own = role.put + role.serve + role.fetch + role.tokens
            assert own and all(k.startswith(f"{robot}/") for k in own), (robot, svc, own)
            if svc != "planner":
                assert all(k.startswith(f"{robot}/") for k in role.receive), (robot, svc)
    assert rules["bot1-controller"].put == ("bot1/cmd_vel", "bot1/events/controller")
    # Each planner hears every robot's inputs and puts only its own robot's plan.
    assert rules["bot2-planner"].put == ("bot2/planner", "bot2/events/planner")
    assert set(rules["bot2-planner"].receive) == {f"{r}/{k}" for r in ROBOTS
                                                  for k in ("odom", "obstacles")}
    # The shared ones speak for every robot: the simulator's row, the tools' reading of
    # everything.
    assert set(rules["sim"].put) == {f"{r}/{k}" for r in ROBOTS
                                     for k in ("odom", "scan", "events/sim")}
    assert set(rules["sim"].receive) == {f"{r}/{k}" for r in ROBOTS
                                         for k in ("cmd_vel", "recorder/ack")}
    for tool in ("run", "observer"):
        assert rules[tool].put == () and set(rules[tool].receive) == {"bot1/**", "bot2/**"}


@pytest.mark.parametrize("bad", ["", "bot/1", "bot*", "**", "bot:1", "bot$", "bot#1",
                                 "bot?", "bot 1", "bot1,bot2"])
def test_a_bad_robot_name_is_refused_naming_it(bad: str, tmp_path: Path) -> None:
    named = re.escape(f"robot name {bad!r}")
    with pytest.raises(ConfigError, match=named):
        S.fleet_roles(["bot1", bad])
    with pytest.raises(ConfigError, match=named):
        S.write_fleet_secrets(tmp_path / "secrets", robots=[bad])
    assert not (tmp_path / "secrets").exists(), "nothing written for a bad name"


def test_no_robot_a_robot_twice_or_a_string_is_refused() -> None:
    with pytest.raises(ConfigError, match="no robot"):
        S.fleet_roles([])
    with pytest.raises(ConfigError, match="'bot1' given more than once"):
        S.fleet_roles(["bot1", "bot2", "bot1"])
    # One string is not a list of one-letter robots.
    with pytest.raises(ConfigError, match="robots 'bot1': expected a list"):
        S.write_fleet_secrets(Path("unused"), robots="bot1")


def test_the_fleet_secrets_folder_is_private_and_its_acl_covers_each_robot(
        tmp_path: Path) -> None:
    folder = S.write_fleet_secrets(tmp_path / "secrets", robots=ROBOTS,
                                   extra={"driver": S.full_access()}, default="driver")
    idents = {**S.fleet_roles(ROBOTS), "driver": S.full_access()}
    assert {p.name for p in folder.iterdir()} == {
        *(f"{i}.cred" for i in idents), "default.cred", S.USERS_FILE, S.ACL_FILE}
    for p in folder.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    users = [line.split(":", 1)[0] for line in (folder / S.USERS_FILE).read_text().splitlines()]
    assert users == list(idents)
    acl = json.loads((folder / S.ACL_FILE).read_text())
    assert acl == S.acl_config(ROBOTS, idents)
    by_id = {r["id"]: r for r in acl["rules"]}
    # Liveliness per robot, not of any namespace.
    assert by_id["watch_liveliness"]["key_exprs"] == ["bot1/alive/**", "bot2/alive/**"]
    # The single robot's ACL keeps its one namespace, with no cross-robot pattern.
    single = json.loads(json.dumps(S.acl_config("bot", S.roles("bot"))))
    assert not [r["id"] for r in single["rules"] if "*/**" in r["key_exprs"]]
    assert [r["key_exprs"] for r in single["rules"] if r["id"] == "watch_liveliness"] \
        == [["bot/alive/**"]]


# ----- through a real router -------------------------------------------------------------
@pytest.fixture(scope="module")
def fleet_secrets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fleet's secrets folder for ``bot1`` and ``bot2``: its identities only."""
    return S.write_fleet_secrets(tmp_path_factory.mktemp("fleet") / "secrets", robots=ROBOTS)


@pytest.fixture(scope="module")
def fleet_router(fleet_secrets: Path, tmp_path_factory: pytest.TempPathFactory
                 ) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_process("router", mazebot_cmd("router", "--secrets", str(fleet_secrets),
                                               "--listen", endpoint),
                         log_dir=tmp_path_factory.mktemp("router"))
    proc.wait_for_line("router ready", timeout_s=20)
    yield endpoint
    code = proc.stop()
    assert code == 0, f"router exited {code}:\n{proc.log_text()[-2000:]}"


def session(endpoint: str, secrets: Path, identity: str, robot: str) -> Bus:
    """A session of ``identity`` under robot ``robot``'s namespace, with its own
    credentials."""
    cfg = BusConfig(connect=[endpoint], namespace=robot,
                    credentials=str(S.credentials_file(secrets, identity)))
    return Bus(cfg, identity, connect_timeout_s=10.0)


def subscribe(bus: Bus, key_expr: str) -> Got:
    got: Got = queue.Queue()
    bus.subscribe_raw(key_expr, lambda key, data, _ts: got.put((key, data)))
    return got


def declare_token(bus: Bus, service: str, *robots: str) -> None:
    """``service``'s liveliness token under each of ``robots``' namespaces (after the
    subscribers it follows: whoever sees the token has been told of them); undeclared when
    the session closes."""
    for robot in robots:
        bus._keep.append(bus.session.liveliness().declare_token(T.alive_key(service, robot)))


def publisher(bus: Bus, key: str) -> Any:
    """A declared publisher of ``key``, as the services put (it sends only to the
    subscribers the router has told it of); undeclared when the session closes."""
    pub = bus.session.declare_publisher(key)
    bus._keep.append(pub)
    return pub


def wait_token(bus: Bus, service: str, robot: str) -> None:
    """Wait until ``bus`` sees ``service``'s token under ``robot``'s namespace."""
    seen = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()

    sub = bus.session.liveliness().declare_subscriber(T.alive_key(service, robot), on_token,
                                                      history=True)
    try:
        assert seen.wait(10), f"timed out after 10s waiting for {service}'s token under {robot}"
    finally:
        sub.undeclare()


def until(got: Got, wanted: tuple[str, bytes], *, what: str) -> list[tuple[str, bytes]]:
    """What arrives up to and including ``wanted`` (at most 100 samples)."""
    seen: list[tuple[str, bytes]] = []
    for _ in range(100):
        seen.append(get_from(got, timeout_s=10, what=what))
        if seen[-1] == wanted:
            return seen
    raise AssertionError(f"{what}: not among the first 100 samples {seen[:5]}...")


def forged_never_arrives(got: Got, forged: Any, marker: Any, marker_key: str) -> None:
    """``forged`` puts a sample its session may not put, then ``marker`` (the same session,
    its own key): one session's samples arrive in order, so a forged one that got through
    would come before the marker."""
    forged.put(b"forged")
    marker.put(b"marker")
    assert until(got, (marker_key, b"marker"), what="the marker") == [(marker_key, b"marker")]
    assert got.empty(), got.get()


@pytest.mark.system
@pytest.mark.timeout(60)
def test_a_robots_controller_drives_only_its_own_robot(fleet_router: str,
                                                       fleet_secrets: Path) -> None:
    key1 = T.CMD_VEL.publish_key("bot1", "controller")
    key2 = T.CMD_VEL.publish_key("bot2", "controller")
    with session(fleet_router, fleet_secrets, "sim", "bot1") as sim, \
            session(fleet_router, fleet_secrets, "bot1-controller", "bot1") as ctl1, \
            session(fleet_router, fleet_secrets, "bot2-controller", "bot2") as ctl2:
        # The one world hears every robot's commands on one subscriber.
        got = subscribe(sim, T.CMD_VEL.key("*"))
        declare_token(sim, "sim", *ROBOTS)
        wait_token(ctl1, "sim", "bot1")
        wait_token(ctl2, "sim", "bot2")
        own1, own2, forged = publisher(ctl1, key1), publisher(ctl2, key2), publisher(ctl1, key2)
        own1.put(b"bot1 first")
        assert get_from(got, timeout_s=10, what="bot1's own command") == (key1, b"bot1 first")
        # Robot 2's key is one the simulator hears (from robot 2's controller) ...
        own2.put(b"bot2 own")
        assert get_from(got, timeout_s=10, what="bot2's own command") == (key2, b"bot2 own")
        # ... but not from robot 1's.
        forged_never_arrives(got, forged, own1, key1)


@pytest.mark.system
@pytest.mark.timeout(60)
def test_a_robots_range_detect_cannot_put_another_robots_obstacles(
        fleet_router: str, fleet_secrets: Path) -> None:
    key1 = T.OBSTACLES.publish_key("bot1", "range_detect")
    key2 = T.OBSTACLES.publish_key("bot2", "range_detect")
    with session(fleet_router, fleet_secrets, "bot1-planner", "bot1") as planner, \
            session(fleet_router, fleet_secrets, "bot1-range_detect", "bot1") as rd1, \
            session(fleet_router, fleet_secrets, "bot2-range_detect", "bot2") as rd2:
        got = subscribe(planner, T.OBSTACLES.key("*"))  # a planner hears every map
        declare_token(planner, "planner", "bot1")
        wait_token(rd1, "planner", "bot1")
        wait_token(rd2, "planner", "bot1")
        own1, own2, forged = publisher(rd1, key1), publisher(rd2, key2), publisher(rd2, key1)
        own1.put(b"bot1 own")
        assert get_from(got, timeout_s=10, what="bot1's own map") == (key1, b"bot1 own")
        forged_never_arrives(got, forged, own2, key2)


@pytest.mark.system
@pytest.mark.timeout(60)
def test_a_robots_planner_plans_only_for_its_own_robot(
        fleet_router: str, fleet_secrets: Path) -> None:
    key1 = T.PLANNER.publish_key("bot1", "planner")
    key2 = T.PLANNER.publish_key("bot2", "planner")
    with session(fleet_router, fleet_secrets, "bot1-planner", "bot1") as planner1, \
            session(fleet_router, fleet_secrets, "bot1-controller", "bot1") as ctl1, \
            session(fleet_router, fleet_secrets, "bot2-controller", "bot2") as ctl2:
        got1 = subscribe(ctl1, T.PLANNER.key("bot1"))
        declare_token(ctl1, "controller", "bot1")
        got2 = subscribe(ctl2, T.PLANNER.key("bot2"))
        declare_token(ctl2, "controller", "bot2")
        for robot in ROBOTS:
            wait_token(planner1, "controller", robot)
        own, forged = publisher(planner1, key1), publisher(planner1, key2)
        forged.put(b"forged by bot1's planner")
        own.put(b"plan 1")
        assert until(got1, (key1, b"plan 1"), what="bot1's plan") == [(key1, b"plan 1")]
        # bot2's controller: had the forged plan got through, it would be there by now
        # (put before bot1's own, which has arrived); a marker from bot2's own key says
        # bot2's controller hears its own key.
        with session(fleet_router, fleet_secrets, "bot2-planner", "bot2") as planner2:
            wait_token(planner2, "controller", "bot2")
            publisher(planner2, key2).put(b"plan 2")
            assert until(got2, (key2, b"plan 2"), what="bot2's own plan") \
                == [(key2, b"plan 2")]
        assert got1.empty(), got1.get()
        assert got2.empty(), got2.get()
