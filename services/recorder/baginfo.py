"""``mazebot bag info FILE``: what a recording holds, like ``ros2 bag info``.

Duration, start and end (simulation time, and the wall time the recorder started), size,
message count and rate per topic, schema names, metadata. A truncated file (recorder killed)
is read up to its last complete chunk: a warning says how much was recovered and the exit
code is 3. A file that is not MCAP, or is malformed (a chunk that inflates past
``--max-chunk-mib``, lengths that reach past the file, a failed CRC): one line naming the
file and what was wrong, exit 2.

Duration, start, end and rates are taken over the run's span (``run_span`` in
:mod:`mazebot.common.screen`): a message stamped far outside the bulk of the stamps, as a
forged far-future one, is counted but left out of them, and a line says how many were.
"""

from __future__ import annotations

import argparse
import sys
from array import array
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mazebot.common.recording import (
    DEFAULT_MAX_CHUNK_BYTES,
    Bag,
    add_max_chunk_arg,
    chunk_cap,
    iter_records,
    open_bag,
)
from mazebot.common.screen import Span, run_span
from mazebot.common.service import run_cli

EXIT_TRUNCATED = 3


@dataclass
class TopicStats:
    #: Messages recorded, and the bytes of their payloads.
    count: int = 0
    #: Of those, stamped inside the run's span; their first and last log times.
    in_span: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    bytes: int = 0


@dataclass
class BagInfo:
    bag: Bag
    topics: dict[str, TopicStats] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    #: The run's span the times are taken over (None: no message).
    span: Span | None = None

    @property
    def outside(self) -> int:
        """Messages stamped outside the run's span (left out of duration and rates)."""
        return sum(t.count - t.in_span for t in self.topics.values())

    @property
    def count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def duration_ns(self) -> int:
        if self.start_ns is None or self.end_ns is None:
            return 0
        return self.end_ns - self.start_ns

    def rate_hz(self, topic: str) -> float:
        """Mean rate of a topic in messages per second of simulation time: (count - 1)
        intervals over its first-to-last span (0 with fewer than two stamps)."""
        t = self.topics[topic]
        if t.in_span < 2 or t.first_ns is None or t.last_ns is None or t.last_ns <= t.first_ns:
            return 0.0
        return (t.in_span - 1) * 1e9 / (t.last_ns - t.first_ns)


def bag_info(path: str | Path, *, max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> BagInfo:
    """Scan a recording (in file order, truncated files up to the last complete chunk);
    times over the run's span (see the module docstring)."""
    bag = open_bag(path, max_chunk_bytes=max_chunk_bytes)
    info = BagInfo(bag)
    stamps: dict[str, array[int]] = {}
    every: array[int] = array("Q")
    for m in iter_records(bag):
        ts = info.topics.setdefault(m.topic, TopicStats())
        ts.count += 1
        ts.bytes += len(m.data)
        stamps.setdefault(m.topic, array("Q")).append(m.log_time_ns)
        every.append(m.log_time_ns)
    info.span = span = run_span(every)
    for topic, times in stamps.items():
        kept = [t for t in times if t in span] if span is not None else []
        ts = info.topics[topic]
        ts.in_span = len(kept)
        if kept:
            ts.first_ns, ts.last_ns = min(kept), max(kept)
    firsts = [t.first_ns for t in info.topics.values() if t.first_ns is not None]
    lasts = [t.last_ns for t in info.topics.values() if t.last_ns is not None]
    info.start_ns = min(firsts, default=None)
    info.end_ns = max(lasts, default=None)
    return info


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _sim(ns: int | None) -> str:
    return "-" if ns is None else f"{ns / 1e9:.3f} s"


def format_info(info: BagInfo) -> str:
    bag = info.bag
    schema_of = {c.topic: c.schema_name or "(none)" for c in bag.channels.values()}
    enc_of = {c.topic: c.message_encoding for c in bag.channels.values()}
    meta = bag.metadata.get("mazebot", {})
    lines = [
        f"Files:             {bag.path}",
        f"Bag size:          {_size(bag.size_bytes)} ({bag.size_bytes} bytes)",
        f"Complete:          {'yes (summary and index present)' if bag.complete else 'NO'}",
        f"Duration:          {info.duration_ns / 1e9:.3f} s (simulation time)",
        f"Start:             {_sim(info.start_ns)}"
        + (f"  (recorder started {meta['started_utc']})" if "started_utc" in meta else ""),
        f"End:               {_sim(info.end_ns)}",
        f"Messages:          {info.count}",
        *([f"Outliers:          {info.outside} stamped outside the run's time span "
           f"({info.span}, with margins): not in the duration or the rates"]
          if info.outside else []),
        f"Chunks:            {bag.chunks} ({', '.join(sorted(bag.compression)) or 'none'})",
        f"Namespace:         {bag.namespace or '-'}",
    ]
    extra = {k: v for k, v in meta.items() if k not in ("namespace", "started_utc", "clock")}
    if extra:
        lines.append("Metadata:          " + ", ".join(f"{k}={v}" for k, v in
                                                       sorted(extra.items())))
    rejected = bag.metadata.get("mazebot.recorder", {}).get("rejected")
    if rejected and rejected != "{}":
        lines.append(f"Malformed:         {rejected}")
    w = max([len(t) for t in info.topics] + [5])
    sw = max([len(schema_of.get(t, "")) for t in info.topics] + [6])
    lines.append("Topic information:")
    lines.append(f"  {'Topic':<{w}}  {'Schema':<{sw}}  {'Count':>7}  {'Rate':>9}  "
                 f"{'Size':>10}  Encoding")
    for t in sorted(info.topics):
        s = info.topics[t]
        lines.append(f"  {t:<{w}}  {schema_of.get(t, '?'):<{sw}}  {s.count:>7}  "
                     f"{info.rate_hz(t):>6.2f} Hz  {_size(s.bytes):>10}  {enc_of.get(t, '')}")
    unused = sorted(set(schema_of) - set(info.topics))
    for t in unused:
        lines.append(f"  {t:<{w}}  {schema_of[t]:<{sw}}  {0:>7}  {0.0:>6.2f} Hz  "
                     f"{_size(0):>10}  {enc_of.get(t, '')}")
    return "\n".join(lines)


def recovery_warning(info: BagInfo) -> str:
    bag = info.bag
    lost = bag.size_bytes - bag.good_bytes
    return (f"warning: {bag.path} is truncated (no summary/footer: was the recorder killed?). "
            f"Recovered {info.count} messages in {bag.chunks} complete chunks, "
            f"{_size(bag.good_bytes)} of {_size(bag.size_bytes)}; the last {lost} bytes "
            f"(an incomplete record) could not be read"
            + (f" [{bag.error}]" if bag.error else "") + ".")


def per_topic_counts(info: BagInfo) -> Counter[str]:
    return Counter({t: s.count for t, s in info.topics.items()})


def _info(args: argparse.Namespace) -> int:
    info = bag_info(args.file, max_chunk_bytes=chunk_cap(args))
    print(format_info(info))
    if not info.bag.complete:
        print(recovery_warning(info), file=sys.stderr)
        return EXIT_TRUNCATED
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot bag", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    i = sub.add_parser("info", help="summarise a recording (exit 3 when truncated)")
    i.add_argument("file", type=Path)
    add_max_chunk_arg(i)
    i.add_argument("--log-level", default="WARNING")
    return p


def cli(argv: list[str] | None = None) -> int:
    from mazebot.common.pipes import quiet_broken_pipe

    return quiet_broken_pipe(lambda: run_cli("mazebot bag", _info, build_parser(), argv))
