"""The bus's security through real routers (``mazebot router`` processes): authentication
(no credentials or wrong ones: no session), the access-control list of every identity (each
puts only its own keys, forged puts never reach a subscriber, a non-owner cannot serve
latched state), mutual TLS between routers, and configs that would listen beyond loopback
without TLS refused."""

from __future__ import annotations

import json
import queue
import stat
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest

from mazebot.common import security as S
from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.config import deploy_dir, deploy_path
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.maze import Maze
from mazebot.common.messages import decode
from mazebot.common.router import router_config
from mazebot.services.launch.config import load_stack_config, stack_plan
from tests.helpers import (
    Proc,
    free_port,
    get_from,
    mazebot_cmd,
    python_env,
    start_process,
    wait_until,
)

pytestmark = pytest.mark.system

NS = "sec"


@pytest.fixture(scope="module")
def stack_secrets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A production-like secrets folder for namespace ``sec``: the stack's identities only
    (no test identity, no default)."""
    return S.write_secrets(tmp_path_factory.mktemp("sec") / "secrets", namespace=NS)


def _router(log_dir: Path, secrets: Path, *args: str) -> Proc:
    proc = start_process(f"router-{len(list(log_dir.glob('router-*.log')))}",
                         mazebot_cmd("router", "--secrets", str(secrets), *args),
                         log_dir=log_dir)
    proc.wait_for_line("router ready", timeout_s=20)
    return proc


@pytest.fixture(scope="module")
def secure_router(stack_secrets: Path, tmp_path_factory: pytest.TempPathFactory
                  ) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = _router(tmp_path_factory.mktemp("router"), stack_secrets, "--listen", endpoint)
    yield endpoint
    code = proc.stop()
    assert code == 0, proc.log_text()[-2000:]


def session(endpoint: str, secrets: Path, identity: str) -> Bus:
    """A session of ``identity`` with its credentials from ``secrets``."""
    cfg = BusConfig(connect=[endpoint], namespace=NS,
                    credentials=str(S.credentials_file(secrets, identity)))
    return Bus(cfg, identity, connect_timeout_s=10.0)


# ----- authentication ------------------------------------------------------------------------
@pytest.mark.timeout(60)
def test_a_client_without_credentials_or_with_a_wrong_password_cannot_connect(
        secure_router: str, stack_secrets: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(S.SECRETS_ENV, raising=False)
    # A router is there: the error says it refused, not that nobody answered.
    with pytest.raises(MazebotError, match=r"refused these credentials: none \(no "):
        Bus(BusConfig(connect=[secure_router], namespace=NS), "hijacker",
            connect_timeout_s=0.5).__enter__()
    wrong = tmp_path / "controller.cred"
    wrong.write_text('user = "controller"\npassword = "guessed"\n')
    with pytest.raises(MazebotError, match=f"refused these credentials: {wrong}"):
        Bus(BusConfig(connect=[secure_router], namespace=NS, credentials=str(wrong)),
            "controller", connect_timeout_s=0.5).__enter__()
    with session(secure_router, stack_secrets, "controller") as ok:  # the right one does
        assert ok.session.info.routers_zid()


# ----- access control ------------------------------------------------------------------------
#: One payload per (identity, key suffix) tried; the identity's marker (a key it may put)
#: comes last: one session's samples reach a subscriber in order, so once the marker is in,
#: any forged put that got through would be in too.
KEYS = ("odom", "scan", "obstacles", "planner", "cmd_vel", "events/sim", "events/planner",
        "events/controller", "recorder/ack", "state/maze", "ros2/x")
MARKERS = {"sim": "odom", "range_detect": "obstacles", "planner": "planner",
           "controller": "cmd_vel", "recorder": "recorder/ack", "replay": "odom",
           "ros2": "ros2/x"}


@pytest.mark.timeout(60)
def test_each_identity_puts_only_its_own_keys(secure_router: str,
                                              stack_secrets: Path) -> None:
    rules = S.roles(NS)
    seen: queue.Queue[tuple[str, str]] = queue.Queue()
    with session(secure_router, stack_secrets, "recorder") as watcher:
        watcher.subscribe_raw(f"{NS}/**",
                              lambda key, data, _ts: seen.put((key, data.decode())))
        watcher.declare_alive()
        expected: set[tuple[str, str]] = set()
        for ident, marker in MARKERS.items():
            with session(secure_router, stack_secrets, ident) as bus:
                assert not bus.wait_alive(["recorder"], timeout_s=10), "recorder's token"
                for suffix in KEYS:
                    key = f"{NS}/{suffix}"
                    bus.session.put(key, f"{ident}:{suffix}".encode())
                    if any(_covers(k, key) for k in rules[ident].put):
                        expected.add((key, f"{ident}:{suffix}"))
                last = (f"{NS}/{marker}", f"{ident}:marker")
                bus.session.put(last[0], last[1].encode())
                expected.add(last)
                got: set[tuple[str, str]] = set()
                while last not in got:
                    got.add(get_from(seen, timeout_s=10, what=f"{ident}'s {marker} marker"))
                allowed = {x for x in expected if x[1].startswith(f"{ident}:")}
                assert got == allowed, f"{ident}: got {sorted(got - allowed)} forged"
    # The table itself: cmd_vel from the controller only, odom/scan from the simulator only
    # (replay republishes recordings: its own identity, documented).
    assert {i for i in MARKERS if (f"{NS}/cmd_vel", f"{i}:cmd_vel") in expected} \
        == {"controller", "replay"}
    assert {i for i in MARKERS if (f"{NS}/odom", f"{i}:odom") in expected} == {"sim", "replay"}


def _covers(rule: str, key: str) -> bool:
    if rule.endswith("/**"):
        return key.startswith(rule[:-2]) or key == rule[:-3]
    return rule == key


@pytest.mark.timeout(60)
def test_another_services_credentials_cannot_drive_the_robot(secure_router: str,
                                                             stack_secrets: Path) -> None:
    """The hijack of the issue, with valid credentials of the planner: its cmd_vel never
    reaches the simulator, the controller's does."""
    got: queue.Queue[bytes] = queue.Queue()
    with session(secure_router, stack_secrets, "sim") as sim, \
            session(secure_router, stack_secrets, "planner") as forger, \
            session(secure_router, stack_secrets, "controller") as ctl:
        sim.subscribe_raw(f"{NS}/cmd_vel", lambda _k, data, _ts: got.put(data))
        sim.declare_alive()
        for bus in (forger, ctl):
            assert not bus.wait_alive(["sim"], timeout_s=10), "the simulator's token"
        # What the simulator sees: the controller's commands only, each in turn (the strict
        # in-order check of every identity is test_each_identity_puts_only_its_own_keys).
        for k in range(3):
            forger.session.put(f"{NS}/cmd_vel", f"forged {k}".encode())
            ctl.session.put(f"{NS}/cmd_vel", f"controller {k}".encode())
            assert get_from(got, timeout_s=10, what=f"controller command {k}") \
                == f"controller {k}".encode()
        assert got.empty(), got.get()


