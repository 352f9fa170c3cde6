"""``mazebot replay FILE``: republish a recording on its keys, in file order.

``mazebot replay FILE [--topics odom scan ...] [--rate R | --lockstep] [--loop]
[--start-offset S] [--remap NS]`` republishes the recorded bytes of the bus topics (not the
Foxglove channels nor the recorded maze) in file order: messages with equal stamps keep their
file order. ``--rate R`` paces the stamps at R times real time (default 1). ``--lockstep``
plays the simulator's part instead: it publishes tick k's recorded messages and waits until
the live services answer tick k on the recorded topics that are *not* being replayed (e.g.
``--topics odom scan`` with a live range_detect waits for ``obstacles`` k), re-sending the
tick after ``--resend`` seconds like the simulator; with nothing left to answer it plays as
fast as the bus takes it. A progress bar goes to stderr.

The replay's session gives up when no router answers within ``--connect-timeout`` seconds
(default 10): exit 2 naming the endpoints. A truncated recording is replayed up to its last
complete chunk, with a warning, and the exit code is then 3 (as for ``mazebot bag info``).
A malformed one (a chunk past ``--max-chunk-mib``, lengths past the file) is refused before
anything is published: exit 2. Recorded messages with a number not finite or past ±1e9,
or stamped far outside the run's time span (which would stall the pacing), are left out,
and stderr says how many.

``mazebot replay FILE --into planner ...`` feeds a planner its recorded inputs in lockstep
and compares its plans (the options under "replay into a service" below).
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag, TypedPublisher
from mazebot.common.errors import MazebotError
from mazebot.common.recording import (
    Bag,
    BagMessage,
    Recording,
    add_max_chunk_arg,
    bag_screen,
    chunk_cap,
    read_bag,
)
from mazebot.common.service import add_bus_args, bus_config, run_cli

from .baginfo import EXIT_TRUNCATED
from .playback import DEFAULT_CONNECT_TIMEOUT_S, Progress, wait_matching
from .replay_planner import replay_into_planner

log = logging.getLogger("mazebot.replay")


# ----- pure core -----------------------------------------------------------------------------
def bus_messages(bag: Bag, *, topics: Iterable[str] | None = None,
                 start_offset_s: float = 0.0) -> list[tuple[T.Topic, BagMessage]]:
    """The recorded bus-topic messages to replay, in file order: only registered topics
    (``topics`` names or keys narrow them), from ``start_offset_s`` after the first stamp.

    The bytes are replayed as recorded. A payload that does not decode (the recorder keeps
    them, for debugging) is left out, since every receiver would drop it, and so is one the
    recording's :class:`~mazebot.common.screen.Screen` does not keep (a number not
    finite or huge, a stamp far outside the run); the numbers left out are said on
    stderr."""
    ns = bag.namespace
    wanted = list(T.TOPICS)
    if topics:
        names = set()
        for name in topics:
            t = T.topic_for_key(name, ns) if "/" in name else None
            names.add((t or T.topic(name)).name)
        wanted = [t for t in T.TOPICS if t.name in names]
    recording = Recording(bag, namespace=ns, topics=wanted)
    screen = bag_screen(bag)
    picked = [(t, m) for t, m, msg in recording if screen.keep(m, msg)]
    if recording.skipped_total:
        n = recording.skipped_total
        print(f"replay: left out {n} recorded message{'s' if n > 1 else ''} that "
              f"{'do' if n > 1 else 'does'} not decode ({', '.join(recording.skipped)})",
              file=sys.stderr)
    if screen.total:
        print(f"replay: left out {screen.total} recorded message"
              f"{'s' if screen.total > 1 else ''}: {screen.summary()}", file=sys.stderr)
    if not picked:
        return []
    t0 = min(m.log_time_ns for _, m in picked)
    start = t0 + int(round(start_offset_s * 1e9))
    return [(t, m) for t, m in picked if m.log_time_ns >= start]


@dataclass(frozen=True)
class TickGroup:
    """Consecutive recorded messages (file order) sharing one stamp."""

    stamp_ns: int
    items: list[tuple[T.Topic, BagMessage]]


def tick_groups(items: Sequence[tuple[T.Topic, BagMessage]]) -> list[TickGroup]:
    """Split messages in file order where the stamp changes."""
    out: list[TickGroup] = []
    for t, m in items:
        if out and out[-1].stamp_ns == m.log_time_ns:
            out[-1].items.append((t, m))
        else:
            out.append(TickGroup(m.log_time_ns, [(t, m)]))
    return out


def expected_answers(bag: Bag, replayed: set[str]) -> dict[int, set[str]]:
    """stamp -> names of recorded topics, not replayed, that carry a message of that stamp
    (what the live services must answer in lockstep)."""
    awaited = [t for t in T.TOPICS if t.name not in replayed
               and t not in (T.EVENTS, T.RECORDER_ACK)]
    out: dict[int, set[str]] = {}
    for t, m in Recording(bag, namespace=bag.namespace, topics=awaited).undecoded():
        out.setdefault(m.log_time_ns, set()).add(t.name)
    return out


def pace(items: Sequence[tuple[T.Topic, BagMessage]], rate: float
         ) -> Iterator[tuple[float, T.Topic, BagMessage]]:
    """(seconds after the start at which to publish, topic, message), stamps scaled by
    1/rate; never earlier than the previous message (file order is kept)."""
    if not items:
        return
    t0 = items[0][1].log_time_ns
    last = 0.0
    for t, m in items:
        at = max(last, (m.log_time_ns - t0) / 1e9 / rate)
        last = at
        yield at, t, m


# ----- node ----------------------------------------------------------------------------------
def _pub_key(t: T.Topic, m: BagMessage) -> str:
    """Which publisher replays a record: one per topic, and per sender for events (each
    goes back on its sender's key, so receivers still know who sent it)."""
    src = t.source_of(m.topic)
    return f"{t.name}/{src}" if src else t.name


def _publishers(bus: Bus, items: Sequence[tuple[T.Topic, BagMessage]]
                ) -> dict[str, TypedPublisher]:
    out: dict[str, TypedPublisher] = {}
    for t, m in items:
        k = _pub_key(t, m)
        if k not in out:
            out[k] = bus.publisher(t, source=t.source_of(m.topic))
    return out


def replay(bag: Bag, bus_cfg: BusConfig, *, topics: Sequence[str] | None = None,
           rate: float = 1.0, lockstep: bool = False, loop: bool = False,
           start_offset_s: float = 0.0, resend_s: float = 1.0, max_resends: int = 10,
           progress: bool = True, stop: StopFlag | None = None,
           wait_subscribers_s: float = 2.0,
           connect_timeout_s: float | None = DEFAULT_CONNECT_TIMEOUT_S) -> int:
    """Republish the recording on the bus (namespace ``bus_cfg.namespace``); returns the
    number of messages published. Raises MazebotError when no router answers within
    ``connect_timeout_s``."""
    items = bus_messages(bag, topics=topics, start_offset_s=start_offset_s)
    if not items:
        raise MazebotError(f"{bag.path}: no recorded bus messages to replay"
                           + (f" on {', '.join(topics)}" if topics else ""))
    if rate <= 0:
        raise MazebotError(f"--rate must be > 0, got {rate}")
    stop = stop or StopFlag()
    replayed = {t.name for t, _ in items}
    answers = expected_answers(bag, replayed) if lockstep else {}
    sent = 0
    with Bus(bus_cfg, "replay", connect_timeout_s=connect_timeout_s) as bus:
        pubs = _publishers(bus, items)
        got: queue.Queue[tuple[str, int]] = queue.Queue()
        waited = {n for s in answers.values() for n in s}
        for n in sorted(waited):
            bus.subscribe(T.topic(n), lambda t, m: got.put((t.name, int(m.stamp_ns))))
        bus.declare_alive()
        unmatched = wait_matching(pubs.values(), timeout_s=wait_subscribers_s, stop=stop)
        if unmatched:
            log.info("replay: nobody subscribes to %s yet; publishing anyway",
                     ", ".join(unmatched))
        print(f"replay ready: {len(items)} messages on {', '.join(sorted(pubs))} -> "
              f"{bus.ns}/*", flush=True)
        while not stop.is_set():
            bar = Progress(len(items)) if progress else None
            if lockstep:
                sent += _lockstep(items, pubs, answers, got, stop, resend_s, max_resends, bar)
            else:
                sent += _paced(items, pubs, rate, stop, bar)
            if bar is not None:
                bar.close()
            if not loop:
                break
    return sent


def _paced(items: Sequence[tuple[T.Topic, BagMessage]], pubs: dict[str, TypedPublisher],
           rate: float, stop: StopFlag, bar: Progress | None) -> int:
    start = time.monotonic()
    n = 0
    for at, t, m in pace(items, rate):
        delay = start + at - time.monotonic()
        if delay > 0 and stop.wait(delay):
            break
        if stop.is_set():
            break
        pubs[_pub_key(t, m)].put_raw(m.data)
        n += 1
        if bar is not None:
            bar.update(n, m.log_time_ns)
    return n


def _lockstep(items: Sequence[tuple[T.Topic, BagMessage]], pubs: dict[str, TypedPublisher],
              answers: dict[int, set[str]], got: queue.Queue[tuple[str, int]],
              stop: StopFlag, resend_s: float, max_resends: int, bar: Progress | None) -> int:
    n = 0
    silent: set[str] = set()  # answers nobody gave for a whole tick: stop waiting for them
    for g in tick_groups(items):
        want = set(answers.get(g.stamp_ns, ())) - silent
        for attempt in range(max_resends + 1):
            if stop.is_set():
                return n
            for t, m in g.items:
                pubs[_pub_key(t, m)].put_raw(m.data)
            if attempt == 0:
                n += len(g.items)
            deadline = time.monotonic() + resend_s
            while want and not stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                try:
                    name, stamp = got.get(timeout=min(left, 0.1))
                except queue.Empty:
                    continue
                if stamp == g.stamp_ns:
                    want.discard(name)
            if not want:
                break
            if attempt < max_resends:
                log.warning("replay: no %s for tick %.3f s after %.1f s: re-sending",
                            ", ".join(sorted(want)), g.stamp_ns / 1e9, resend_s)
        else:
            log.warning("replay: tick %.3f s never answered on %s; going on without waiting "
                        "for %s", g.stamp_ns / 1e9, ", ".join(sorted(want)),
                        "it" if len(want) == 1 else "them")
            silent |= want
        if bar is not None:
            bar.update(n, g.stamp_ns)
    return n


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", help="recorded MCAP")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                   help="topic names (odom scan ...) or keys to replay (default: all)")
    pace_g = p.add_mutually_exclusive_group()
    pace_g.add_argument("--rate", type=float, default=None,
                        help="speed factor on the recorded stamps (default 1)")
    pace_g.add_argument("--lockstep", action="store_true",
                        help="tick by tick, waiting for the live services' answers")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds (simulation time)")
    p.add_argument("--remap", default=None, metavar="NS",
                   help="publish under namespace NS (default: the recorded one)")
    p.add_argument("--resend", type=float, default=1.0, metavar="S",
                   help="lockstep: re-send an unanswered tick after S wall seconds")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--wait-subscribers", type=float, default=2.0, metavar="S",
                   help="wait up to S seconds for subscribers before publishing")
    p.add_argument("--connect-timeout", type=float, default=DEFAULT_CONNECT_TIMEOUT_S,
                   metavar="S", help="give up (exit 2) when no router answers within S "
                   f"seconds (default {DEFAULT_CONNECT_TIMEOUT_S:g})")
    add_max_chunk_arg(p)
    into = p.add_argument_group("replay into a service (offline debugging)")
    into.add_argument("--into", choices=("planner",), default=None,
                      help="feed a planner its recorded inputs in lockstep")
    into.add_argument("--planner", default=None,
                      help="planner algorithm (default: the recording's metadata); another "
                           "than the recorded one leaves the plans' planner field out of the "
                           "comparison")
    into.add_argument("--maze", default=None,
                      help="maze file for the planner (default: the recording's metadata, "
                           "else the recorded true maze)")
    into.add_argument("--compare", action=argparse.BooleanOptionalAction, default=True,
                      help="compare every plan with the recorded one, exit 1 on a difference "
                           "(the default; --no-compare only feeds the planner)")
    into.add_argument("--ignore", action="append", default=[], metavar="FIELD",
                      help="Plan field to leave out of the comparison (repeatable)")
    into.add_argument("--max-diffs", type=int, default=5,
                      help="differences to list (default 5)")
    into.add_argument("--planner-arg", action="append", default=[], metavar="ARG",
                      help="extra argument for the started planner (repeatable)")
    add_bus_args(p)
    return p


