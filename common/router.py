"""``mazebot router``: a Zenoh router (a Python session in router mode) from a config file,
always authenticating its clients and enforcing the access-control list of a secrets folder
(:mod:`mazebot.common.security`, docs/security.md)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Mapping
from pathlib import Path

import zenoh

from . import security as S
from .bus import StopFlag, configure_logging, downsampling
from .config import deploy_path
from .errors import ConfigError

log = logging.getLogger("mazebot.router")


def _endpoints(conf: zenoh.Config, key: str) -> list[str]:
    """A config's endpoints, whether given as a list or per mode (``{router: [...]}``)."""
    try:
        raw = json.loads(conf.get_json(key))
    except (zenoh.ZError, ValueError):
        return []
    if isinstance(raw, dict):
        return [str(e) for v in raw.values() for e in (v if isinstance(v, list) else [v])]
    return [str(e) for e in raw] if isinstance(raw, list) else []


SAMPLED_PROTOCOL = "unixsock-stream"


def router_config(config_file: Path, *, secrets: Path, name: str = "router",
                  listen: list[str] | None = None,
                  connect: list[str] | None = None, sampled_socket: str = "",
                  sample: Mapping[str, float] | None = None) -> zenoh.Config:
    """A router config from a JSON5 file, with listen/connect endpoints overridden, the
    authentication and access control of ``secrets`` (as the identity ``name`` towards other
    routers) and, when an endpoint is ``tls/``, mutual TLS with ``name``'s certificate.

    ``sampled_socket``: also listen on that Unix socket, and send the clients connected
    there each key of ``sample`` at most that many times a second (zenoh's egress
    downsampling, which selects links by protocol: so no other endpoint may be a Unix
    socket). A live view connects there: what it would drop anyway is never written to it,
    and costs the lockstep pipeline nothing on a busy machine.

    Refused (ConfigError): an endpoint beyond loopback that is not ``tls/``."""
    try:
        conf = zenoh.Config.from_file(str(config_file))
    except (OSError, zenoh.ZError) as e:
        raise ConfigError(f"{config_file}: cannot load zenoh router config: {e}") from e
    conf.insert_json5("mode", '"router"')
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if sampled_socket:
        taken = [ep for ep in _endpoints(conf, "listen/endpoints")
                 if S.endpoint_host(ep)[0] == SAMPLED_PROTOCOL]
        if taken:
            raise ConfigError(f"{config_file}: listens on {taken[0]}: a Unix socket endpoint "
                              "cannot be used with --sampled-socket (its clients are the "
                              "sampled ones)")
        free_socket_path(Path(sampled_socket))
        conf.insert_json5("listen/endpoints", json.dumps(
            [*_endpoints(conf, "listen/endpoints"), f"{SAMPLED_PROTOCOL}/{sampled_socket}"]))
        rules = downsampling("sampled_clients", sample or {}, flow="egress",
                             link_protocols=[SAMPLED_PROTOCOL])
        if rules:
            conf.insert_json5("downsampling", json.dumps(rules))
    listening = _endpoints(conf, "listen/endpoints")
    dialled = _endpoints(conf, "connect/endpoints")
    S.check_listen(listening, what=f"{config_file} (listen)")
    S.check_listen(dialled, what=f"{config_file} (connect)")
    secrets = Path(secrets)
    cred = S.read_credentials(S.credentials_file(secrets, name))
    users = secrets / S.USERS_FILE
    if not users.exists():
        raise ConfigError(f"{users}: missing (the router's user dictionary)")
    conf.insert_json5("transport/auth/usrpwd", json.dumps(
        {"user": cred.user, "password": cred.password, "dictionary_file": str(users)}))
    conf.insert_json5("access_control", json.dumps(S.load_acl(secrets)))
    if any(S.endpoint_host(ep)[0] == "tls" for ep in listening + dialled):
        conf.insert_json5("transport/link/tls", json.dumps(S.tls_settings(secrets, name)))
    return conf


