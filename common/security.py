"""Who may do what on the bus: identities, their credentials and the router's access control.

Every router mazebot starts authenticates its clients by user/password (Zenoh ``usrpwd``)
and enforces an access-control list that denies by default: each identity may put only its
own outputs, subscribe only to its inputs, serve only its own latched state, declare only
its own liveliness token. Routers that link hosts do so over mutual TLS with certificates
from a private CA. The table of rules is in ``docs/security.md``; :func:`roles` is its
source.

A fleet (robots ``bot1``, ``bot2``, ... each under its own namespace) has an identity per
robot and service (``bot1-controller`` puts ``bot1/cmd_vel`` only), one simulator and one
coordinator (``fleet``) speaking for every robot: :func:`fleet_roles`,
:func:`write_fleet_secrets`.

A *secrets folder* holds one stack's (or one deployment's) material, every file mode 0600:

- ``users.txt``: the router's ``usrpwd`` dictionary (``user:password`` a line);
- ``<identity>.cred``: one identity's credentials (TOML ``user``, ``password``), given to a
  process with ``--credentials FILE`` (never a password on a command line: ``ps`` shows it);
- ``acl.json``: the router's ``access_control`` block, generated for the namespace;
- ``ca.pem`` (``ca.key``), ``<host>.pem``, ``<host>.key``: the CA and a certificate per host
  (``mazebot certs``), for routers linked over ``tls/`` endpoints.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import secrets as _secrets
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from .config import load_config
from .errors import ConfigError
from .pipeline import PIPELINE, Service, Table, published

#: The identities of a stack: one per service of the pipeline that joins as itself
#: (common.pipeline), ``run`` (the ``mazebot run`` monitor), ``observer`` (read-only tools:
#: status, watch, topic, view), ``replay`` (republishes a recording), ``ros2`` (the ROS 2
#: bridge) and ``router`` (the stack's own router, towards other routers).
SERVICES = tuple(s.name for s in PIPELINE if s.own_identity)
TOOLS = ("run", "observer", "replay", "ros2", "router")
IDENTITIES = (*SERVICES, *TOOLS)

#: Bus session names that join as another identity: the read-only tools, and the services
#: of the pipeline that join as one.
SESSION_IDENTITY = {"status": "observer", "watch": "observer", "topic": "observer",
                    **{s.name: s.bus_identity for s in PIPELINE
                       if s.bus and not s.own_identity}}

#: ``mazebot up``'s default run folder (relative to the working folder): tools run beside
#: it find the stack's credentials in its ``secrets/``.
STACK_DIR = Path("runs/stack")

#: A process given no ``--credentials`` takes ``<folder>/<identity>.cred`` from the secrets
#: folder named here (or ``default.cred`` when it has no file of its own).
SECRETS_ENV = "MAZEBOT_SECRETS"

USERS_FILE = "users.txt"
ACL_FILE = "acl.json"
CA_CERT, CA_KEY = "ca.pem", "ca.key"


class Credentials(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """One identity's user and password (a ``.cred`` file)."""

    user: str
    password: str


@dataclass(frozen=True)
class Role:
    """What one identity may do, as key expressions (``put``: publish; ``receive``: get
    samples of these keys on its subscribers; ``serve``: answer queries; ``fetch``: query;
    ``tokens``: declare liveliness tokens)."""

    put: tuple[str, ...] = ()
    receive: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    fetch: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()


@dataclass(frozen=True)
class Host:
    """A host of a multi-host deployment: its router links to the others over mutual TLS,
    presenting the certificate with common name ``name`` and the password of ``name``."""

    name: str
    san: tuple[str, ...] = ()


def service_role(ns: str, service: Service) -> Role:
    """A pipeline service's rules, from its row of the table: put its outputs and its own
    events, receive its inputs, serve and fetch its state, declare its own token."""
    def k(*suffixes: str) -> tuple[str, ...]:
        return tuple(f"{ns}/{s}" for s in suffixes)

    return Role(put=k(*service.publishes, f"events/{service.name}"),
                receive=k(*service.subscribes), serve=k(*service.serves),
                fetch=k(*service.fetches), tokens=k(f"alive/{service.name}"))


