"""``mazebot recorder --out FILE.mcap``: record every message under the namespace to MCAP.

The Zenoh callback only queues ``(key, bytes)``; a writer thread writes them in arrival order
(:class:`~services.recorder.writer.BagWriter`) and flushes at least every ``flush_interval_s``
of wall time. The callback wakes the writer once per tick (on the tick's command), not per
message: each wake-up is a thread switch that, in one process, takes the interpreter from
the pipeline. Another thread asks the simulator for the true maze until it answers. SIGINT or
SIGTERM: the session closes, the queue is drained, the file gets its summary and index.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Literal, cast

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, Bus, BusConfig, StopFlag
from mazebot.common.config import override
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.messages import Event, MazeInfo, RecorderAck
from mazebot.common.service import (
    add_bus_args,
    bus_config,
    lower_priority,
    run_cli,
    service_config,
)
from mazebot.common.threadctx import ThreadContext
from mazebot.common.timing import Timing

from .foxglove import SceneConfig
from .writer import BagWriter, Compression

log = logging.getLogger("mazebot.recorder")


class RecorderConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``deploy/recorder.toml``."""

    flush_interval_s: float = 0.5
    chunk_size_bytes: int = 1 << 20
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    foxglove: bool = True
    maze_retry_s: float = 1.0
    #: Simulated seconds between acknowledgements: each closes the chunk and flushes the
    #: file; the simulator runs at most its lag limit ahead of the last one.
    ack_every_s: float = 0.5
    scene: SceneConfig = msgspec.field(default_factory=SceneConfig)
    #: Record the ROS 2 form instead: a rosbag2 bag folder at ``--out`` (docs/ros2.md).
    ros2: bool = False
    #: Added to the recorder process's nice value at start (its threads inherit it). It is
    #: off the tick's path, so on a machine the pipeline keeps busy it should take the CPU
    #: the services on that path leave over; it still keeps up, since the simulator waits
    #: once it lags ``recorder_lag_s`` behind. 0 = unchanged.
    nice: Annotated[int, msgspec.Meta(ge=0, le=19)] = 10
    #: When asked to stop, keep receiving until nothing has come for this long (at most
    #: ``drain_max_s``): the recorder stops last, but what the others sent just before
    #: they stopped may still be on its way through the router (the lower-priority scans
    #: of the last ticks, on a loaded machine). 0 = close at once.
    drain_quiet_s: Annotated[float, msgspec.Meta(ge=0, le=10)] = 0.3
    drain_max_s: Annotated[float, msgspec.Meta(ge=0, le=60)] = 3.0


_MAZE = object()
_END = object()
Item = tuple[object, object]


class Pending:
    """Items on their way to the writer thread, in arrival order. A put wakes the writer
    only when asked (the last message of a tick, the end) or when ``wake_every`` items are
    waiting; otherwise they wait for the next wake-up or the writer's timeout."""

    def __init__(self, *, wake_every: int = 64) -> None:
        self._items: deque[Item] = deque()
        self._ready = threading.Event()
        self.wake_every = wake_every

    def put(self, item: Item, *, wake: bool = False) -> None:
        self._items.append(item)
        if wake or len(self._items) >= self.wake_every:
            self._ready.set()

    @property
    def woken(self) -> bool:
        """A wake-up is pending: the next :meth:`take` returns at once."""
        return self._ready.is_set()

    def take(self, timeout_s: float) -> list[Item]:
        """Everything waiting, once woken or after ``timeout_s`` (maybe nothing)."""
        self._ready.wait(timeout_s)
        self._ready.clear()  # before draining: a wake-up after this is not lost
        out = []
        while self._items:
            out.append(self._items.popleft())
        return out


