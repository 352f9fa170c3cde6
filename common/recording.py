"""Reading a recording in file order, truncated ones included: the recorder's MCAP files
(:mod:`mazebot.services.recorder.writer` writes them), read by every package that reads a
run back (plots, summaries, replay, bag export, benchmarks), so it sits here, below them.

:func:`read_bag` walks the MCAP records in file order (``NonSeekingReader``-style, so equal
stamps keep their file order and an unfinished file, e.g. a recorder killed with SIGKILL, is
read up to its last complete chunk). It never sorts by log time.

:func:`iter_decoded` is the one place that turns recorded bytes back into mazebot messages:
it picks the channels of the registered topics (the same registry the services publish
with), decodes each payload into its msgspec Struct and reads several files as one (a
restarted recorder writes ``run.mcap``, ``run.1.mcap``, ...). The recorder writes every
payload it receives, malformed ones included, so a payload that does not decode is counted
and skipped rather than ending the read: a summary, a plot or a replay of a long run should
not be lost to one bad message.

A recording is untrusted input (docs/lifecycle.md, "Untrusted recordings"): its records are
read by :mod:`.bagreader`, which bounds every length and what every chunk inflates to
(``max_chunk_bytes``, the tools' ``--max-chunk-mib``) and raises a one-line
:class:`~mazebot.common.errors.BagError` for anything malformed. A file that merely ends
early (a recorder killed) is read up to its cut. What decodes may still be forged: a tool
asks a :class:`~.screen.Screen` (:func:`bag_screen`, :meth:`Recording.screen`) which samples
to keep, and says how many it skipped (:mod:`.screen` has the rules).
"""

from __future__ import annotations

import argparse
import logging
from array import array
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, NamedTuple, TypeAlias, TypeVar

import msgspec
from mcap.records import Channel, Footer, Metadata, Schema, Statistics

from mazebot.common import topics as T
from mazebot.common.bagreader import (
    DEFAULT_MAX_CHUNK_BYTES,
    MAGIC,
    MIB,
    ChunkStart,
    IncompleteRecord,
    RawMessage,
    RecordReader,
)
from mazebot.common.errors import BagError
from mazebot.common.messages import decode
from mazebot.common.screen import Screen, run_span

log = logging.getLogger("mazebot.recording")


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: its channel topic (the Zenoh key), times in ns, bytes."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class Bag:
    """What a pass over a recording found."""

    path: Path
    size_bytes: int
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[BagMessage] = field(default_factory=list)
    chunks: int = 0
    compression: set[str] = field(default_factory=set)
    statistics: Statistics | None = None
    complete: bool = False
    #: Why reading stopped early (truncated file), else "".
    error: str = ""
    #: Bytes of the file read into complete records (the rest is an incomplete tail).
    good_bytes: int = 0
    #: ``messages`` holds the whole file (:func:`read_bag`), so it can be walked again
    #: without reading the file.
    loaded: bool = False
    #: What one chunk (or record) may inflate to; a larger one is a :class:`BagError`.
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES

    @property
    def namespace(self) -> str:
        ns = self.metadata.get("mazebot", {}).get("namespace")
        if ns:
            return ns
        for c in self.channels.values():
            if "/" in c.topic:
                return c.topic.split("/", 1)[0]
        return ""

    def meta(self, key: str) -> str | None:
        return self.metadata.get("mazebot", {}).get(key)


def _check_magic(path: Path) -> int:
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as e:
        raise BagError(f"{path}: cannot read: {e.strerror}") from e
    if head != MAGIC:
        what = "empty" if size == 0 else f"starts with {head[:8]!r}"
        raise BagError(f"{path}: not an MCAP file ({what}; expected the MCAP magic "
                       f"{MAGIC!r})")
    return size


