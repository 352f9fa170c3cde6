"""The records of an MCAP file, read with bounds: the layer under
:mod:`mazebot.common.recording`, which gathers them into a :class:`~.recording.Bag`.

A recording may come from anywhere (a bug report, a colleague, a download), so nothing in
it is trusted. Every length is checked against what is left of the file, or of its chunk,
before anything is read or allocated. A chunk is inflated by a streaming decompressor in
bounded pieces, and what comes out is counted: at most the chunk's declared uncompressed
size, which may itself be at most ``max_chunk_bytes`` (:data:`DEFAULT_MAX_CHUNK_BYTES`; the
tools' ``--max-chunk-mib``). Counting the output is what holds: a declared size can lie, and
zstd's own output limit is not applied to a frame that states its content size (a 400 KB
file can state 4 GiB). A record this reader keeps is parsed from a body it has already
read, so a field's length can never reach past its record.

Whatever is wrong is a :class:`~mazebot.common.errors.BagError` naming the file, the byte
offset and what was wrong. One case is no error: a file that ends inside a record, as a
recorder killed mid-write leaves it, raises :class:`IncompleteRecord`, which the reader of a
recording takes for the end of what can be recovered.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple, TypeAlias

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Header, Metadata, Schema, Statistics

from mazebot.common.errors import BagError

MAGIC = b"\x89MCAP0\r\n"
MIB = 1 << 20
#: What one chunk may inflate to, unless the caller allows more. The recorder writes chunks
#: of 1 MiB, so this leaves room for any writer's, and bounds what a hostile chunk costs:
#: its inflated bytes are held while its records are parsed.
DEFAULT_MAX_CHUNK_BYTES = 256 * MIB

_HEAD = struct.Struct("<BQ")  # opcode, record length
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_U64 = struct.Struct("<Q")
_PIECE = MIB  # decompressed bytes asked for at a time
_READ = 64 * 1024  # compressed bytes read at a time

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_STATISTICS, OP_METADATA = 0x0B, 0x0C
#: Top-level records read for what they hold; every other one is skipped by its length.
_KEPT = {OP_HEADER: "header", OP_FOOTER: "footer", OP_SCHEMA: "schema",
         OP_CHANNEL: "channel", OP_MESSAGE: "message", OP_STATISTICS: "statistics",
         OP_METADATA: "metadata"}
_COMPRESSIONS = ("", "zstd", "lz4")


class IncompleteRecord(BagError):
    """The file ends inside a record (truncated, e.g. its recorder was killed): what came
    before is whole. ``reason`` says where, without the file's name."""

    def __init__(self, path: Path, reason: str) -> None:
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class RawMessage(NamedTuple):
    """A message record as stored: its channel id, times (ns) and payload."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True)
class ChunkStart:
    """A chunk was read whole (and inflated); its records follow."""

    offset: int
    compression: str


Record: TypeAlias = Schema | Channel | RawMessage | Metadata | Statistics | Footer | ChunkStart


def mib(n: int) -> str:
    """A byte count for a message: in MiB from 1 MiB to 1 TiB, else in bytes (a forged
    size of 2**63 reads better whole)."""
    return f"{n / MIB:.1f} MiB" if MIB <= n < MIB << 20 else f"{n} bytes"


class _Window:
    """At most ``left`` bytes of ``f`` from where it stands: a chunk's compressed records,
    handed to a decompressor that reads as it pleases."""

    def __init__(self, f: BinaryIO, left: int) -> None:
        self._f = f
        self._left = left

    def read(self, n: int = -1) -> bytes:
        n = self._left if n < 0 else min(n, self._left, _READ)
        data = self._f.read(n)
        self._left -= len(data)
        return data


class RecordReader:
    """The records of one MCAP file in file order (see the module docstring).

    :meth:`records` yields the schemas, channels, messages, metadata and statistics (those
    in chunks included, each chunk announced by a :class:`ChunkStart`) and the footer;
    :attr:`good_bytes` is where the last whole top-level record ends."""

    def __init__(self, f: BinaryIO, *, path: Path,
                 max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> None:
        self._f = f
        self.path = path
        self.max_chunk_bytes = max_chunk_bytes
        self.size = os.fstat(f.fileno()).st_size
        self.good_bytes = 0

    def _error(self, what: str) -> BagError:
        return BagError(f"{self.path}: {what}")

    def _read(self, n: int) -> bytes:
        data = self._f.read(n)
        if len(data) < n:  # the file shrank under us: it ends here
            raise IncompleteRecord(self.path, f"ends inside a record at byte {self._f.tell()}")
        return data

    def records(self) -> Iterator[Record]:
        f = self._f
        f.seek(0)
        if f.read(len(MAGIC)) != MAGIC:
            raise self._error("not an MCAP file (no MCAP magic)")
        at = self.good_bytes = len(MAGIC)
        while True:
            head = f.read(_HEAD.size)
            if len(head) < _HEAD.size:
                raise IncompleteRecord(self.path, f"ends at byte {at + len(head)} with no "
                                       "footer" + (" (inside a record's head)" if head else ""))
            op, length = _HEAD.unpack(head)
            left = self.size - at - _HEAD.size
            end = at + _HEAD.size + length
            if at == len(MAGIC) and op != OP_HEADER:
                raise self._error(f"not an MCAP recording: its first record has opcode "
                                  f"0x{op:02x}, not a header's")
            if op == 0:  # a tail of zeros (space never written), not a record
                raise IncompleteRecord(self.path, f"zero bytes from byte {at} on, where "
                                       "a record should start")
            if length > left:
                raise IncompleteRecord(self.path, f"the record at byte {at} (opcode "
                                       f"0x{op:02x}) declares {length} bytes, past the end of "
                                       f"the file ({left} left)")
            if op == OP_CHUNK:
                where = f"the chunk at byte {at}"
                compression, data = self._chunk(where, length)
                self.good_bytes = end
                yield ChunkStart(at, compression)
                yield from self._chunk_records(data, where)
                del data
            elif op not in _KEPT:
                f.seek(length, io.SEEK_CUR)
                self.good_bytes = end
            else:
                where = f"the {_KEPT[op]} record at byte {at}"
                if length > self.max_chunk_bytes:
                    raise self._error(f"{where} is {mib(length)}, over the "
                                      f"{mib(self.max_chunk_bytes)} cap per record "
                                      "(--max-chunk-mib raises it)")
                rec = self._parse(op, self._read(length), where)
                self.good_bytes = end
                if isinstance(rec, Footer):
                    if f.read(len(MAGIC)) != MAGIC:
                        raise IncompleteRecord(self.path, "the footer is not followed by the "
                                               "closing MCAP magic")
                    yield rec
                    return
                if rec is not None:
                    yield rec
            at = end

    def _parse(self, op: int, body: bytes, where: str) -> Record | None:
        """One kept record from its body (bounded: no read reaches past it)."""
        try:
            if op == OP_MESSAGE:
                if len(body) < _MESSAGE_HEAD.size:
                    raise ValueError(f"{len(body)} bytes, fewer than a message's "
                                     f"{_MESSAGE_HEAD.size}-byte head")
                channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
                return RawMessage(channel_id, sequence, log_time, publish_time,
                                  body[_MESSAGE_HEAD.size:])
            stream = ReadDataStream(io.BytesIO(body))
            if op == OP_SCHEMA:
                return Schema.read(stream)
            if op == OP_CHANNEL:
                return Channel.read(stream)
            if op == OP_METADATA:
                return Metadata.read(stream)
            if op == OP_STATISTICS:
                return Statistics.read(stream)
            if op == OP_FOOTER:
                return Footer.read(stream)
            Header.read(stream)  # profile and library: checked, not kept
            return None
        except (McapError, struct.error, ValueError) as e:  # UnicodeDecodeError included
            raise self._error(f"{where} is malformed ({type(e).__name__}: {e})") from None

    def _chunk(self, where: str, length: int) -> tuple[str, bytearray]:
        """A chunk's compression and inflated records, checked (its size, its CRC); the
        file stands at its body, and is left past it."""
        if length < _CHUNK_HEAD.size:
            raise self._error(f"{where} is {length} bytes, shorter than a chunk's head")
        _, _, declared, crc, name_len = _CHUNK_HEAD.unpack(self._read(_CHUNK_HEAD.size))
        left = length - _CHUNK_HEAD.size
        if name_len > left - _U64.size:
            raise self._error(f"{where}: its compression name claims {name_len} bytes, past "
                              f"the end of the chunk")
        try:
            compression = self._read(name_len).decode()
        except UnicodeDecodeError:
            raise self._error(f"{where}: its compression name is not UTF-8") from None
        left -= name_len
        (stored,) = _U64.unpack(self._read(_U64.size))
        left -= _U64.size
        if stored > left:
            raise self._error(f"{where}: its records claim {stored} bytes, past the end of "
                              f"the chunk ({left} left)")
        if compression not in _COMPRESSIONS:
            raise self._error(f"{where}: unsupported compression {compression!r} (mazebot "
                              "reads zstd, lz4 and none)")
        limit = stored if not compression else declared
        if limit > self.max_chunk_bytes:
            raise self._error(f"{where} declares {mib(limit)} uncompressed, over the "
                              f"{mib(self.max_chunk_bytes)} cap per chunk (--max-chunk-mib "
                              "raises it)")
        start = self._f.tell()
        data = self._inflate(_Window(self._f, stored), compression, limit, where)
        self._f.seek(start + left)  # past the records and any padding
        if len(data) != limit:  # a decompressor ends quietly where its input is cut short
            raise self._error(f"{where} inflates to {len(data)} bytes, not its declared "
                              f"{limit} (its compressed data is cut short or forged)")
        if crc and zlib.crc32(data) != crc:
            raise self._error(f"{where} fails its CRC check (stored {crc:#010x}, computed "
                              f"{zlib.crc32(data):#010x})")
        return compression, data

    def _inflate(self, src: _Window, compression: str, limit: int, where: str) -> bytearray:
        """The chunk's records, decompressed piece by piece: more than ``limit`` bytes out
        is an error as soon as it happens, whatever the compressed data says."""
        reader: _Window | zstandard.ZstdDecompressionReader | lz4.frame.LZ4FrameFile
        try:
            if compression == "zstd":
                # The window a frame asks for is allocated: no more than what it may inflate to.
                window = min(max(1 << 27, 1 << max(limit - 1, 1).bit_length()), 1 << 31)
                reader = zstandard.ZstdDecompressor(max_window_size=window).stream_reader(
                    src, read_size=_READ, read_across_frames=True)
            elif compression == "lz4":
                reader = lz4.frame.LZ4FrameFile(src, mode="rb")
            else:
                reader = src
            out = bytearray()
            while piece := reader.read(min(_PIECE, limit + 1 - len(out))):
                out += piece
                if len(out) > limit:
                    raise self._error(f"{where} inflates past its declared {mib(limit)} "
                                      "uncompressed (a forged size, or a decompression bomb)")
            return out
        except (zstandard.ZstdError, RuntimeError, EOFError, OSError, ValueError) as e:
            raise self._error(f"{where}: its {compression} data does not decompress "
                              f"({type(e).__name__}: {e})") from None

    def _chunk_records(self, data: bytearray, where: str) -> Iterator[Record]:
        view = memoryview(data)
        end = len(data)
        p = 0
        while p < end:
            if end - p < _HEAD.size:
                raise self._error(f"{where}: {end - p} stray bytes at the end of its records")
            op, length = _HEAD.unpack_from(view, p)
            body = p + _HEAD.size
            if length > end - body:
                raise self._error(f"{where}: its record at offset {p} declares {length} "
                                  f"bytes, past the end of the chunk ({end - body} left)")
            if op not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                # The format allows only these in a chunk; anything else is no recording's,
                # and skipping it would let a chunk of empty records cost a loop per 9 bytes.
                raise self._error(f"{where}: its record at offset {p} has opcode "
                                  f"0x{op:02x}; a chunk holds schemas, channels and messages")
            rec = self._parse(op, bytes(view[body:body + length]),
                              f"{where}: its {_KEPT[op]} record at offset {p}")
            if rec is not None:
                yield rec
            p = body + length