def _run(args: argparse.Namespace) -> int:
    bag = read_bag(args.file, max_chunk_bytes=chunk_cap(args))
    if not bag.complete:
        print(f"warning: {bag.path} is truncated ({bag.error or 'no footer'}); replaying the "
              f"{len(bag.messages)} messages of its {bag.chunks} complete chunks",
              file=sys.stderr)
    cfg = bus_config(args)
    ns = args.remap or args.namespace
    if args.into == "planner":
        # No router named (no --connect, no --bus-config): run against a private one, so
        # the replay works with nothing else running.
        private = args.connect is None and args.bus_config is None
        code = replay_into_planner(bag, cfg, namespace=ns, planner=args.planner,
                                   maze=args.maze, compare=args.compare,
                                   ignore=args.ignore, max_diffs=args.max_diffs,
                                   resend_s=args.resend, extra_args=args.planner_arg,
                                   progress=not args.no_progress, private_router=private,
                                   connect_timeout_s=args.connect_timeout)
        return _truncated_code(bag, code)
    cfg = msgspec.structs.replace(cfg, namespace=ns or bag.namespace or cfg.namespace)
    stop = StopFlag().install()
    sent = replay(bag, cfg, topics=args.topics, rate=args.rate or 1.0,
                  lockstep=args.lockstep, loop=args.loop, start_offset_s=args.start_offset,
                  resend_s=args.resend, progress=not args.no_progress, stop=stop,
                  wait_subscribers_s=args.wait_subscribers,
                  connect_timeout_s=args.connect_timeout)
    print(f"replay done: {sent} messages published under {cfg.namespace}/", flush=True)
    return _truncated_code(bag, 0)


def _truncated_code(bag: Bag, code: int) -> int:
    """The exit code: ``code`` when it already reports a failure or difference, else
    EXIT_TRUNCATED (3, as ``mazebot bag info``) for a truncated recording."""
    if code == 0 and not bag.complete:
        print(f"replay: exit {EXIT_TRUNCATED}: {bag.path} was truncated (only its first "
              f"{bag.chunks} complete chunks were replayed)", file=sys.stderr)
        return EXIT_TRUNCATED
    return code


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot replay", _run, build_parser(), argv)