def iter_records(bag: Bag) -> Iterator[BagMessage]:
    """Messages of ``bag.path`` in file order; fills ``bag`` (channels, metadata, chunks,
    complete/error) as it goes. Stops quietly where the file ends inside a record (setting
    ``bag.error``); raises :class:`BagError` for anything malformed before that."""
    try:
        f = open(bag.path, "rb")  # noqa: SIM115 - closed below, also when the caller stops
    except OSError as e:
        raise BagError(f"{bag.path}: cannot read: {e.strerror}") from e
    with f:
        reader = RecordReader(f, path=bag.path, max_chunk_bytes=bag.max_chunk_bytes)
        bag.size_bytes = reader.size
        bag.chunks, bag.complete, bag.error, bag.good_bytes = 0, False, "", 0  # a new pass
        try:
            for rec in reader.records():
                bag.good_bytes = reader.good_bytes
                if isinstance(rec, RawMessage):
                    ch = bag.channels.get(rec.channel_id)
                    if ch is None:
                        raise BagError(f"{bag.path}: a message on channel {rec.channel_id}, "
                                       "which no channel record declared before it")
                    yield BagMessage(ch.topic, rec.log_time, rec.publish_time, rec.sequence,
                                     rec.data)
                else:
                    _handle(bag, rec)
        except IncompleteRecord as e:
            bag.error = e.reason
            bag.complete = False
        except OSError as e:
            raise BagError(f"{bag.path}: cannot read: {e.strerror or e}") from e


def _handle(bag: Bag, r: object) -> None:
    if isinstance(r, ChunkStart):
        bag.chunks += 1
        if r.compression:
            bag.compression.add(r.compression)
    elif isinstance(r, Schema):
        bag.schemas[r.id] = r
    elif isinstance(r, Channel):
        s = bag.schemas.get(r.schema_id)
        bag.channels[r.id] = ChannelInfo(r.id, r.topic, s.name if s else "",
                                         s.encoding if s else "", r.message_encoding,
                                         dict(r.metadata))
    elif isinstance(r, Metadata):
        bag.metadata.setdefault(r.name, {}).update(r.metadata)
    elif isinstance(r, Statistics):
        bag.statistics = r
    elif isinstance(r, Footer):
        bag.complete = True