def roles(ns: str, *, ros2_cmd_vel: bool = False,
          services: Table = PIPELINE) -> dict[str, Role]:
    """The rules of each identity for namespace ``ns`` (``*`` for any one-chunk namespace):
    each service of the pipeline ``services`` from its row, then the tools.

    Every identity may also watch liveliness (``<ns>/alive/**``); see :func:`acl_config`."""
    def k(*suffixes: str) -> tuple[str, ...]:
        return tuple(f"{ns}/{s}" for s in suffixes)

    everything = k("**")
    # The ROS 2 side's keys (zenoh-bridge-ros2dds, joined with the same identity) are under
    # their own top-level prefix.
    ros2_side = ("ros2/**", *k("ros2/**"))
    ros2_put = ros2_side + k("events/ros2") + (k("cmd_vel") if ros2_cmd_vel else ())
    own = {svc.name: service_role(ns, svc) for svc in services if svc.own_identity}
    return {
        **own,
        "run": Role(receive=everything, fetch=k("state/**"), tokens=k("alive/run")),
        "observer": Role(receive=everything, fetch=k("state/**"),
                         tokens=k("alive/watch", "alive/view", "alive/observer")),
        # A recording republished: every topic a stack publishes, and the planner's answers
        # back when replaying into it.
        "replay": Role(put=k(*published(services), "events/**"),
                       receive=everything, fetch=k("state/**"), tokens=k("alive/replay")),
        "ros2": Role(put=ros2_put, receive=everything + ros2_side, fetch=k("state/**"),
                     tokens=k("alive/ros2")),
        # The stack's router has no session of its own on the bus; towards other routers it
        # is a host (see acl_config's hosts).
        "router": Role(),
    }


def full_access(ns: str = "**") -> Role:
    """Everything under ``ns``: a host's router link (each router enforces its own clients'
    rules), or a test driver."""
    keys = (f"{ns}/**",) if ns != "**" else ("**",)
    return Role(put=keys, receive=keys, serve=keys, fetch=keys, tokens=keys)


# ----- a fleet -------------------------------------------------------------------------------
#: The services a fleet runs once for all its robots, each with the identity it joins as:
#: the one world (the simulator), the coordinator (every robot's planner), the one
#: recording. Every other service of the table with an identity of its own runs per robot.
FLEET_SHARED: dict[str, str] = {"sim": "sim", "recorder": "recorder"}
#: Per-robot services that hear the whole fleet: each robot's planner is a replica of the
#: fleet's decisions, fed every robot's inputs (services/planner/fleetnode.py); it still
#: puts only under its own robot's namespace.
FLEET_HEARS_ALL = ("planner",)
#: The tools of a fleet (as in :func:`roles`, over every robot): the monitor, the read-only
#: tools and the router's own identity. No ``replay`` or ``ros2``: a recording is replayed,
#: and a ROS 2 bridge runs, for one robot's stack.
FLEET_TOOLS = ("run", "observer", "router")
#: Characters a robot name may not hold: it is a key chunk (no ``/``, no wildcard or
#: selector character) and part of a user name (no ``:``); ``,`` separates the namespaces
#: in a fleet recording's metadata.
ROBOT_NAME_FORBIDDEN = "/*:$#?,"