def free_socket_path(path: Path) -> None:
    """Make ``path`` free for a new Unix socket: a socket file nobody accepts on (a router
    that was killed) is removed; anything else there is a ConfigError."""
    import socket
    import stat

    try:
        mode = path.lstat().st_mode
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(mode):
        raise ConfigError(f"--sampled-socket {path}: exists and is not a socket")
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        try:
            probe.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            path.unlink(missing_ok=True)
            return
    raise ConfigError(f"--sampled-socket {path}: another router is listening there")


def parse_sample(items: list[str] | None) -> dict[str, float]:
    """``KEY=HZ`` flags -> {key: hz}; a malformed one is a ConfigError naming it."""
    out: dict[str, float] = {}
    for item in items or []:
        key, sep, hz = item.rpartition("=")
        try:
            rate = float(hz)
        except ValueError:
            rate = -1.0
        if not sep or not key or not rate > 0:
            raise ConfigError(f"--sample {item}: expected KEY=HZ with HZ > 0")
        out[key] = rate
    return out


def resolve_secrets(secrets: Path | None, *, namespace: str) -> Path:
    """The router's secrets folder: ``secrets`` (generated for ``namespace`` when it holds
    none yet), or $MAZEBOT_SECRETS; neither is a ConfigError: a router never runs open."""
    folder = secrets or (Path(os.environ[S.SECRETS_ENV]) if os.environ.get(S.SECRETS_ENV)
                         else None)
    if folder is None:
        raise ConfigError("--secrets DIR is required: every router authenticates its clients "
                          "(a new folder gets fresh credentials; see docs/security.md)")
    if not (folder / S.USERS_FILE).exists() and not (folder / S.ACL_FILE).exists():
        S.write_secrets(folder, namespace=namespace)
        log.info("wrote fresh credentials for namespace %s in %s", namespace, folder)
    return folder


def main(config_file: Path, *, secrets: Path, name: str = "router",
         listen: list[str] | None = None, connect: list[str] | None = None,
         sampled_socket: str = "", sample: Mapping[str, float] | None = None) -> int:
    conf = router_config(config_file, secrets=secrets, name=name, listen=listen,
                         connect=connect, sampled_socket=sampled_socket, sample=sample)
    stop = StopFlag().install()
    with zenoh.open(conf) as session:
        log.info("router %s listening on %s", session.zid(), listen or "config endpoints")
        print(f"router ready zid={session.zid()}", flush=True)
        stop.wait()
    log.info("router stopped")
    return 0


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot router", description=__doc__)
    p.add_argument("--config", type=Path, default=None,
                   help="zenoh router config (JSON5; default zenoh/router.json5 of the config "
                        "folder or deploy/)")
    p.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                   help="config folder whose files override the shipped deploy/ files")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447; beyond loopback "
                        "only tls/ (repeatable)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="another router to connect to (multi-host: tls/; repeatable)")
    p.add_argument("--secrets", type=Path, default=None, metavar="DIR",
                   help="credentials, access-control list and certificates (default "
                        "$MAZEBOT_SECRETS; a folder without them gets fresh ones)")
    p.add_argument("--name", default="router",
                   help="this router's identity in the secrets folder: its password and "
                        "certificate towards other routers (multi-host: the host name)")
    p.add_argument("--namespace", default="bot",
                   help="namespace of freshly generated credentials (default bot)")
    p.add_argument("--sampled-socket", default="", metavar="PATH",
                   help="also listen on this Unix socket; its clients get each --sample key "
                        "at most at its rate (a live view)")
    p.add_argument("--sample", action="append", metavar="KEY=HZ",
                   help="with --sampled-socket: the most samples per second of KEY sent "
                        "there (repeatable)")
    p.add_argument("--log-level", default="INFO")
    a = p.parse_args(argv)
    configure_logging(a.log_level)
    try:
        config = a.config or deploy_path("zenoh/router.json5", config_dir=a.config_dir)
        secrets = resolve_secrets(a.secrets, namespace=a.namespace)
        return main(config, secrets=secrets, name=a.name, listen=a.listen, connect=a.connect,
                    sampled_socket=a.sampled_socket, sample=parse_sample(a.sample))
    except ConfigError as e:
        print(f"mazebot router: error: {e}", file=sys.stderr)
        return 2
    except zenoh.ZError as e:
        print(f"mazebot router: error: cannot start: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