def open_bag(path: str | Path, *, max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> Bag:
    """A :class:`Bag` for ``path`` (checked to be MCAP); iterate it with :func:`iter_records`.
    ``max_chunk_bytes``: what one chunk may inflate to (a larger one is an error)."""
    p = Path(path)
    return Bag(path=p, size_bytes=_check_magic(p), max_chunk_bytes=max_chunk_bytes)


def read_bag(path: str | Path, *, max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> Bag:
    """The whole recording in memory (messages in file order)."""
    bag = open_bag(path, max_chunk_bytes=max_chunk_bytes)
    bag.messages = list(iter_records(bag))
    bag.loaded = True
    return bag


def add_max_chunk_arg(p: argparse.ArgumentParser) -> None:
    """``--max-chunk-mib``, for every command that reads a recording."""
    p.add_argument("--max-chunk-mib", type=_mib_arg, default=DEFAULT_MAX_CHUNK_BYTES // MIB,
                   metavar="MIB", help="refuse a recording whose chunk inflates past MIB "
                   f"MiB (default {DEFAULT_MAX_CHUNK_BYTES // MIB}; a guard against "
                   "decompression bombs)")


def chunk_cap(args: argparse.Namespace) -> int:
    """The cap ``--max-chunk-mib`` set, in bytes."""
    return int(args.max_chunk_mib) * MIB


def _mib_arg(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of MiB >= 1, got {text!r}")
    return n


# ----- decoding by topic ---------------------------------------------------------------------
#: What can be picked out of a recording: a bus topic or a recorded latched state (the maze).
Selectable: TypeAlias = T.Topic | T.Queryable
#: A recording to read: a path, or a :class:`Bag` (one :func:`read_bag` loaded is walked in
#: memory; one from :func:`open_bag` is read from its file and filled as it goes).
Source: TypeAlias = Bag | str | Path
S = TypeVar("S", bound=Selectable)


class Decoded(NamedTuple, Generic[S]):
    """One recorded message of a selected topic: the topic, the record, the decoded Struct."""

    topic: S
    message: BagMessage
    decoded: Any


class Recording(Generic[S]):
    """One or several recording files read as one, in order, picking registered topics.

    Iterate it for :class:`Decoded` messages, or :meth:`undecoded` for the recorded bytes of
    the same selection. Each pass starts afresh and, as it goes, fills :attr:`bags` (what each
    file held: metadata, chunks, complete), :attr:`counts` (messages per key, every key,
    selected or not, in order of first appearance) and :attr:`skipped` (per key, payloads of a
    selected topic that did not decode; each key is logged once, then only counted, so a
    stream of bad messages does not flood the log).
    """

    def __init__(self, source: Source | Iterable[Source], *, namespace: str | None,
                 topics: Iterable[S], max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> None:
        self.sources: list[Source] = ([source] if isinstance(source, (Bag, str, Path))
                                      else list(source))
        #: What one chunk of a file named by path may inflate to (a Bag has its own).
        self.max_chunk_bytes = max_chunk_bytes
        #: None: any namespace (a key's first segment), as a recording of one robot whose
        #: namespace the caller does not know yet.
        self.namespace = namespace
        self.topics: tuple[S, ...] = tuple(topics)
        self._by_suffix = {t.suffix: t for t in self.topics}
        self.bags: list[Bag] = []
        self.counts: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()
        #: The log time of every message read in the pass (all keys): the bulk of stamps
        #: :meth:`screen` fences.
        self.log_times: array[int] = array("Q")

    @property
    def complete(self) -> bool:
        """Every file read so far ended with its footer (none was truncated)."""
        return all(b.complete for b in self.bags)

    @property
    def skipped_total(self) -> int:
        return sum(self.skipped.values())

    def topic_of(self, key: str) -> S | None:
        """The selected topic a recorded key belongs to, or None."""
        if self.namespace is None:
            _, sep, suffix = key.partition("/")
            if not sep:
                return None
        else:
            prefix = self.namespace + "/"
            if not key.startswith(prefix):
                return None
            suffix = key[len(prefix):]
        found = self._by_suffix.get(suffix)
        return found or next((t for t in self.topics
                              if isinstance(t, T.Topic) and t.owns(suffix)), None)

    def screen(self) -> Screen:
        """Which samples of the pass to keep: fenced by the span of every log time read
        (call it after a pass)."""
        return Screen(run_span(self.log_times))

    def _records(self) -> Iterator[BagMessage]:
        self.bags = []
        self.counts = Counter()
        self.skipped = Counter()
        self.log_times = array("Q")
        for src in self.sources:
            bag = src if isinstance(src, Bag) else open_bag(
                src, max_chunk_bytes=self.max_chunk_bytes)
            self.bags.append(bag)
            for m in bag.messages if bag.loaded else iter_records(bag):
                self.counts[m.topic] += 1
                self.log_times.append(m.log_time_ns)
                yield m

    def undecoded(self) -> Iterator[tuple[S, BagMessage]]:
        """(topic, record) of the selected topics in file order, bytes as recorded (a replay
        republishes them verbatim, malformed ones included)."""
        for m in self._records():
            t = self.topic_of(m.topic)
            if t is not None:
                yield t, m

    def __iter__(self) -> Iterator[Decoded[S]]:
        for t, m in self.undecoded():
            try:
                msg = decode(m.data, t.type)
            except msgspec.DecodeError as e:  # ValidationError included
                self.skipped[m.topic] += 1
                if self.skipped[m.topic] == 1:
                    log.warning("%s: skipped a payload on %s that does not decode as %s "
                                "(%s); further ones on this key are only counted",
                                self.bags[-1].path, m.topic, t.type.__name__, e)
                continue
            yield Decoded(t, m, msg)


def iter_decoded(source: Source | Iterable[Source], *, namespace: str | None,
                 topics: Iterable[S], max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES
                 ) -> Recording[S]:
    """The messages of ``topics`` (e.g. ``T.TOPICS``, every bus topic) under ``namespace``
    (None: any) in ``source`` (one or several files, read in the order given), decoded:
    iterate the result for ``(topic, BagMessage, Struct)`` in file order, then ask it what
    was skipped (:attr:`Recording.skipped`) and whether every file was complete."""
    return Recording(source, namespace=namespace, topics=topics,
                     max_chunk_bytes=max_chunk_bytes)


# ----- samples a tool should not trust (the rules: .screen) ---------------------------------
def bag_screen(bag: Bag) -> Screen:
    """The :class:`Screen` of one recording, fenced by the span of its every log time, so a
    tool can screen in its first pass over it (a bag :func:`read_bag` loaded costs no read;
    one from :func:`open_bag` is read once for its stamps)."""
    records = bag.messages if bag.loaded else iter_records(bag)
    return Screen(run_span(array("Q", (m.log_time_ns for m in records))))
