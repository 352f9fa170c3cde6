"""rosbag2 bags of a run: ``mazebot bag export --ros2 RUN.mcap OUTDIR`` and the recorder's
``--ros2`` form.

A bag is a folder, ``metadata.yaml`` plus ``<name>.mcap`` (profile ``ros2``, ``ros2msg``
schemas, ``cdr`` messages), written by rosbags' rosbag2 writer (format version 9, as ROS 2
Jazzy writes). The messages are the mapping's (:mod:`.mapping`): the same converter turns
a recorded run and the live bus into ROS 2 messages, so an exported run and one recorded with
``--ros2`` hold the same topics. Times are the messages' ``stamp_ns`` (simulation time).

:class:`Ros2BagWriter` takes what the MCAP recorder's writer takes (``record(key, payload)``
in arrival order, ``record_maze``, ``finish``), so the recorder's thread drives either.
A bag is complete only once finished: rosbags writes the chunk index, the summary and
``metadata.yaml`` on close. Until then :meth:`Ros2BagWriter.flush` closes the chunk in
progress and writes it out, as the MCAP recorder's writer does, so the recorder's
acknowledgements hold for a bag too. A bag whose recorder was killed has its chunks up to
the last flush and no ``metadata.yaml``: ``mazebot bag reindex BAG`` writes a complete bag
from them (:func:`reindex`).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import logging
import os
import shutil
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import msgspec
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter

from mazebot.common import topics as T
from mazebot.common.errors import BagError, MazebotError
from mazebot.common.messages import MazeInfo, decode
from mazebot.common.recording import (
    DEFAULT_MAX_CHUNK_BYTES,
    BagMessage,
    add_max_chunk_arg,
    bag_screen,
    chunk_cap,
    iter_records,
    open_bag,
    read_bag,
)
from mazebot.common.screen import Screen
from mazebot.common.service import run_cli

from .mapping import IDENTITY, Converter, Pose2D, RosMessage, Topics

log = logging.getLogger("mazebot.ros2.bag")

_NEVER = QosTime(0, 0)


def qos(*, latched: bool = False) -> Qos:
    """Reliable, keep last 10; ``latched``: transient local depth 1 (``/tf_static``, as
    tf2's static broadcaster offers it)."""
    return Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               _NEVER, _NEVER, QosLiveliness.AUTOMATIC, _NEVER, False)