@pytest.mark.timeout(60)
def test_only_owners_serve_latched_state(secure_router: str, stack_secrets: Path) -> None:
    true_map = Maze.empty(2, 2).to_wallmap(stamp_ns=0, version=1)
    forged = msgspec.structs.replace(true_map, version=10**9)
    with session(secure_router, stack_secrets, "range_detect") as owner, \
            session(secure_router, stack_secrets, "controller") as fake_map, \
            session(secure_router, stack_secrets, "observer") as fake_maze, \
            session(secure_router, stack_secrets, "planner") as planner:
        owner.serve(T.MAP, lambda: true_map)
        fake_map.serve(T.MAP, lambda: forged)
        fake_maze.serve(T.MAZE, lambda: Maze.empty(2, 2).to_info())
        owner.declare_alive()
        assert not planner.wait_alive(["range_detect"], timeout_s=10), "range_detect's token"
        versions = [m.version for m in _all_replies(planner, T.MAP)]
        assert versions == [1], versions
        assert planner.fetch(T.MAZE, timeout_s=0.5) is None  # nobody may serve it but sim


def _all_replies(bus: Bus, q: T.Queryable) -> list[Any]:
    """Every replier's answer, decoded (no choosing between them)."""
    return [decode(p, q.type) for p in bus._replies(q.key(NS), 2.0)]


