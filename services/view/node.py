"""``mazebot view``: watch the running stack live in Foxglove.

Serves the Foxglove WebSocket protocol (foxglove-sdk's server) on ws://127.0.0.1:8765 by
default. Open Foxglove, "Open connection", Foxglove WebSocket, ws://127.0.0.1:8765, then
import the layout deploy/foxglove/layout.json. The view subscribes to every topic under the
namespace as a plain subscriber (no lockstep answer, nobody waits for it) and drops samples
rather than hold anything up.

Loopback only, unless a TLS certificate and key are given (then wss:// only).
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, Bus, BusConfig, StopFlag
from mazebot.common.config import override
from mazebot.common.errors import ConfigError
from mazebot.common.service import (
    add_bus_args,
    bus_config,
    lower_priority,
    run_cli,
    service_config,
)
from mazebot.common.threadctx import ThreadContext
from mazebot.services.recorder.foxglove import SceneConfig
from mazebot.services.view import view_line

from .live import LiveView

log = logging.getLogger("mazebot.view")


class ViewConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``deploy/view.toml``."""

    host: str = "127.0.0.1"
    port: int = 8765
    name: str = "mazebot"
    queue_size: int = 2048
    tls_cert: str = ""
    tls_key: str = ""
    maze_retry_s: float = 1.0
    #: The topics that carry a state every tick (odometry, scan, wall map, command, the
    #: recorder's acks) are taken in at most this often per second on Zenoh; 0 = every
    #: sample. A lockstep run going 30 times faster than real time publishes each at
    #: 300 Hz: a display needs far fewer, and every sample the view takes costs CPU the
    #: pipeline would use. The plan is always taken in full (the move count needs every
    #: arrival).
    sample_hz: Annotated[float, msgspec.Meta(ge=0.0)] = 20.0
    #: Added to the view process's nice value at start (its threads inherit it): on a
    #: machine the pipeline keeps busy, the scheduler gives the view what is left over
    #: rather than an equal share. 0 = unchanged.
    nice: Annotated[int, msgspec.Meta(ge=0, le=19)] = 10
    scene: SceneConfig = msgspec.field(default_factory=SceneConfig)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def parse_listen(text: str, *, default_port: int) -> tuple[str, int]:
    """``HOST[:PORT]`` (``[::1]:PORT`` for IPv6) -> (host, port)."""
    host, port = text, default_port
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            raise ConfigError(f"--listen {text!r}: expected HOST[:PORT]")
        host, rest = text[1:end], text[end + 1:]
        if rest:
            port = _port(rest.removeprefix(":"), text)
    elif text.count(":") == 1:
        host, p = text.split(":")
        port = _port(p, text)
    if not host:
        raise ConfigError(f"--listen {text!r}: no host")
    return host, port