class WriterThread(threading.Thread):
    """Drains the queue into the writer; stops on the end marker after writing the rest."""

    def __init__(self, writer: BagWriter, q: Pending, *,
                 ack: Callable[[int], None] | None = None, tick_end_key: str = "",
                 ack_every_ns: int = 500_000_000) -> None:
        super().__init__(name="mcap-writer", daemon=True)
        self.writer = writer
        self.q = q
        self.error: BaseException | None = None
        self.ack = ack
        self.tick_end_key = tick_end_key
        self.ack_every_ns = ack_every_ns
        self.acked_ns = -1
        self.timing: Timing | None = None

    def _tick_written(self) -> None:
        """The last message of a tick (its command) is written: every ``ack_every_ns`` of
        simulated time, close the chunk, flush the file and acknowledge the tick, so what
        the simulator may run ahead of the file is bounded in simulated time."""
        stamp = self.writer.last_stamp_ns
        if self.ack is None or (self.acked_ns >= 0 and stamp - self.acked_ns < self.ack_every_ns):
            return
        self.writer.flush()
        self.acked_ns = stamp
        ack = self.ack  # read once, after the flush: None from the moment the session closes
        if ack is not None:
            ack(stamp)

    def _write(self, key: object, payload: object) -> None:
        w = self.writer
        if key is _MAZE:
            assert isinstance(payload, MazeInfo)
            w.record_maze(payload)
            return
        assert isinstance(key, str) and isinstance(payload, bytes)
        t0 = time.perf_counter()
        w.record(key, payload)
        if self.timing is not None:
            self.timing.add("record", time.perf_counter() - t0)
        if key == self.tick_end_key:
            t0 = time.perf_counter()
            self._tick_written()
            if self.timing is not None:
                self.timing.add("flush and ack", time.perf_counter() - t0)

    def run(self) -> None:
        w = self.writer
        tick = min(max(w.flush_interval_s / 4, 0.01), 0.25)
        try:
            while True:
                for key, payload in self.q.take(tick):
                    if key is _END:
                        return
                    self._write(key, payload)
                w.maybe_flush()
        except Exception as e:  # noqa: BLE001 - disk full, closed file, a bug: report it
            self.error = e
            log.error("recorder: writing failed: %r", e)


def parse_meta(pairs: list[str]) -> dict[str, str]:
    """``key=value`` flags to a dict (keys non-empty)."""
    out: dict[str, str] = {}
    for p in pairs:
        k, sep, v = p.partition("=")
        if not sep or not k.strip():
            raise ConfigError(f"--meta {p!r}: expected key=value")
        out[k.strip()] = v
    return out


def _fetch_maze(bus: BaseBus, q: Pending, stop: threading.Event, retry_s: float) -> None:
    """Ask the simulator's queryable for the true maze until it answers (or stop)."""
    while not stop.is_set():
        info = bus.fetch(T.MAZE, timeout_s=retry_s)
        if info is not None:
            log.info("recorder: true maze %r (%dx%d) received", info.name, info.width,
                     info.height)
            q.put((_MAZE, info), wake=True)
            return
        stop.wait(retry_s)


def next_free(path: Path) -> Path:
    """``path`` if free, else ``<stem>.<n><suffix>`` with the first free n (1, 2, ...)."""
    if not path.exists():
        return path
    for n in range(1, 10_000):
        p = path.with_name(f"{path.stem}.{n}{path.suffix}")
        if not p.exists():
            return p
    raise MazebotError(f"{path}: no free name for a new recording")


def main(cfg: RecorderConfig, bus_cfg: BusConfig, out: Path, *,
         metadata: dict[str, str] | None = None, overwrite: bool = False,
         rotate: bool = False) -> int:
    """Record until SIGINT/SIGTERM; returns the exit code."""
    if out.exists() and rotate:
        new = next_free(out)
        log.warning("recorder: %s exists (restarted?): recording to %s", out, new)
        out = new
    elif out.exists() and not overwrite:
        raise MazebotError(f"{out} exists; pass --overwrite to replace it or --rotate to "
                           "record to a new numbered file next to it")
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    writer = open_writer(cfg, out, namespace=bus_cfg.namespace, metadata=metadata)
    lower_priority(cfg.nice)
    stop = StopFlag().install()  # before connecting: a signal during connect stops cleanly
    with Bus(bus_cfg, "recorder") as bus:
        return record(bus, cfg, out, metadata=metadata, stop=stop, writer=writer)


