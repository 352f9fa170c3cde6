"""Reading a recording in file order, truncated ones included.

:func:`read_bag` walks the MCAP records in file order (``NonSeekingReader``-style, so equal
stamps keep their file order and an unfinished file, e.g. a recorder killed with SIGKILL, is
read up to its last complete chunk). It never sorts by log time.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mazebot.common.errors import BagError
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"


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
    complete/error) as it goes. Stops quietly at the first incomplete record."""
    with open(bag.path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        records = reader.records
        try:
            for rec in records:
                if isinstance(rec, Chunk):
                    inner = breakup_chunk(rec, validate_crc=True)
                    bag.chunks += 1
                    if rec.compression:
                        bag.compression.add(rec.compression)
                    bag.good_bytes = f.tell()
                    for r in inner:
                        yield from _handle(bag, r)
                    continue
                bag.good_bytes = f.tell()
                if isinstance(rec, Footer):
                    bag.complete = True
                yield from _handle(bag, rec)
        except (McapError, struct.error, zstandard.ZstdError, ValueError, EOFError) as e:
            bag.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            bag.complete = False


def _handle(bag: Bag, r: object) -> Iterator[BagMessage]:
    if isinstance(r, Message):
        ch = bag.channels.get(r.channel_id)
        if ch is None:
            raise ValueError(f"message on unknown channel {r.channel_id}")
        yield BagMessage(ch.topic, r.log_time, r.publish_time, r.sequence, r.data)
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


def open_bag(path: str | Path) -> Bag:
    """A :class:`Bag` for ``path`` (checked to be MCAP); iterate it with :func:`iter_records`."""
    p = Path(path)
    return Bag(path=p, size_bytes=_check_magic(p))


def read_bag(path: str | Path) -> Bag:
    """The whole recording in memory (messages in file order)."""
    bag = open_bag(path)
    bag.messages = list(iter_records(bag))
    return bag