@pytest.mark.timeout(60)
def test_the_observer_watches_but_puts_nothing(secure_router: str,
                                               stack_secrets: Path) -> None:
    got: queue.Queue[tuple[str, bytes]] = queue.Queue()
    # Two observer sessions: one watches, the other tries to put (a session's own puts
    # reach its own subscribers without the router).
    with session(secure_router, stack_secrets, "observer") as obs, \
            session(secure_router, stack_secrets, "observer") as forger, \
            session(secure_router, stack_secrets, "sim") as sim, \
            session(secure_router, stack_secrets, "recorder") as rec:
        rec.subscribe_raw(f"{NS}/**", lambda k, d, _ts: got.put((k, d)))
        obs.subscribe_raw(f"{NS}/odom", lambda k, d, _ts: got.put(("observer saw " + k, d)))
        rec.declare_alive()
        obs.declare_alive()  # the observer may declare its own token
        assert not sim.wait_alive(["recorder", "observer"], timeout_s=10), "tokens"
        assert not forger.wait_alive(["recorder", "observer"], timeout_s=10), "tokens"
        for suffix in ("odom", "cmd_vel", "events/sim", "recorder/ack"):
            forger.session.put(f"{NS}/{suffix}", b"observer")
        sim.session.put(f"{NS}/odom", b"sim")
        seen = {get_from(got, timeout_s=10, what="the simulator's odom") for _ in range(2)}
        assert seen == {(f"{NS}/odom", b"sim"), (f"observer saw {NS}/odom", b"sim")}, seen
        assert got.empty(), got.get()


# ----- mutual TLS between routers ------------------------------------------------------------
@pytest.mark.timeout(90)
def test_routers_link_over_mutual_tls_and_a_foreign_certificate_is_refused(
        tmp_path: Path) -> None:
    dep = tmp_path / "deployment"
    S.make_deployment(dep, names=["robot", "workstation"], namespace=NS,
                      san={"robot": ["127.0.0.1"]})
    rogue = tmp_path / "rogue"
    S.make_deployment(rogue, names=["workstation"], namespace=NS)
    a_local, tls, b_local = (f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}",
                             f"tcp/127.0.0.1:{free_port()}")
    robot = _router(tmp_path, dep, "--name", "robot", "--listen", a_local, "--listen", tls)
    ws = _router(tmp_path, dep, "--name", "workstation", "--listen", b_local,
                 "--connect", tls)
    try:
        got: queue.Queue[bytes] = queue.Queue()
        with session(a_local, dep, "sim") as sim, session(b_local, dep, "controller") as ctl:
            ctl.subscribe_raw(f"{NS}/odom", lambda _k, d, _ts: got.put(d))
            ctl.declare_alive()
            assert not sim.wait_alive(["controller"], timeout_s=20), \
                "the controller's token across the TLS link"
            # The token may come before the subscriber's route through both routers is
            # complete: put again until one arrives (at most 100 times, 0.1 s apart).
            pub = sim.publisher(T.ODOM)
            wait_until(pub.matching, timeout_s=10, what="a matching subscriber across the link")
            for _ in range(100):
                pub.put_raw(b"across")
                try:
                    arrived = got.get(timeout=0.1)
                    break
                except queue.Empty:
                    continue
            else:
                raise AssertionError("no odom across the routers within 100 puts")
            assert arrived == b"across"
        # A client presenting a certificate of another CA is refused on the TLS endpoint,
        # even with valid credentials.
        foreign = BusConfig(connect=[tls], namespace=NS,
                            credentials=str(S.credentials_file(dep, "observer")),
                            tls_root_ca=str(rogue / S.CA_CERT),
                            tls_certificate=str(rogue / "workstation.pem"),
                            tls_private_key=str(rogue / "workstation.key"))
        with pytest.raises(MazebotError, match=r"refused this session \(its credentials, or "
                                               r"its TLS certificate\)"):
            Bus(foreign, "observer", connect_timeout_s=1.0).__enter__()
    finally:
        codes = [ws.stop(), robot.stop()]
    assert codes == [0, 0], ws.log_text()[-1500:] + robot.log_text()[-1500:]