def open_writer(cfg: RecorderConfig, out: Path, *, namespace: str,
                metadata: dict[str, str] | None = None) -> BagWriter:
    """The recording's writer, its header written: a file that cannot be written (a full
    disk, a read-only folder) is one clear error, before anything connects."""
    try:
        if cfg.ros2:
            from mazebot.services.ros2.bag import Ros2BagWriter

            # BagWriter's interface (record, record_maze, flush, finish, counts), rosbag2 bytes.
            writer = cast(BagWriter, Ros2BagWriter(out, namespace=namespace, metadata=metadata,
                                                   flush_interval_s=cfg.flush_interval_s))
        else:
            writer = BagWriter(out, namespace=namespace, metadata=metadata,
                               chunk_size_bytes=cfg.chunk_size_bytes,
                               compression=cfg.compression,
                               flush_interval_s=cfg.flush_interval_s,
                               foxglove=cfg.foxglove, scene=cfg.scene)
    except OSError as e:
        raise MazebotError(f"{out}: cannot write the recording: {e.strerror or e}") from e
    return writer


def _drain(last_rx: list[float], *, quiet_s: float, max_s: float) -> None:
    """Wait until nothing has been received for ``quiet_s`` (``last_rx[0]``, the monotonic
    instant of the last sample), at most ``max_s``."""
    deadline = time.monotonic() + max_s
    while True:
        now = time.monotonic()
        left = quiet_s - (now - last_rx[0])
        if left <= 0 or now >= deadline:
            return
        time.sleep(min(left, deadline - now))


def record(bus: BaseBus, cfg: RecorderConfig, out: Path, *,
           metadata: dict[str, str] | None = None, stop: StopFlag,
           announce: bool = True, writer: BagWriter | None = None) -> int:
    """Record everything under ``bus``'s namespace to ``out`` until ``stop``; closes the
    bus, then writes what is queued and the file's summary. Exit code 0, or 1 when writing
    failed (the file is finished up to the error)."""
    q = Pending()
    if writer is None:
        writer = open_writer(cfg, out, namespace=bus.ns, metadata=metadata)
    ack_pub = bus.publisher(T.RECORDER_ACK)
    events = bus.publisher(T.EVENTS)
    tick_end = T.CMD_VEL.key(bus.ns)
    def ack(stamp: int) -> None:
        ack_pub.put(RecorderAck(stamp_ns=stamp))

    thread = WriterThread(writer, q, ack=ack,
                          tick_end_key=tick_end,
                          ack_every_ns=round(cfg.ack_every_s * 1e9))
    thread.timing = ack_pub.timing = bus.timing
    thread.start()
    fetch_stop = threading.Event()
    last_rx = [time.monotonic()]

    def on_sample(key: str, data: bytes, _ts: int | None) -> None:
        last_rx[0] = time.monotonic()
        q.put((key, data), wake=key == tick_end)

    try:
        bus.subscribe_raw(T.all_topics_key(bus.ns), on_sample)
        fetcher = threading.Thread(target=_fetch_maze, name="maze-fetch", daemon=True,
                                   args=(bus, q, fetch_stop, cfg.maze_retry_s))
        fetcher.start()
        bus.declare_alive()
        log.info("recorder: recording %s/* to %s", bus.ns, out)
        if announce:
            print(f"recorder ready: recording {bus.ns}/* to {out}", flush=True)
        while not stop.wait(0.2):
            if not thread.is_alive():
                # Writing failed (a full disk, a closed file): say so on the bus, so the run
                # ends naming the recording instead of waiting for acknowledgements.
                events.put(Event(stamp_ns=writer.last_stamp_ns, kind="error", source="recorder",
                                 message=f"recorder: writing {out} failed: {thread.error!r}"))
                break
        fetch_stop.set()
        _drain(last_rx, quiet_s=cfg.drain_quiet_s, max_s=cfg.drain_max_s)
        fetcher.join(timeout=cfg.maze_retry_s + 2.0)
    finally:
        # The session is closed: nothing more arrives. Write what is queued, then the summary.
        # No acknowledgement from here on: nobody could receive it, nor record it.
        thread.ack = None
        bus.close()
        q.put((_END, None), wake=True)
        thread.join()
    if thread.error is not None:
        print(f"recorder: error: {thread.error!r}", flush=True)
    line = finish_file(writer, thread, out)
    if line is None:
        return 1
    if announce:
        print(line, flush=True)
    else:
        log.info("%s", line)
    return 0


