"""MCAP writing: one channel per key, the bytes as received, times from the stamps.

Pure (no zenoh): :class:`BagWriter` is handed ``(key, payload bytes)`` in arrival order.

- Each registered topic key gets a channel whose schema is the JSON Schema of its message
  type (``mazebot.<Type>``, schema encoding ``jsonschema``, message encoding ``json``); other
  keys under the namespace get a schemaless ``json`` channel. The payload is written unchanged.
- log_time and publish_time are the message's ``stamp_ns`` (simulation time). A payload that
  does not decode is still written on its channel (nothing received is lost), at the last stamp
  seen, and counted in :attr:`BagWriter.rejected`.
- The Foxglove channels (:mod:`.foxglove`) are written alongside, from the decoded messages:
  the foxglove-sdk's protobuf encoding and schemas (``foxglove.SceneUpdate``, ...), and one
  JSON channel of our own (``foxglove/status``).
- zstd chunks; :meth:`BagWriter.maybe_flush` closes the chunk in progress and flushes the file
  once ``flush_interval_s`` of wall time has passed since the last flush, so a killed recorder
  loses at most that. (Wall time paces file I/O only; no recorded time comes from it.)
- :meth:`BagWriter.finish` writes the summary and index.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Literal

import msgspec
from mcap.writer import CompressionType, Writer

from mazebot.common import topics as T
from mazebot.common.messages import MazeInfo, decode, encode, json_schema

from .foxglove import Derived, FoxgloveScene, SceneConfig, channel_schema

log = logging.getLogger("mazebot.recorder")

#: MCAP metadata record written first (namespace, start time, ``--meta`` pairs).
METADATA_NAME = "mazebot"
#: MCAP metadata record written at finish (counts of malformed payloads per key).
STATS_METADATA_NAME = "mazebot.recorder"
SCHEMA_PREFIX = "mazebot."
LIBRARY = "mazebot-recorder"

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


class _Stamped(msgspec.Struct):
    stamp_ns: int


_stamp_decoder = msgspec.json.Decoder(_Stamped)


def stamp_of(payload: bytes) -> int | None:
    """The ``stamp_ns`` of a JSON payload, or None when it has none (or is not JSON)."""
    try:
        s = _stamp_decoder.decode(payload).stamp_ns
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    return s if s >= 0 else None


def maze_key(namespace: str) -> str:
    """MCAP channel of the true maze (the simulator's queryable, fetched once)."""
    return T.MAZE.key(namespace)


class BagWriter:
    """Writes one recording (see the module docstring)."""

    def __init__(self, out: str | Path | IO[bytes], *, namespace: str,
                 metadata: dict[str, str] | None = None, chunk_size_bytes: int = 1 << 20,
                 compression: Compression = "zstd", flush_interval_s: float = 0.5,
                 foxglove: bool = True, scene: SceneConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.namespace = namespace
        self._own = isinstance(out, str | Path)
        self._f: IO[bytes] = open(out, "wb") if isinstance(out, str | Path) else out  # noqa: SIM115
        self._w = Writer(self._f, chunk_size=chunk_size_bytes,
                         compression=_COMPRESSION[compression])
        self._w.start(profile="", library=LIBRARY)
        meta = {"namespace": namespace, "clock": "simulation time (stamp_ns)",
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        meta.update(metadata or {})
        self._w.add_metadata(METADATA_NAME, meta)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        #: Messages recorded raw whose Foxglove view failed (see :meth:`_derive`).
        self.foxglove_errors = 0
        self.scene = FoxgloveScene(scene) if foxglove else None
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._last_flush = clock()
        self._unflushed = 0
        self.last_stamp_ns = 0
        self.finished = False
        self._f.flush()

    # ----- channels ---------------------------------------------------------------------
    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._schemas[name] = self._w.register_schema(
                name=name, encoding=encoding, data=data)
        return sid

    def _channel(self, key: str, typ: type[msgspec.Struct] | None, *, source: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            meta = {"source": source}
            if typ is None:
                sid = 0
            else:
                sid = self._schema(SCHEMA_PREFIX + typ.__name__, "jsonschema",
                                   json.dumps(json_schema(typ)).encode())
                meta["type"] = typ.__name__
            cid = self._channels[key] = self._w.register_channel(
                topic=key, message_encoding="json", schema_id=sid, metadata=meta)
        return cid

    def _derived_channel(self, key: str, channel: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            s = channel_schema(channel)
            cid = self._channels[key] = self._w.register_channel(
                topic=key, message_encoding=s.message_encoding,
                schema_id=self._schema(s.name, s.encoding, s.data),
                metadata={"source": "foxglove"})
        return cid

    def _write(self, key: str, cid: int, stamp_ns: int, data: bytes) -> None:
        self._w.add_message(channel_id=cid, log_time=stamp_ns, publish_time=stamp_ns,
                            data=data, sequence=self._seq[key])
        self._seq[key] += 1
        self.counts[key] += 1
        self._unflushed += 1

    # ----- recording --------------------------------------------------------------------
    def record(self, key: str, payload: bytes) -> None:
        """One sample received on ``key``: written as is, Foxglove messages derived."""
        topic = self.topic_of(key)
        msg: Any = None
        stamp: int | None
        if topic is not None:
            try:
                msg = decode(payload, topic.type)
                stamp = int(msg.stamp_ns)
            except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as e:
                stamp = None
                self.rejected[key] += 1
                log.warning("recorder: malformed %s on %s (recorded raw, %d so far): %s",
                            topic.type.__name__, key, self.rejected[key], e)
        else:
            stamp = stamp_of(payload)
        if stamp is None:
            stamp = self.last_stamp_ns
        self.last_stamp_ns = max(self.last_stamp_ns, stamp)
        cid = self._channel(key, topic.type if topic else None, source="bus")
        self._write(key, cid, stamp, payload)
        if msg is not None and self.scene is not None and topic is not None:
            self._derive(lambda: self.scene.on_message(topic, msg), key)  # type: ignore[union-attr]

    def topic_of(self, key: str) -> T.Topic | None:
        """The registered topic of a received key; None: a schemaless channel."""
        return T.topic_for_key(key, self.namespace)

    def record_maze(self, info: MazeInfo, *, namespace: str | None = None) -> None:
        """The true maze (fetched from the simulator): its own channel (under ``namespace``,
        default the writer's) and the scene."""
        key = maze_key(namespace or self.namespace)
        self._write(key, self._channel(key, MazeInfo, source="queryable"),
                    max(info.stamp_ns, 0), encode(info))
        if self.scene is not None:
            self._derive(lambda: self.scene.set_maze(info), key)  # type: ignore[union-attr]

    def _derive(self, make: Callable[[], list[Derived]], key: str) -> None:
        """Write the Foxglove messages derived from one sample. They are a view of what was
        recorded: a message the view cannot draw (any error) is logged and counted, and the
        raw recording goes on."""
        try:
            items = make()
        except Exception as e:  # noqa: BLE001 - a derived view must never stop recording
            self.foxglove_errors += 1
            log.warning("recorder: no Foxglove view of a message on %s (%d so far): %r", key,
                        self.foxglove_errors, e)
            return
        self._derived(items)

    def _derived(self, items: list[Derived]) -> None:
        for d in items:
            key = f"{self.namespace}/{d.channel}"
            self._write(key, self._derived_channel(key, d.channel), d.stamp_ns, d.data)

    # ----- durability -------------------------------------------------------------------
    def maybe_flush(self) -> bool:
        """Close the chunk and flush if ``flush_interval_s`` has passed since the last."""
        if self._unflushed and self._clock() - self._last_flush >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        self._w.flush()
        self._last_flush = self._clock()
        self._unflushed = 0

    def finish(self) -> None:
        """Write the summary and index; close the file if this writer opened it."""
        if self.finished:
            return
        self._w.add_metadata(STATS_METADATA_NAME, {
            "messages": str(sum(self.counts.values())),
            "rejected": json.dumps(dict(self.rejected), sort_keys=True),
            "foxglove_errors": str(self.foxglove_errors)})
        self._w.finish()
        self._f.flush()
        if self._own:
            self._f.close()
        self.finished = True

    @property
    def channels(self) -> list[str]:
        return list(self._channels)