def check_robots(robots: Sequence[str]) -> tuple[str, ...]:
    """A fleet's robot names (its namespaces, ``bot1``, ``bot2``, ...), checked: at least one,
    each non-empty and without :data:`ROBOT_NAME_FORBIDDEN` or white space, none twice; else
    a ConfigError naming the name."""
    if isinstance(robots, str):  # a str is a sequence of one-letter names
        raise ConfigError(f"fleet: robots {robots!r}: expected a list of robot names")
    names = tuple(robots)
    if not names:
        raise ConfigError("fleet: no robot")
    for name in names:
        if not isinstance(name, str) or not name or any(
                c in ROBOT_NAME_FORBIDDEN or c.isspace() for c in name):
            raise ConfigError(f"fleet: robot name {name!r}: must be non-empty, without white "
                              f"space or any of {' '.join(ROBOT_NAME_FORBIDDEN)}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"fleet: robot name {repeated[0]!r} given more than once")
    return names


def robot_services(services: Table = PIPELINE) -> tuple[Service, ...]:
    """The services each robot of a fleet runs of its own: those of the table with an
    identity of their own that the fleet does not share (:data:`FLEET_SHARED`)."""
    return tuple(s for s in services if s.own_identity and s.name not in FLEET_SHARED)


def robot_identity(robot: str, service: str) -> str:
    """The identity robot ``robot``'s ``service`` joins a fleet's bus as."""
    return f"{robot}-{service}"


def _union(parts: Iterable[Role]) -> Role:
    """Every key of every role (in order, each once)."""
    got = list(parts)

    def keys(attr: str) -> tuple[str, ...]:
        return tuple(dict.fromkeys(k for r in got for k in getattr(r, attr)))

    return Role(put=keys("put"), receive=keys("receive"), serve=keys("serve"),
                fetch=keys("fetch"), tokens=keys("tokens"))


def fleet_roles(robots: Sequence[str], *, services: Table = PIPELINE) -> dict[str, Role]:
    """The rules of each identity of a fleet whose robots are named (namespaced) ``robots``:

    - ``<robot>-<service>`` for each robot and each of :func:`robot_services`: that
      service's row under the robot's namespace only (``bot1-controller`` puts
      ``bot1/cmd_vel``, never ``bot2/cmd_vel``); a service of :data:`FLEET_HEARS_ALL` (the
      planner) also receives its inputs of every robot, and still puts only its own;
    - each shared service (:data:`FLEET_SHARED`) as its fleet identity: its row under every
      robot's namespace, and, when that identity is not the service's name, also its own
      events and token;
    - the tools (:data:`FLEET_TOOLS`): their rules of :func:`roles` under every robot's
      namespace (``run`` and ``observer`` receive ``<robot>/**`` of each robot, nothing
      outside the fleet).

    A bad robot name is a ConfigError naming it (:func:`check_robots`)."""
    names = check_robots(robots)
    out: dict[str, Role] = {}
    for robot in names:
        for svc in robot_services(services):
            role = service_role(robot, svc)
            if svc.name in FLEET_HEARS_ALL:
                role = _union([role, *(Role(receive=service_role(r, svc).receive)
                                       for r in names)])
            out[robot_identity(robot, svc.name)] = role
    for svc in services:
        ident = FLEET_SHARED.get(svc.name)
        if ident is None or not svc.own_identity:
            continue
        own = () if ident == svc.name else tuple(
            Role(put=(f"{r}/events/{ident}",), tokens=(f"{r}/alive/{ident}",)) for r in names)
        out[ident] = _union([*(service_role(r, svc) for r in names), *own])
    per_robot = [roles(r, services=services) for r in names]
    for tool in FLEET_TOOLS:
        out[tool] = _union(r[tool] for r in per_robot)
    return out


ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def everything_of(ns: str) -> str:
    return f"{ns}/**" if ns != "**" else "**"


def _rule(rid: str, messages: Sequence[str], flows: Sequence[str],
          keys: Iterable[str]) -> dict[str, object]:
    return {"id": rid, "messages": list(messages), "flows": list(flows),
            "permission": "allow", "key_exprs": sorted(set(keys))}


def acl_config(ns: str | Sequence[str], identities: Mapping[str, Role], *,
               hosts: Sequence[Host] = ()) -> dict[str, object]:
    """The router's ``access_control`` block: deny by default, allow each identity its role.

    ``ns`` is the namespace (``*`` any one-chunk namespace, ``**`` any), or a fleet's
    namespaces, one per robot: then the liveliness keys are each robot's ``<ns>/alive/**``,
    and a subscriber may also be declared across the robots (``*/...``, e.g. the one
    world's ``*/cmd_vel``) while what reaches it is still only what its role receives.

    Zenoh checks each message where it enters the router (ingress) and where it leaves it
    (egress): a put needs ``put`` ingress from the publisher and ``put`` egress towards the
    subscriber, whose ``declare_subscriber`` is itself checked on ingress; a query needs
    ``query`` ingress from the querier and egress towards the queryable, the reply
    ``reply`` ingress from the queryable and egress towards the querier."""
    nss = (ns,) if isinstance(ns, str) else tuple(ns)
    if not nss:
        raise ConfigError("access control: no namespace")
    rules: list[dict[str, object]] = []
    subjects: list[dict[str, object]] = []
    policies: list[dict[str, object]] = []
    alive = [f"{n}/alive/**" if n != "**" else "**" for n in nss]
    rules.append(_rule("watch_liveliness", ["liveliness_query", "declare_liveliness_subscriber"],
                       ["ingress"], alive))
    # A liveliness query is answered by the token holders as well as by the router: it
    # goes out to them and their replies come back.
    rules.append(_rule("see_liveliness", ["liveliness_token", "liveliness_query"],
                       ["egress"], alive))
    rules.append(_rule("answer_liveliness", ["reply"], ["ingress", "egress"], alive))
    # A declaration is allowed only by a rule that includes its whole key expression, so
    # one across a fleet's robots needs the cross-robot pattern.
    across = () if isinstance(ns, str) else (everything_of("*"),)
    everything = tuple(everything_of(n) for n in nss)
    for h in hosts:
        # Another host's router: it carries its own clients' traffic (checked by its own
        # ACL) and forwards declarations both ways, so every message, in both flows.
        rules.append(_rule(f"host_{h.name}", ALL_MESSAGES, ["ingress", "egress"],
                           everything + across))
        subjects.append({"id": f"subject_{h.name}", "cert_common_names": [h.name]})
        policies.append({"id": f"policy_{h.name}", "rules": [f"host_{h.name}"],
                         "subjects": [f"subject_{h.name}"]})
    for name, role in identities.items():
        ids = ["watch_liveliness", "see_liveliness", "answer_liveliness"]

        def add(suffix: str, messages: Sequence[str], flows: Sequence[str],
                keys: tuple[str, ...], name: str = name, ids: list[str] = ids) -> None:
            if keys:
                rules.append(_rule(f"{name}_{suffix}", messages, flows, keys))
                ids.append(f"{name}_{suffix}")

        add("put", ["put"], ["ingress"], role.put)
        # Declaring a subscriber on a wildcard is checked against the wildcard itself: the
        # runtime's one ordered subscriber per service is on <ns>/**. What reaches it is still
        # only what the role receives (put egress, checked per sample).
        add("subscribe", ["declare_subscriber"], ["ingress"],
            role.receive + (tuple(k for n in nss for k in (f"{n}/*", f"{n}/**")) + across
                            if role.receive else ()))
        add("receive", ["put"], ["egress"], role.receive)
        add("serve", ["declare_queryable", "reply"], ["ingress"], role.serve)
        add("answer", ["query"], ["egress"], role.serve)
        add("fetch", ["query"], ["ingress"], role.fetch)
        add("fetched", ["reply"], ["egress"], role.fetch)
        add("token", ["liveliness_token"], ["ingress"], role.tokens)
        # A publisher (querier) learns from the router which subscribers (queryables) exist
        # and sends nothing when it knows none: it must be told of them, wildcards included.
        add("learn", ["declare_subscriber", "declare_queryable"], ["egress"],
            everything + across + role.put + role.fetch)
        subjects.append({"id": f"subject_{name}", "usernames": [name]})
        policies.append({"id": f"policy_{name}", "rules": ids, "subjects": [f"subject_{name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# ----- the secrets folder --------------------------------------------------------------------
def _write_private(path: Path, data: bytes) -> None:
    """Write ``path`` readable by its owner only (created 0600, never world-readable even
    for an instant)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)


def credentials_file(folder: Path, identity: str) -> Path:
    return Path(folder) / f"{identity}.cred"


def write_secrets(folder: Path, *, namespace: str, hosts: Sequence[Host] = (),
                  extra: Mapping[str, Role] | None = None, ros2_cmd_vel: bool = False,
                  default: str | None = None, keep: bool = False,
                  services: Table = PIPELINE) -> Path:
    """Generate a secrets folder: a random password per identity (and per host), the
    router's dictionary, the ACL for ``namespace``. ``extra`` adds identities (e.g. a test
    driver), ``default`` names the identity whose credentials are also ``default.cred``;
    ``services`` is the pipeline whose services get identities and rules.
    With ``keep``, existing credentials are kept (adding hosts to a deployment)."""
    idents = dict(roles(namespace, ros2_cmd_vel=ros2_cmd_vel, services=services))
    idents.update(extra or {})
    return _write_folder(folder, namespace, idents, hosts=hosts, default=default, keep=keep)


def write_fleet_secrets(folder: Path, *, robots: Sequence[str],
                        extra: Mapping[str, Role] | None = None, default: str | None = None,
                        hosts: Sequence[Host] = (), keep: bool = False,
                        services: Table = PIPELINE) -> Path:
    """:func:`write_secrets` for a fleet: the identities and rules of :func:`fleet_roles`
    for ``robots`` (their namespaces), the ACL over every robot's namespace. A bad robot
    name is a ConfigError naming it."""
    idents = dict(fleet_roles(robots, services=services))
    idents.update(extra or {})
    return _write_folder(folder, tuple(robots), idents, hosts=hosts, default=default,
                         keep=keep)


def _write_folder(folder: Path, ns: str | Sequence[str], idents: Mapping[str, Role], *,
                  hosts: Sequence[Host], default: str | None, keep: bool) -> Path:
    """The secrets folder of ``idents`` (and ``hosts``) over namespace(s) ``ns``: what
    :func:`write_secrets` and :func:`write_fleet_secrets` both write."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(folder, 0o700)
    names = [*idents, *(h.name for h in hosts if h.name not in idents)]
    lines = []
    for name in names:
        if ":" in name or not name:
            raise ConfigError(f"identity {name!r}: a name must be non-empty, without ':'")
        path = credentials_file(folder, name)
        if keep and path.exists():
            cred = read_credentials(path)
        else:
            cred = Credentials(user=name, password=_secrets.token_urlsafe(24))
            _write_private(path, (f'user = "{cred.user}"\n'
                                  f'password = "{cred.password}"\n').encode())
        lines.append(f"{cred.user}:{cred.password}\n")
    if default is not None:
        _write_private(folder / "default.cred", credentials_file(folder, default).read_bytes())
    _write_private(folder / USERS_FILE, "".join(lines).encode())
    acl = acl_config(ns, idents, hosts=[h for h in hosts if h.name not in idents])
    _write_private(folder / ACL_FILE, json.dumps(acl, indent=1).encode())
    return folder


def read_credentials(path: Path) -> Credentials:
    """A ``.cred`` file; a missing or malformed one is a ConfigError naming it."""
    cred = load_config(path, Credentials)
    if not cred.user or not cred.password:
        raise ConfigError(f"{path}: user and password must not be empty")
    return cred


def find_credentials(identity: str, *, explicit: str = "") -> Path | None:
    """The credentials file of a session: ``explicit`` (``--credentials``) when it is a file;
    else the one for ``identity`` (or ``default.cred``) in the first folder of: ``explicit``,
    ``$MAZEBOT_SECRETS``, ``runs/stack/secrets`` of the working folder (what ``mazebot up``
    made, its default run folder); else None (the session joins without credentials and
    an authenticating router refuses it)."""
    ident = SESSION_IDENTITY.get(identity, identity)
    if explicit and not Path(explicit).is_dir():
        return Path(explicit)
    # A folder (given, or $MAZEBOT_SECRETS, or the one `mazebot up` made here): one process
    # with sessions of several identities takes each one's own file.
    folder = explicit or os.environ.get(SECRETS_ENV, "")
    if not folder and (STACK_DIR / "secrets").is_dir():
        folder = str(STACK_DIR / "secrets")
    if not folder:
        return None
    for name in (ident, "default"):
        p = credentials_file(Path(folder), name)
        if p.exists():
            return p
    return None


def client_auth(cfg: object, identity: str) -> dict[str, object]:
    """The Zenoh config entries of a client session of ``identity`` (``cfg`` a
    :class:`~mazebot.common.bus.BusConfig`): ``transport/auth/usrpwd`` from its credentials
    file, and ``transport/link/tls`` when it dials a ``tls/`` endpoint."""
    out: dict[str, object] = {}
    path = find_credentials(identity, explicit=getattr(cfg, "credentials", ""))
    if path is not None:
        cred = read_credentials(path)
        out["transport/auth/usrpwd"] = {"user": cred.user, "password": cred.password}
    if any(endpoint_host(ep)[0] == "tls" for ep in getattr(cfg, "connect", [])):
        ca = getattr(cfg, "tls_root_ca", "")
        cert, key = getattr(cfg, "tls_certificate", ""), getattr(cfg, "tls_private_key", "")
        if not ca or not cert or not key:
            raise ConfigError("bus: a tls/ endpoint needs tls_root_ca, tls_certificate and "
                              "tls_private_key (mutual TLS; mazebot certs)")
        for p in (ca, cert, key):
            if not Path(p).exists():
                raise ConfigError(f"bus: {p}: no such file")
        out["transport/link/tls"] = {"root_ca_certificate": ca, "connect_certificate": cert,
                                     "connect_private_key": key, "enable_mtls": True}
    return out


def load_acl(folder: Path) -> dict[str, object]:
    path = Path(folder) / ACL_FILE
    try:
        acl = json.loads(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the access-control list: {e.strerror}") from e
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: line {e.lineno}: invalid JSON: {e.msg}") from e
    if not isinstance(acl, dict) or acl.get("default_permission") != "deny":
        raise ConfigError(f"{path}: an access-control list must deny by default")
    return acl


# ----- endpoints -----------------------------------------------------------------------------
def endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a Zenoh endpoint such as ``tcp/127.0.0.1:7447``."""
    proto, _, rest = endpoint.partition("/")
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    return proto, host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    proto, host = endpoint_host(endpoint)
    if proto == "unixsock-stream":
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_listen(endpoints: Iterable[str], *, what: str) -> None:
    """Refuse to listen beyond loopback without TLS: every such endpoint must be ``tls/``."""
    for ep in endpoints:
        if not is_loopback(ep) and endpoint_host(ep)[0] != "tls":
            raise ConfigError(f"{what}: {ep} listens beyond loopback without TLS; use a "
                              f"tls/ endpoint with certificates (mazebot certs), or 127.0.0.1")


def tls_settings(folder: Path, name: str, *, verify_name: bool = True) -> dict[str, object]:
    """``transport/link/tls`` of a router or client presenting ``name``'s certificate and
    trusting only the deployment's CA (mutual TLS)."""
    folder = Path(folder)
    files = {"root_ca_certificate": folder / CA_CERT, "listen_certificate": folder / f"{name}.pem",
             "listen_private_key": folder / f"{name}.key"}
    for key, p in files.items():
        if not p.exists():
            raise ConfigError(f"{p}: missing ({key} of {name!r}); generate it with "
                              f"`mazebot certs --out {folder} --names {name}`")
    return {"root_ca_certificate": str(files["root_ca_certificate"]),
            "listen_certificate": str(files["listen_certificate"]),
            "listen_private_key": str(files["listen_private_key"]),
            "connect_certificate": str(files["listen_certificate"]),
            "connect_private_key": str(files["listen_private_key"]),
            "enable_mtls": True, "verify_name_on_connect": verify_name}


# ----- certificates --------------------------------------------------------------------------
@dataclass
class CertAuthority:
    """A CA's certificate and key, loaded or generated (``cryptography``)."""

    cert: object
    key: object
    issued: list[str] = field(default_factory=list)

    @classmethod
    def load_or_create(cls, folder: Path, *, ca: Path | None = None, days: int = 3650
                       ) -> CertAuthority:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        cert_path = ca or (folder / CA_CERT)
        key_path = cert_path.with_suffix(".key")
        if cert_path.exists():
            try:
                cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
                key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
            except (OSError, ValueError) as e:
                raise ConfigError(f"{cert_path}: cannot load the CA (and {key_path}): {e}"
                                  ) from e
            if ca is not None and ca.resolve() != (folder / CA_CERT).resolve():
                (folder / CA_CERT).write_bytes(cert_path.read_bytes())
            return cls(cert, key)
        if ca is not None:
            raise ConfigError(f"--ca {ca}: no such file")
        key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "mazebot CA")])
        now = datetime.datetime.now(datetime.UTC)
        cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                             crl_sign=True, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, encipher_only=False,
                                             decipher_only=False), critical=True)
                .sign(key, hashes.SHA256()))
        (folder / CA_CERT).write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(folder / CA_KEY, key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption()))
        return cls(cert, key)

    def issue(self, folder: Path, name: str, *, san: Sequence[str] = (), days: int = 825
              ) -> Path:
        """``<name>.pem`` and ``<name>.key`` (common name ``name``; subject alternative
        names ``name``, ``name.local`` and ``san``, IP addresses or DNS names), for both
        ends of a TLS link."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        key = ec.generate_private_key(ec.SECP256R1())
        alt: list[x509.GeneralName] = [x509.DNSName(name), x509.DNSName(f"{name}.local")]
        for s in san:
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(s)))
            except ValueError:
                alt.append(x509.DNSName(s))
        now = datetime.datetime.now(datetime.UTC)
        ca_cert = self.cert
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_cert.subject)  # type: ignore[attr-defined]
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=days))
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(self.key, hashes.SHA256()))  # type: ignore[arg-type]
        pem = folder / f"{name}.pem"
        pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(folder / f"{name}.key", key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption()))
        self.issued.append(name)
        return pem


def make_deployment(folder: Path, *, names: Sequence[str], namespace: str = "bot",
                    san: Mapping[str, Sequence[str]] | None = None, ca: Path | None = None,
                    ros2_cmd_vel: bool = False,
                    robots: Sequence[str] | None = None) -> list[Path]:
    """A deployment's secrets folder: a CA (or ``ca`` reused), a certificate per name (the
    hosts whose routers link over TLS), credentials for every identity and host (existing
    ones kept), the dictionary and the ACL; with ``robots``, a fleet's
    (:func:`fleet_roles`) instead of one robot's under ``namespace``. Returns the
    certificates written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    authority = CertAuthority.load_or_create(folder, ca=ca)
    pems = [authority.issue(folder, n, san=(san or {}).get(n, ())) for n in names]
    hosts = [Host(n, tuple((san or {}).get(n, ()))) for n in names]
    known = [Host(p.stem) for p in folder.glob("*.pem")
             if p.name != CA_CERT and p.stem not in names]
    if robots:
        write_fleet_secrets(folder, robots=robots, hosts=[*known, *hosts], keep=True)
    else:
        write_secrets(folder, namespace=namespace, hosts=[*known, *hosts], keep=True,
                      ros2_cmd_vel=ros2_cmd_vel)
    return pems