def open_bag_writer(out: Path) -> Writer:
    """rosbags' rosbag2 writer (format version 9, MCAP storage) of a new bag folder, open."""
    w = Writer(out, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    try:
        w.open()
    except WriterError as e:
        raise MazebotError(f"{out}: cannot write the bag: {e}") from e
    return w


def add_connection(w: Writer, topic: str, typename: str) -> Connection:
    """A topic of ``typename`` (a standard type or mazebot_msgs'), with the QoS it is
    offered with (:func:`qos`); a type the type store does not know is a KeyError."""
    from .types import typestore

    return w.add_connection(topic, typename, typestore=typestore(),
                            offered_qos_profiles=[qos(latched=topic == Topics.tf_static)])


class Ros2BagWriter:
    """Writes one rosbag2 bag from mazebot bus samples (see the module docstring)."""

    def __init__(self, out: str | Path, *, namespace: str,
                 metadata: dict[str, str] | None = None, maze_in_odom: Pose2D = IDENTITY,
                 flush_interval_s: float = 0.5) -> None:
        self.out = Path(out)
        self.namespace = namespace
        self.flush_interval_s = flush_interval_s
        self.converter = Converter(namespace=namespace, maze_in_odom=maze_in_odom)
        if self.out.exists():
            raise MazebotError(f"{self.out} exists: a rosbag2 bag is written into a new "
                               "folder (another --out, or --rotate)")
        self._w = open_bag_writer(self.out)
        # Flushing closes rosbags' chunk in progress (McapWriter.close_chunk, as it does
        # itself every MiB); another storage would have no such chunk.
        if not isinstance(self._w.storage, McapWriter):
            raise MazebotError(f"{self.out}: rosbags' storage is "
                               f"{type(self._w.storage).__name__}, not its MCAP writer")
        self._storage = cast(McapWriter, self._w.storage)
        self._unflushed = 0
        self._last_flush = time.monotonic()
        meta = {"namespace": namespace, "clock": "simulation time (stamp_ns)",
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        self.set_metadata({**meta, **(metadata or {})})
        self._conns: dict[str, Connection] = {}
        self._types = Topics(namespace).types()
        #: Bus samples received per key, and ROS 2 messages written per ROS topic.
        self.received: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        #: Samples an export left out as untrustworthy (a number not finite or huge, a
        #: stamp far outside the run), and why, on one line.
        self.screened = 0
        self.screen_note = ""
        self.last_stamp_ns = 0
        self.finished = False
        self._static_written = False

    def set_metadata(self, meta: dict[str, str]) -> None:
        """Key-value pairs for metadata.yaml's custom_data (as ``mazebot.<key>``)."""
        for k, v in meta.items():
            self._w.set_custom_data(f"mazebot.{k}", str(v))

    def _connection(self, topic: str, typename: str) -> Connection:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = add_connection(self._w, topic, typename)
        return conn

    def write(self, m: RosMessage) -> None:
        self._w.write(self._connection(m.topic, m.typename), m.stamp_ns, m.cdr())
        self.counts[m.topic] += 1
        self._unflushed += 1

    def record_message(self, msg: msgspec.Struct) -> None:
        """One decoded mazebot message: its ROS 2 messages written."""
        stamp = int(getattr(msg, "stamp_ns", 0))
        self.last_stamp_ns = max(self.last_stamp_ns, stamp)
        if not self._static_written:
            self.write(self.converter.tf_static(stamp))
            self._static_written = True
        for m in self.converter.convert(msg):
            self.write(m)

    def record(self, key: str, payload: bytes, *,
               keep: Callable[[msgspec.Struct], bool] | None = None) -> None:
        """One bus sample; a key outside the registry is skipped (it has no ROS 2 form), a
        payload that does not decode is counted and logged. ``keep``: asked about the
        decoded message, which is written only if it answers True (the caller counts)."""
        self.received[key] += 1
        topic = T.topic_for_key(key, self.namespace)
        if topic is None:
            return
        try:
            msg = decode(payload, topic.type)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as e:
            self.rejected[key] += 1
            log.warning("ros2 bag: malformed %s on %s (%d so far, not written): %s",
                        topic.type.__name__, key, self.rejected[key], e)
            return
        if keep is None or keep(msg):
            self.record_message(msg)

    def record_maze(self, info: MazeInfo) -> None:
        self.record_message(info)

    def maybe_flush(self) -> bool:
        """:meth:`flush` if ``flush_interval_s`` has passed since the last."""
        if self._unflushed and time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the chunk in progress and write it out: everything recorded so far is in
        the file. The index, the summary and ``metadata.yaml`` come on :meth:`finish`."""
        if self._storage.chunk.bio.tell():
            self._storage.close_chunk()
        self._storage.bio.flush()
        self._unflushed = 0
        self._last_flush = time.monotonic()

    def finish(self) -> None:
        if self.finished:
            return
        self._w.set_custom_data("mazebot.rejected", str(dict(self.rejected)))
        self._w.close()
        self.finished = True

    @property
    def channels(self) -> list[str]:
        return list(self._conns)


def export(src: str | Path, out: str | Path, *, namespace: str | None = None,
           maze_in_odom: Pose2D = IDENTITY,
           max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> Ros2BagWriter:
    """Export a mazebot recording (MCAP) to a rosbag2 bag folder ``out`` (must not exist).
    Messages in file order; the Foxglove channels are left out (the bag has its own
    standard types for the same views), and so are the samples the recording's
    :class:`~mazebot.common.screen.Screen` does not keep (counted on the writer).

    Raises :class:`~mazebot.common.errors.BagError` for a recording that is not readable
    or leaves nothing to export; ``out`` is then not created (or removed again)."""
    bag = read_bag(src, max_chunk_bytes=max_chunk_bytes)  # whole: the namespace is in the
    ns = namespace or bag.namespace or T.DEFAULT_NAMESPACE  # metadata record
    out = Path(out)
    if out.exists():
        raise MazebotError(f"{out} exists; a bag is written into a new folder")
    maze_key = T.MAZE.key(ns)
    if not any(m.topic == maze_key or T.topic_for_key(m.topic, ns) for m in bag.messages):
        why = f" ({bag.error})" if bag.error else ""
        raise BagError(f"{src}: nothing to export: no recorded message on a bus topic of "
                       f"namespace {ns!r}{why}")
    meta = {f"source.{k}": v for k, v in bag.metadata.get("mazebot", {}).items()
            if k not in ("namespace", "clock")}
    meta["source"] = Path(src).name
    screen = bag_screen(bag)
    try:
        w = Ros2BagWriter(out, namespace=ns, metadata=meta, maze_in_odom=maze_in_odom)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)  # a folder the writer made before failing
        raise
    try:
        for m in bag.messages:
            if m.topic == maze_key:
                _export_maze(w, m, screen)
            else:
                w.record(m.topic, m.data, keep=functools.partial(screen.keep, m))
        w.screened, w.screen_note = screen.total, screen.summary()
        w.finish()
        if not sum(w.counts.values()):
            raise BagError(f"{src}: nothing to export: none of its messages on {ns}/ decodes "
                           "and passes the checks"
                           + (f" ({w.screen_note})" if w.screened else ""))
    except BaseException:
        with contextlib.suppress(Exception):  # the error on its way out is the one to tell
            w.finish()
        shutil.rmtree(out, ignore_errors=True)
        raise
    if not bag.complete:
        log.warning("%s is truncated: exported up to its last complete chunk", src)
    return w


def _export_maze(w: Ros2BagWriter, m: BagMessage, screen: Screen) -> None:
    """The recorded maze, unless it does not decode or the screen leaves it out."""
    try:
        info = decode(m.data, MazeInfo)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as e:
        w.rejected[m.topic] += 1
        log.warning("ros2 bag: malformed MazeInfo on %s (not written): %s", m.topic, e)
        return
    if screen.keep(m, info):
        w.record_maze(info)


def bag_file(folder: Path) -> Path:
    """The MCAP file of a bag folder (``<folder>/<folder name>.mcap``, as rosbags names it,
    or the folder's only ``.mcap``)."""
    named = folder / f"{folder.name}.mcap"
    if named.is_file():
        return named
    found = sorted(folder.glob("*.mcap"))
    if len(found) != 1:
        raise MazebotError(f"{folder}: expected one .mcap file in the bag folder, found "
                           f"{len(found)}")
    return found[0]


def reindex(src: str | Path, out: str | Path, *,
            max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> tuple[int, bool]:
    """A complete bag ``out`` (a new folder) from the bag folder ``src``, whose recorder may
    have been killed: every message in its complete chunks, each topic with its recorded
    type, the index, the summary and ``metadata.yaml``. ``src`` is left as it is. Returns the
    messages written and whether ``src`` was complete already. A malformed ``src`` is a
    :class:`~mazebot.common.errors.BagError`, and ``out`` is removed again."""
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise MazebotError(f"{src}: not a bag folder")
    if out.exists():
        raise MazebotError(f"{out} exists; the reindexed bag is written into a new folder")
    bag = open_bag(bag_file(src), max_chunk_bytes=max_chunk_bytes)
    w = open_bag_writer(out)
    conns: dict[str, Connection] = {}
    n = 0
    try:
        for m in iter_records(bag):
            conn = conns.get(m.topic)
            if conn is None:
                info = next(c for c in bag.channels.values() if c.topic == m.topic)
                try:
                    conn = conns[m.topic] = add_connection(w, m.topic, info.schema_name)
                except KeyError as e:
                    raise MazebotError(f"{bag.path}: topic {m.topic} has the type "
                                       f"{info.schema_name!r}, which mazebot does not know "
                                       "(not a bag of mazebot's)") from e
            w.write(conn, m.log_time_ns, m.data)
            n += 1
        w.set_custom_data("mazebot.reindexed_from", src.name)
        w.set_custom_data("mazebot.source_complete", str(bag.complete).lower())
    except BaseException:
        with contextlib.suppress(Exception):  # the error on its way out is the one to tell
            w.close()
        shutil.rmtree(out, ignore_errors=True)
        raise
    w.close()
    return n, bag.complete


def describe(w: Ros2BagWriter) -> str:
    lines = [f"wrote {w.out} (rosbag2, mcap, {sum(w.counts.values())} messages)"]
    width = max([len(t) for t in w.counts] + [5])
    types = Topics(w.namespace).types()
    for t in sorted(w.counts):
        lines.append(f"  {t:<{width}}  {types.get(t, '?'):<36}  {w.counts[t]:>7}")
    if w.rejected:
        lines.append(f"  malformed (skipped): {dict(w.rejected)}")
    if w.screened:
        lines.append(f"  skipped {w.screened}: {w.screen_note}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot bag export",
                                description="export a recorded run to a rosbag2 bag folder "
                                            "(ROS 2 Jazzy standard types; docs/ros2.md)")
    p.add_argument("--ros2", action="store_true", required=True,
                   help="the rosbag2 form (the only export there is)")
    p.add_argument("file", type=Path, help="a mazebot recording (run.mcap)")
    p.add_argument("out", type=Path, help="the bag folder to create")
    p.add_argument("--namespace", default=None,
                   help="robot namespace (default: the recording's)")
    add_max_chunk_arg(p)
    p.add_argument("--log-level", default="WARNING")
    return p


def _export(args: argparse.Namespace) -> int:
    w = export(args.file, args.out, namespace=args.namespace,
               max_chunk_bytes=chunk_cap(args))
    try:
        print(describe(w), flush=True)
    except BrokenPipeError:  # `| head`: the bag is written, the reader left early
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - for the interpreter's exit flush
    return 0


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot bag export", _export, build_parser(), argv)


def build_reindex_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mazebot bag reindex",
        description="write a complete rosbag2 bag (index, summary, metadata.yaml) from one "
                    "whose recorder was killed (mazebot recorder --ros2); the bag itself is "
                    "left as it is")
    p.add_argument("bag", type=Path, help="the bag folder")
    p.add_argument("--out", type=Path, default=None,
                   help="the new bag folder (default: <bag>-reindexed next to it)")
    add_max_chunk_arg(p)
    p.add_argument("--log-level", default="WARNING")
    return p


def _reindex(args: argparse.Namespace) -> int:
    src: Path = args.bag
    out: Path = args.out or src.with_name(f"{src.name}-reindexed")
    n, complete = reindex(src, out, max_chunk_bytes=chunk_cap(args))
    how = "was complete already" if complete else "ended in an incomplete record: kept " \
        "every complete chunk"
    print(f"wrote {out} (rosbag2, mcap, {n} messages); {src} {how}", flush=True)
    return 0


def reindex_cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot bag reindex", _reindex, build_reindex_parser(), argv)


def summary_counts(path: str | Path) -> dict[str, Any]:
    """What a bag's metadata.yaml says: topic -> (type, count)."""
    from rosbags.rosbag2 import Reader

    with Reader(Path(path)) as r:
        return {c.topic: (c.msgtype, c.msgcount) for c in r.connections}