# ----- configs -------------------------------------------------------------------------------
def test_a_router_refuses_to_listen_beyond_loopback_without_tls(stack_secrets: Path) -> None:
    done = subprocess.run(mazebot_cmd("router", "--secrets", str(stack_secrets), "--listen",
                                      f"tcp/0.0.0.0:{free_port()}"),
                          capture_output=True, text=True, env=python_env(), timeout=30)
    assert done.returncode == 2, done.stderr
    assert "tcp/0.0.0.0" in done.stderr and "without TLS" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_no_router_runs_without_secrets(monkeypatch: pytest.MonkeyPatch) -> None:
    env = python_env()
    env.pop(S.SECRETS_ENV, None)
    done = subprocess.run(mazebot_cmd("router", "--listen", f"tcp/127.0.0.1:{free_port()}"),
                          capture_output=True, text=True, env=env, timeout=30)
    assert done.returncode == 2 and "--secrets DIR is required" in done.stderr, done.stderr


def test_every_shipped_config_listens_beyond_loopback_only_over_tls(tmp_path: Path) -> None:
    dep = tmp_path / "secrets"
    S.make_deployment(dep, names=["robot", "workstation", "router"], namespace="bot")
    for f in sorted((deploy_dir() / "zenoh").glob("*.json5")):
        conf = router_config(f, secrets=dep, name={"robot": "robot"}.get(f.stem, "workstation"))
        listen = json.loads(conf.get_json("listen/endpoints"))
        for ep in listen:
            assert S.is_loopback(ep) or ep.startswith("tls/"), (f, ep)
        acl = json.loads(conf.get_json("access_control"))
        assert acl["enabled"] and acl["default_permission"] == "deny", f
        assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")), f
    for host in ("robot", "workstation"):
        cfg = load_stack_config(deploy_path(f"hosts/{host}.toml"))
        cfg = msgspec.structs.replace(cfg, secrets=str(dep))
        plan = stack_plan(cfg, tmp_path / host)
        router = next(p.command for p in plan.programs if p.name == "router")
        assert "--secrets" in router and router[router.index("--name") + 1] == host
        for ep in [*cfg.listen, *cfg.connect, cfg.router]:
            assert S.is_loopback(ep) or ep.startswith("tls/"), (host, ep)
    for unit in sorted((deploy_dir() / "systemd").glob("*.service")):
        start = next(line for line in unit.read_text().splitlines()
                     if line.startswith("ExecStart="))
        assert "--secrets" in start or "--credentials" in start, unit


def test_a_stack_linking_hosts_needs_tls_and_a_deployments_secrets(tmp_path: Path) -> None:
    cfg = load_stack_config(None)
    with pytest.raises(ConfigError, match="without TLS"):
        stack_plan(msgspec.structs.replace(cfg, router="tcp/0.0.0.0:7447"), tmp_path)
    with pytest.raises(ConfigError, match="set secrets"):
        stack_plan(msgspec.structs.replace(cfg, connect=["tls/10.0.0.1:7448"]), tmp_path)
    with pytest.raises(ConfigError, match="missing"):
        stack_plan(msgspec.structs.replace(cfg, connect=["tls/10.0.0.1:7448"],
                                           secrets=str(tmp_path / "empty")), tmp_path)


def test_per_run_secrets_are_private_and_never_on_a_command_line(tmp_path: Path) -> None:
    cfg = msgspec.structs.replace(load_stack_config(None), router="auto")
    plan = stack_plan(cfg, tmp_path / "run")
    conf = plan.write().read_text()
    secrets = tmp_path / "run" / "secrets"
    assert stat.S_IMODE(secrets.stat().st_mode) == 0o700
    for f in secrets.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    passwords = [line.split(":", 1)[1] for line in
                 (secrets / S.USERS_FILE).read_text().splitlines()]
    assert len(passwords) == len(S.IDENTITIES) and len(set(passwords)) == len(passwords)
    assert not any(p in conf for p in passwords)
    for prog in plan.programs:
        if prog.name == "router":
            assert prog.command[prog.command.index("--secrets") + 1] == str(secrets)
        else:
            cred = prog.command[prog.command.index("--credentials") + 1]
            assert cred == str(secrets / f"{S.SESSION_IDENTITY.get(prog.name, prog.name)}"
                                         ".cred"), prog.name
    # A second plan of the same folder: fresh passwords.
    plan.write()
    again = [line.split(":", 1)[1] for line in
             (secrets / S.USERS_FILE).read_text().splitlines()]
    assert not set(again) & set(passwords)


def test_a_malformed_credentials_file_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.cred"
    bad.write_text("user = 'x'\n")
    with pytest.raises(ConfigError, match=r"x\.cred"):
        S.read_credentials(bad)
