"""``mazebot view``: watch the running stack live in Foxglove.

Serves the Foxglove WebSocket protocol (foxglove-sdk's server) on ws://127.0.0.1:8765 by
default. Open Foxglove, "Open connection", Foxglove WebSocket, ws://127.0.0.1:8765, then
import the layout deploy/foxglove/layout.json. The view subscribes to every topic under the
namespace as a plain subscriber (no lockstep answer, nobody waits for it) and drops samples
rather than hold anything up.

With --wait-for-client it declares its liveliness token only once a Foxglove client has
subscribed: a simulator told to await the view (mazebot run --wait-for-client) starts its
clock then, and the client sees the run from its first tick. With --linger S it keeps
serving S seconds after it is told to stop (the run's end, in a stack).

Loopback only, unless a TLS certificate and key are given (then wss:// only).
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import logging
import socket
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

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

#: The longest ``--linger``: a stack's launchers wait about a minute for a stopping service
#: before they give up on it.
MAX_LINGER_S = 50.0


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
    #: Declare the liveliness token only once a client has subscribed (a simulator that
    #: awaits the view then starts with a client watching).
    wait_for_client: bool = False
    #: Keep serving this long after being told to stop, seconds (at most MAX_LINGER_S).
    linger_s: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_LINGER_S)] = 0.0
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


def check_linger(seconds: float) -> float:
    """A ``--linger`` value: 0 to MAX_LINGER_S seconds (ConfigError otherwise)."""
    if not 0.0 <= seconds <= MAX_LINGER_S:  # also refuses nan
        raise ConfigError(f"--linger {seconds:g}: expected 0 to {MAX_LINGER_S:g} seconds")
    return seconds


def in_stack(cfg: ViewConfig, stack: Any) -> ViewConfig:
    """``cfg`` (a view.toml) with a stack's view options: ``stack`` is a
    ``services.launch.config.StackConfig`` (its ``view_port``, ``view_wait_for_client``,
    ``view_linger_s``)."""
    return override(cfg, port=stack.view_port, wait_for_client=stack.view_wait_for_client or None,
                    linger_s=check_linger(stack.view_linger_s) or None)


def check_can_serve(cfg: ViewConfig) -> None:
    """Refuse an address the view could not serve on, before anything of a stack starts: no
    TLS beyond loopback (:func:`tls_files`), or the port in use (another view, anything
    else). Tried by binding a socket as the server does (with address reuse, so connections
    of an earlier server still closing do not count) and closing it at once; port 0 (any
    free one) always passes."""
    tls_files(cfg)
    if cfg.port == 0:
        return
    try:
        infos = socket.getaddrinfo(cfg.host.strip("[]"), cfg.port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ConfigError(f"view: cannot serve on {cfg.host}:{cfg.port}: {e.strerror}") from e
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
            s.listen(1)
        except OSError as e:
            why = ("the port is in use (another live view? --view-port N, or 0 for any free "
                   "port)" if e.errno == errno.EADDRINUSE else e.strerror)
            raise ConfigError(f"view: cannot serve on {cfg.host}:{cfg.port}: {why}") from e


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


def _linger(view: LiveView, seconds: float, say: Callable[[str], None],
            interrupt: StopFlag | None) -> None:
    """Keep serving ``seconds`` more, or until ``interrupt`` is set (the run's own signal
    flag, on the in-memory bus) or a second signal comes (a process's)."""
    if seconds <= 0 or (interrupt is not None and interrupt.is_set()):
        return  # an interrupted run wants to stop, not to look on
    say(f"live view: the run has ended; {view.url} stays up {seconds:g} s more (Ctrl-C: "
        "stop now)")
    try:
        (interrupt.event if interrupt is not None else threading.Event()).wait(seconds)
    except KeyboardInterrupt:  # the second signal to this process: stop now, quietly
        log.info("view: second signal: stopping now")


def serve(bus: BaseBus, view: LiveView, stop: StopFlag, *, maze_retry_s: float = 1.0,
          announce: bool = True, wait_for_client: bool = False, linger_s: float = 0.0,
          say: Callable[[str], None] | None = None, interrupt: StopFlag | None = None) -> int:
    """Feed ``view`` from ``bus`` until ``stop``, then serve ``linger_s`` more; closes both.
    ``wait_for_client``: the liveliness token only once a client has subscribed. ``say``
    prints the progress lines (default: stdout when ``announce``, else the log). Exit code
    0."""
    if say is None:
        say = (lambda text: print(text, flush=True)) if announce else \
            (lambda text: log.info("%s", text))
    fetch_stop = threading.Event()
    try:
        view.attach(bus)
        fetcher = threading.Thread(target=_fetch_maze, name="view-maze", daemon=True,
                                   args=(bus, view, fetch_stop, maze_retry_s))
        fetcher.start()
        line = f"view ready: {bus.ns}/* on {view.url}"
        if announce:
            print(line, flush=True)
        else:
            log.info("%s", line)
        if wait_for_client:
            say(f"live view: waiting for a Foxglove client to subscribe on {view.url}; the "
                "run starts then")
            if view.wait_for_client(stop):
                say("live view: a client has subscribed")
        if not stop.is_set():
            bus.declare_alive()  # a simulator awaiting the view starts now
        while not stop.wait(0.2):
            pass
        fetch_stop.set()
        _linger(view, linger_s, say, interrupt)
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
    return serve(bus, view, stop, maze_retry_s=cfg.maze_retry_s,
                 wait_for_client=cfg.wait_for_client, linger_s=cfg.linger_s)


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
    p.add_argument("--wait-for-client", action="store_true", default=None,
                   help="declare the liveliness token only once a Foxglove client has "
                        "subscribed: a simulator awaiting the view (--await view) starts then")
    p.add_argument("--linger", type=float, default=None, metavar="S",
                   help=f"keep serving S seconds after the stop signal (at most "
                        f"{MAX_LINGER_S:g}; a second signal stops at once)")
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
    return override(cfg, host=host, port=port, tls_cert=args.tls_cert, tls_key=args.tls_key,
                    wait_for_client=args.wait_for_client,
                    linger_s=None if args.linger is None else check_linger(args.linger))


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

    cfg = in_stack(load_config(ctx.config_path(), ViewConfig), ctx.stack)
    view = start_view(cfg, namespace=ctx.stack.namespace)
    ctx.handles[ctx.service.name] = view
    ctx.say(f"  {view_line(view.url)}")
    bus = ctx.bus()
    # Built in the run's main thread: the flag its signals set, if it installed one.
    interrupt = StopFlag.installed
    return lambda: serve(bus, view, ctx.stop, maze_retry_s=cfg.maze_retry_s, announce=False,
                         wait_for_client=cfg.wait_for_client, linger_s=cfg.linger_s,
                         say=lambda text: ctx.say(f"  {text}"), interrupt=interrupt)


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot view", _run, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(cli())