def cli_certs(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="mazebot certs",
        description="generate a deployment's secrets folder: a CA and a certificate+key per "
                    "host (mutual TLS between routers), credentials per identity, the "
                    "router's user dictionary and access-control list (docs/security.md)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="the secrets folder (created 0700; files 0600)")
    p.add_argument("--names", nargs="+", required=True, metavar="NAME",
                   help="hosts (certificate common names), e.g. robot workstation")
    p.add_argument("--ca", type=Path, default=None, metavar="CA.pem",
                   help="reuse this CA (its key beside it, CA.key); default: DIR/ca.pem, "
                        "generated when missing")
    p.add_argument("--san", action="append", default=[], metavar="NAME=ADDR[,ADDR]",
                   help="extra subject alternative names of one host (IP or DNS), for "
                        "routers that connect to it by that address (repeatable)")
    p.add_argument("--namespace", default="bot", help="the robot namespace the ACL covers")
    p.add_argument("--ros2-cmd-vel", action="store_true",
                   help="let the ros2 identity put cmd_vel (a real robot driven through ROS 2)")
    p.add_argument("--robots", default=None, metavar="NAMES",
                   help="a fleet's deployment: its robots, comma separated (bot1,bot2): an "
                        "identity per robot service, the fleet's ACL (docs/fleet.md)")
    a = p.parse_args(argv)
    san: dict[str, list[str]] = {}
    try:
        for item in a.san:
            name, eq, addrs = item.partition("=")
            if not eq or name not in a.names or not addrs:
                raise ConfigError(f"--san {item!r}: expected NAME=ADDR[,ADDR] with NAME one "
                                  f"of --names")
            san.setdefault(name, []).extend(x for x in addrs.split(",") if x)
        robots = [r for r in a.robots.split(",") if r] if a.robots is not None else None
        pems = make_deployment(a.out, names=a.names, namespace=a.namespace, san=san, ca=a.ca,
                               ros2_cmd_vel=a.ros2_cmd_vel, robots=robots)
    except (ConfigError, OSError) as e:
        print(f"mazebot certs: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {a.out}: CA {a.out / CA_CERT}, certificates "
          f"{', '.join(p.name for p in pems)}, credentials and ACL for "
          + (f"the fleet {a.robots}" if a.robots else f"namespace {a.namespace}"))
    return 0
