"""``mazebot topic list|echo|hz``: look at a running stack's bus, in ROS 2's words.

- ``topic list``: listens for ``--window`` seconds to everything under the namespace and
  prints each key seen with its message type, how many samples came, and its publishers
  (the registry's, each marked ``alive`` when its liveliness token is there); then the
  services alive. ``--all`` also lists the registered topics nobody published.
- ``topic echo KEY``: each message on KEY (``odom`` or ``bot/odom``), decoded into its type
  and printed field by field (``---`` between messages, as ``ros2 topic echo``), or with
  ``--json`` the payload itself, one line each. ``--once`` stops after the first.
- ``topic hz KEY``: the rate at which messages arrive (wall clock, as ``ros2 topic hz``;
  ``--stamps`` uses their simulation-time stamps instead): average rate and the min, max and
  standard deviation of the interval, over the last ``--window`` intervals, once a second.

All of them join any running stack with the bus flags (``--connect tcp/HOST:PORT``,
``--namespace``); they only subscribe and never publish.
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, Bus, StopFlag
from mazebot.common.errors import ConfigError
from mazebot.common.messages import decode
from mazebot.common.pipeline import publishers_of
from mazebot.common.pipes import quiet_broken_pipe
from mazebot.common.service import add_bus_args, bus_config, run_cli

#: How long a tool waits for a router before giving up.
CONNECT_TIMEOUT_S = 10.0


def resolve_key(name: str, namespace: str) -> str:
    """A topic name (``odom``), a suffix or a key (``bot/odom``) -> the key expression."""
    if name in T.BY_NAME:
        return T.BY_NAME[name].key(namespace)
    if name.startswith(f"{namespace}/"):
        return name
    heads = {t.suffix.split("/", 1)[0] for t in T.TOPICS} | {"state", "alive", "foxglove"}
    if "/" in name and name.split("/", 1)[0] not in heads:
        return name  # a key of another namespace
    return f"{namespace}/{name}"


def type_name(key: str, namespace: str) -> str:
    t = T.topic_for_key(key, namespace)
    return f"mazebot.{t.type.__name__}" if t is not None else "(unregistered)"


# ----- list ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicInfo:
    key: str
    type: str
    count: int
    publishers: list[tuple[str, bool]]  # (service, alive)


def list_topics(bus: BaseBus, *, window_s: float, include_all: bool = False,
                stop: StopFlag | None = None) -> tuple[list[TopicInfo], set[str]]:
    """Keys seen under the namespace during ``window_s`` and the services alive."""
    seen: Counter[str] = Counter()
    bus.subscribe_raw(T.all_topics_key(bus.ns), lambda k, d, ts: seen.update([k]))
    (stop or StopFlag()).wait(window_s)  # the listening window itself
    alive = bus.alive_services(timeout_s=1.0)
    counts = dict(seen)
    if include_all:
        for each in T.TOPICS:
            counts.setdefault(each.key(bus.ns), 0)
    out = []
    for key in sorted(counts):
        t = T.topic_for_key(key, bus.ns)
        source = t.source_of(key) if t is not None and hasattr(t, "source_of") else None
        pubs = [source] if source else (list(publishers_of(t.suffix)) if t is not None
                                        else [])
        out.append(TopicInfo(key, type_name(key, bus.ns), counts[key],
                             [(p, p in alive) for p in pubs]))
    return out, alive


def format_list(topics: list[TopicInfo], alive: set[str], *, window_s: float) -> str:
    if not topics:
        lines = [f"no messages in {window_s:g} s"]
    else:
        w = max(len(t.key) for t in topics)
        tw = max(len(t.type) for t in topics)
        lines = [f"{'KEY':<{w}}  {'TYPE':<{tw}}  {'MSGS':>5}  PUBLISHERS"]
        for t in topics:
            pubs = ", ".join(f"{p} ({'alive' if a else 'not seen'})" for p, a in t.publishers)
            lines.append(f"{t.key:<{w}}  {t.type:<{tw}}  {t.count:>5}  {pubs or '-'}")
    lines.append(f"alive: {', '.join(sorted(alive)) or '(none)'}")
    return "\n".join(lines)


# ----- echo ----------------------------------------------------------------------------------
def _to_builtins(msg: msgspec.Struct) -> Any:
    return msgspec.to_builtins(msg)


def format_fields(value: Any, indent: int = 0) -> list[str]:
    """``ros2 topic echo``'s layout: ``field: value``, nested structures indented, lists of
    numbers on one line."""
    pad = "  " * indent
    lines: list[str] = []
    if isinstance(value, dict):
        for k, v in value.items():
            if isinstance(v, dict) or (isinstance(v, list) and v and isinstance(v[0], dict)):
                lines.append(f"{pad}{k}:")
                lines += format_fields(v, indent + 1)
            else:
                lines.append(f"{pad}{k}: {_scalar(v)}")
    elif isinstance(value, list):
        for v in value:
            sub = format_fields(v, indent + 1)
            lines.append(f"{pad}- {sub[0].strip()}" if sub else f"{pad}-")
            lines += sub[1:]
    else:
        lines.append(f"{pad}{_scalar(value)}")
    return lines


def _scalar(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    if isinstance(v, str):
        return f"'{v}'"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def echo(bus: BaseBus, key: str, stop: StopFlag, *, as_json: bool, once: bool,
         count: int = 0, timeout_s: float = 0.0) -> int:
    """Print each message on ``key`` until ``stop``/``once``/``count``; exit 1 when
    ``timeout_s`` passes without a message."""
    q: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=1000)

    def on_sample(k: str, d: bytes, _ts: int | None) -> None:
        try:
            q.put_nowait((k, d))
        except queue.Full:  # a slow terminal: drop rather than hold up the bus
            pass

    bus.subscribe_raw(key, on_sample)
    printed = 0
    last = time.monotonic()
    while not stop.is_set():
        try:
            k, data = q.get(timeout=0.1)
        except queue.Empty:
            if timeout_s and time.monotonic() - last > timeout_s:
                print(f"mazebot topic echo: no message on {key} in {timeout_s:g} s",
                      file=sys.stderr)
                return 1
            continue
        last = time.monotonic()
        if as_json:
            sys.stdout.write(data.decode(errors="replace") + "\n")
        else:
            t = T.topic_for_key(k, bus.ns)
            lines: list[str]
            if t is None:
                lines = [data.decode(errors="replace")]
            else:
                try:
                    lines = format_fields(_to_builtins(decode(data, t.type)))
                except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as e:
                    lines = [f"# malformed {t.type.__name__} on {k}: {e}",
                             data.decode(errors="replace")]
            if k != key:
                lines.insert(0, f"# {k}")
            sys.stdout.write("\n".join(lines) + "\n---\n")
        sys.stdout.flush()
        printed += 1
        if once or (count and printed >= count):
            return 0
    return 0


# ----- hz ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rate:
    """Statistics of the intervals between messages, in seconds."""

    rate_hz: float
    min_s: float
    max_s: float
    std_s: float
    window: int


def rate_of(times_s: list[float]) -> Rate | None:
    """From arrival (or stamp) times in seconds, at least two."""
    if len(times_s) < 2:
        return None
    gaps = [b - a for a, b in zip(times_s, times_s[1:], strict=False)]
    mean = sum(gaps) / len(gaps)
    std = math.sqrt(sum((g - mean) ** 2 for g in gaps) / len(gaps))
    return Rate(1.0 / mean if mean > 0 else math.inf, min(gaps), max(gaps), std, len(gaps))


def format_rate(r: Rate) -> str:
    return (f"average rate: {r.rate_hz:.3f}\n"
            f"\tmin: {r.min_s:.3f}s max: {r.max_s:.3f}s std dev: {r.std_s:.5f}s "
            f"window: {r.window}")


class _Stamp(msgspec.Struct):
    stamp_ns: int


_stamp = msgspec.json.Decoder(_Stamp)


def hz(bus: BaseBus, key: str, stop: StopFlag, *, window: int, stamps: bool,
       duration_s: float = 0.0, every_s: float = 1.0) -> int:
    """Print the rate of ``key`` every ``every_s`` until ``stop`` or ``duration_s``."""
    times: deque[float] = deque(maxlen=window + 1)

    def on_sample(_k: str, data: bytes, _ts: int | None) -> None:
        if stamps:
            try:
                times.append(_stamp.decode(data).stamp_ns / 1e9)
            except (msgspec.DecodeError, msgspec.ValidationError):
                return
        else:
            times.append(time.monotonic())

    bus.subscribe_raw(key, on_sample)
    start = time.monotonic()
    next_print = start + every_s
    while not stop.wait(0.05):
        now = time.monotonic()
        if now >= next_print:
            next_print = now + every_s
            r = rate_of(sorted(times) if stamps else list(times))
            print(format_rate(r) if r else f"no new messages on {key}" if not times
                  else f"one message on {key} so far", flush=True)
        if duration_s and now - start >= duration_s:
            break
    return 0


# ----- command line ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot topic", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    ls = sub.add_parser("list", help="keys seen, their types and publishers")
    ls.add_argument("--window", type=float, default=1.0, metavar="S",
                    help="seconds to listen (default 1)")
    ls.add_argument("--all", action="store_true",
                    help="also the registered topics nobody published in the window")
    e = sub.add_parser("echo", help="print the messages on a key")
    e.add_argument("key", help="topic name (odom) or key (bot/odom)")
    e.add_argument("--once", action="store_true", help="stop after the first message")
    e.add_argument("--json", action="store_true", help="the payloads as received, a line each")
    e.add_argument("--count", type=int, default=0, metavar="N", help="stop after N messages")
    e.add_argument("--timeout", type=float, default=0.0, metavar="S",
                   help="exit 1 when no message came for S seconds (default: wait)")
    h = sub.add_parser("hz", help="the rate of a key")
    h.add_argument("key", help="topic name (odom) or key (bot/odom)")
    h.add_argument("--window", type=int, default=100, metavar="N",
                   help="intervals to average over (default 100)")
    h.add_argument("--stamps", action="store_true",
                   help="simulation time (the messages' stamp_ns), not arrival time")
    h.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    for sp in (ls, e, h):
        add_bus_args(sp)
    return p


def _run(args: argparse.Namespace) -> int:
    cfg = bus_config(args)
    stop = StopFlag().install()
    if args.cmd in ("echo", "hz") and not args.key.strip():
        raise ConfigError("KEY: empty")
    with Bus(cfg, "topic", connect_timeout_s=CONNECT_TIMEOUT_S) as bus:
        if args.cmd == "list":
            topics, alive = list_topics(bus, window_s=args.window, include_all=args.all,
                                        stop=stop)
            print(format_list(topics, alive, window_s=args.window))
            return 0
        key = resolve_key(args.key, bus.ns)
        if args.cmd == "echo":
            return echo(bus, key, stop, as_json=args.json, once=args.once, count=args.count,
                        timeout_s=args.timeout)
        return hz(bus, key, stop, window=args.window, stamps=args.stamps,
                  duration_s=args.duration)


def cli(argv: list[str] | None = None) -> int:
    return quiet_broken_pipe(lambda: run_cli("mazebot topic", _run, build_parser(), argv))