def _port(text: str, whole: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise ConfigError(f"--listen {whole!r}: port {text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"--listen {whole!r}: port {port} out of range")
    return port


def _read(path: str, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as e:
        raise ConfigError(f"{what} {path}: {e.strerror}") from None


def tls_files(cfg: ViewConfig) -> tuple[bytes | None, bytes | None]:
    """The TLS certificate and key, or (None, None); a non-loopback host needs both."""
    if bool(cfg.tls_cert) != bool(cfg.tls_key):
        raise ConfigError("view: tls_cert and tls_key go together (--tls-cert, --tls-key)")
    if not cfg.tls_cert:
        if not is_loopback(cfg.host):
            raise ConfigError(
                f"view: refusing to listen on {cfg.host} without TLS: the live view shows "
                "everything on the bus; give --tls-cert and --tls-key (PEM) to serve wss:// "
                "beyond loopback, or listen on 127.0.0.1")
        return None, None
    return _read(cfg.tls_cert, "--tls-cert"), _read(cfg.tls_key, "--tls-key")


def start_view(cfg: ViewConfig, *, namespace: str, sampled: bool = False) -> LiveView:
    """The live view's server, started (checks the address and TLS first). ``sampled``:
    its bus takes the state topics in at ``cfg.sample_hz`` (see :func:`sampled_rates`)."""
    cert, key = tls_files(cfg)
    try:
        return LiveView(namespace=namespace, host=cfg.host, port=cfg.port, name=cfg.name,
                        queue_size=cfg.queue_size, scene=cfg.scene, tls_cert=cert,
                        tls_key=key, sampled=sampled)
    except Exception as e:  # the SDK raises its own error types for bind failures
        raise ConfigError(f"view: cannot serve on {cfg.host}:{cfg.port}: {e}") from None


def _fetch_maze(bus: BaseBus, view: LiveView, stop: threading.Event, retry_s: float) -> None:
    while not stop.is_set():
        info = bus.fetch(T.MAZE, timeout_s=retry_s)
        if info is not None:
            view.set_maze(info)
            return
        stop.wait(retry_s)


def serve(bus: BaseBus, view: LiveView, stop: StopFlag, *, maze_retry_s: float = 1.0,
          announce: bool = True) -> int:
    """Feed ``view`` from ``bus`` until ``stop``; closes both. Exit code 0."""
    fetch_stop = threading.Event()
    try:
        view.attach(bus)
        fetcher = threading.Thread(target=_fetch_maze, name="view-maze", daemon=True,
                                   args=(bus, view, fetch_stop, maze_retry_s))
        fetcher.start()
        bus.declare_alive()
        line = f"view ready: {bus.ns}/* on {view.url}"
        if announce:
            print(line, flush=True)
        else:
            log.info("%s", line)
        while not stop.wait(0.2):
            pass
        fetch_stop.set()
        fetcher.join(timeout=maze_retry_s + 2.0)
    finally:
        bus.close()
        s = view.stats()
        view.close()
    log.info("view stopped: %d samples, %d dropped, %d malformed, %d Foxglove messages sent; "
             "samples per key: %s", s.received, s.dropped, s.malformed, s.sent,
             " ".join(f"{k}={n}" for k, n in sorted(view.counts.items())))
    return 0


#: Topics a view samples (``ViewConfig.sample_hz``): each sample is a whole state.
SAMPLED = (T.ODOM, T.SCAN, T.OBSTACLES, T.CMD_VEL, T.RECORDER_ACK)


def sampled_rates(cfg: ViewConfig, namespace: str) -> dict[str, float]:
    """Key -> the most samples per second the view takes in (none when ``sample_hz`` is 0)."""
    if cfg.sample_hz <= 0:
        return {}
    return {t.key(namespace): cfg.sample_hz for t in SAMPLED}


#: How long ``mazebot view`` waits for its router, as the other tools (0: without limit, as
#: the programs a stack starts, which may come up before their router).
CONNECT_TIMEOUT_S = 10.0


def main(cfg: ViewConfig, bus_cfg: BusConfig, *,
         connect_timeout_s: float | None = CONNECT_TIMEOUT_S) -> int:
    lower_priority(cfg.nice)
    stop = StopFlag().install()
    rates = sampled_rates(cfg, bus_cfg.namespace)
    view = start_view(cfg, namespace=bus_cfg.namespace, sampled=bool(rates))
    try:
        bus = Bus(bus_cfg, "view", max_rate_hz=rates,
                  connect_timeout_s=connect_timeout_s).__enter__()
    except BaseException:
        view.close()
        raise
    return serve(bus, view, stop, maze_retry_s=cfg.maze_retry_s)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                conflict_handler="resolve")
    p.add_argument("--config", type=Path, default=None,
                   help="view TOML (default deploy/view.toml)")
    add_bus_args(p)
    # After the bus flags: this --listen (the WebSocket address) replaces theirs (the view is
    # a client of a router, never a listening zenoh peer).
    p.add_argument("--listen", dest="ws_listen", default=None, metavar="HOST[:PORT]",
                   help="WebSocket address (default 127.0.0.1:8765, from view.toml); a "
                        "non-loopback host needs --tls-cert and --tls-key")
    p.add_argument("--port", type=int, default=None, help="WebSocket port (0: any free)")
    p.add_argument("--tls-cert", default=None, metavar="PEM",
                   help="certificate: serve wss:// only")
    p.add_argument("--tls-key", default=None, metavar="PEM", help="its PKCS#8 private key")
    p.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"give up when no router answers within S seconds (default "
                        f"{CONNECT_TIMEOUT_S:g}; 0: keep trying, as under a stack)")
    return p


def load(args: argparse.Namespace) -> ViewConfig:
    cfg = service_config(args.config, "view.toml", ViewConfig)
    host, port = cfg.host, cfg.port
    if args.ws_listen:
        host, port = parse_listen(args.ws_listen, default_port=port)
    if args.port is not None:
        port = _port(str(args.port), str(args.port))
    return override(cfg, host=host, port=port, tls_cert=args.tls_cert, tls_key=args.tls_key)


def _run(args: argparse.Namespace) -> int:
    cfg = load(args)
    args.listen = None  # the bus's --listen was replaced by the WebSocket's
    timeout = args.connect_timeout
    return main(cfg, bus_config(args), connect_timeout_s=timeout if timeout > 0 else None)


def thread(ctx: ThreadContext) -> Callable[[], int]:
    """The live view as a thread of an in-process stack (common.pipeline). Its server
    starts here, so its port is known (``ctx.handles["view"]``) before any thread runs;
    nobody waits for it."""
    from mazebot.common.config import load_config

    cfg = load_config(ctx.config_path(), ViewConfig)
    if ctx.stack.view_port is not None:
        cfg = override(cfg, port=ctx.stack.view_port)
    view = start_view(cfg, namespace=ctx.stack.namespace)
    ctx.handles[ctx.service.name] = view
    ctx.say(f"  {view_line(view.url)}")
    bus = ctx.bus()
    return lambda: serve(bus, view, ctx.stop, maze_retry_s=cfg.maze_retry_s, announce=False)


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot view", _run, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(cli())