def finish_file(writer: BagWriter, thread: WriterThread, out: Path) -> str | None:
    """Once ``thread`` has ended: the file's summary and index. Returns the line saying
    what was recorded, or None when writing failed (the file is then finished up to the
    error, if it can be)."""
    if thread.error is not None:
        try:  # finish what was written, so the file keeps its summary and index
            writer.finish()
        except Exception as e:  # noqa: BLE001 - the first error is the one reported
            log.error("recorder: could not finish %s: %r", out, e)
        return None
    writer.finish()
    total = sum(writer.counts.values())
    return (f"recorder stopped: {total} messages on {len(writer.channels)} channels, "
            f"{sum(writer.rejected.values())} malformed, {out} ({out.stat().st_size} bytes)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot recorder", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE",
                   help="metadata to store in the recording, e.g. maze=FILE planner=astar "
                        "(replay --into planner reads maze and planner from here)")
    exists = p.add_mutually_exclusive_group()
    exists.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    exists.add_argument("--rotate", action="store_true",
                        help="if --out exists (e.g. a restart under supervisord), record to "
                             "<stem>.1<suffix>, <stem>.2<suffix>, ... instead")
    p.add_argument("--config", type=Path, default=None,
                   help="recorder TOML (default deploy/recorder.toml)")
    p.add_argument("--flush-interval", type=float, default=None, metavar="S",
                   help="wall seconds between flushes (a kill loses at most this)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default=None)
    p.add_argument("--no-foxglove", action="store_true",
                   help="do not write the Foxglove channels")
    p.add_argument("--ros2", action="store_true", default=None,
                   help="record the ROS 2 form: --out is a rosbag2 bag folder (mcap, cdr, "
                        "standard types; docs/ros2.md)")
    add_bus_args(p)
    return p


def _run(args: argparse.Namespace) -> int:
    cfg = service_config(args.config, "recorder.toml", RecorderConfig)
    comp: Compression | None = args.compression
    cfg = override(cfg, flush_interval_s=args.flush_interval, compression=comp,
                   foxglove=False if args.no_foxglove else None)
    cfg = override(cfg, ros2=args.ros2)
    return main(cfg, bus_config(args), args.out, metadata=parse_meta(args.meta),
                overwrite=args.overwrite, rotate=args.rotate)


def thread(ctx: ThreadContext) -> Callable[[], int]:
    """The recorder as a thread of an in-process stack (common.pipeline): ``run.mcap`` in
    the run folder, with the stack's choices as its metadata."""
    from mazebot.common.config import load_config

    stack = ctx.stack
    # The in-memory bus delivers as it publishes: nothing is on its way at the stop.
    cfg = override(load_config(ctx.config_path(), RecorderConfig), drain_quiet_s=0.0)
    meta = {"maze": str(stack.maze_path()), "planner": stack.planner,
            "sensing": stack.sensing, "mode": stack.mode,
            "planner_flags": " ".join(ctx.planner_flags), "bus": "memory"}
    bus = ctx.bus()
    return lambda: record(bus, cfg, ctx.out / "run.mcap", metadata=meta, stop=ctx.stop,
                          announce=False)


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot recorder", _run, build_parser(), argv)
