"""One MCAP for a whole fleet on the in-memory bus: every robot's messages, each key on its
own channel (``bot1/odom``, ``bot2/odom``, ...), written as the single robot's recorder
writes them (:class:`~.writer.BagWriter`: the bytes as received, the registry's schemas,
simulation-time stamps, malformed payloads recorded raw and counted), so ``mazebot bag
info`` and :func:`mazebot.read_recording` read it as they read one robot's.

:func:`fleet_recorder` subscribes when it is called, before any clock ticks, so nothing
published from then on is missed; its thread target writes what arrives until the stop.

With ``foxglove`` it also writes the fleet's Foxglove scene (:mod:`.fleetscene`): each
robot's channels under its namespace (``bot1/foxglove/tf``, ...) with its frames under it
(``map -> bot1/odom -> ...``) and its own colour, and the maze once
(``fleet/foxglove/walls``). Without it, the raw channels only.
"""

from __future__ import annotations

import argparse
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, StopFlag
from mazebot.common.config import deploy_path, load_config
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import MazeInfo
from mazebot.common.service import add_bus_args, run_cli

from .fleetscene import FLEET_NAMESPACE, FleetScene
from .foxglove import Derived, SceneConfig
from .node import _END, Pending, RecorderConfig, WriterThread, _fetch_maze, finish_file
from .writer import BagWriter, Compression, maze_key

log = logging.getLogger("mazebot.recorder")

#: Separates the namespaces in the recording's ``namespace`` metadata.
NAMESPACE_SEPARATOR = ","


def check_namespaces(namespaces: Sequence[str]) -> tuple[str, ...]:
    """The robots' namespaces, checked: at least one, each key chunk non-empty and free of
    wildcards, and none inside another (``bot`` and ``bot/arm`` would record ``bot/arm``'s
    messages twice)."""
    nss = tuple(namespaces)
    if not nss:
        raise ConfigError("fleet recorder: no namespace to record")
    for ns in nss:
        if any(not c or "*" in c or NAMESPACE_SEPARATOR in c for c in ns.split("/")):
            raise ConfigError(f"fleet recorder: namespace {ns!r} is not a plain key "
                              "(empty chunk, wildcard or comma)")
    for i, a in enumerate(nss):
        for j, b in enumerate(nss):
            if i != j and (a == b or b.startswith(a + "/")):
                raise ConfigError(f"fleet recorder: namespace {b!r} "
                                  f"{'repeats' if a == b else 'is inside'} {a!r}")
    return nss


class FleetBagWriter(BagWriter):
    """A :class:`BagWriter` for several robots: a key's topic is looked up under the
    namespace it starts with, the true maze is recorded under every namespace (the robots
    share one world), and with ``foxglove`` the fleet's scene is derived (see the module
    docstring; ``scene``: its look). The ``namespace`` metadata lists the namespaces,
    separated by commas."""

    def __init__(self, out: str | Path | IO[bytes], *, namespaces: Sequence[str],
                 metadata: Mapping[str, str] | None = None, chunk_size_bytes: int = 1 << 20,
                 compression: Compression = "zstd", flush_interval_s: float = 0.5,
                 foxglove: bool = False, scene: SceneConfig | None = None) -> None:
        self.namespaces = check_namespaces(namespaces)
        meta = {"robots": str(len(self.namespaces)), **(metadata or {})}
        super().__init__(out, namespace=NAMESPACE_SEPARATOR.join(self.namespaces),
                         metadata=meta, chunk_size_bytes=chunk_size_bytes,
                         compression=compression, flush_interval_s=flush_interval_s,
                         foxglove=False)
        self.fleet_scene = FleetScene(self.namespaces, scene) if foxglove else None
        #: The namespace the derived messages being written are under.
        self._derived_ns = FLEET_NAMESPACE

    def namespace_of(self, key: str) -> str | None:
        """The recorded namespace ``key`` is under, or None."""
        return next((ns for ns in self.namespaces if key.startswith(ns + "/")), None)

    def topic_of(self, key: str) -> T.Topic | None:
        ns = self.namespace_of(key)
        return None if ns is None else T.topic_for_key(key, ns)

    def record(self, key: str, payload: bytes) -> None:
        fleet = self.fleet_scene
        ns = self.namespace_of(key)
        if fleet is None or ns is None:
            super().record(key, payload)
            return
        # The base writer derives from ``self.scene``: the robot's scene for its own key,
        # so the message is decoded once.
        self.scene, self._derived_ns = fleet.robots[ns], ns
        try:
            super().record(key, payload)
        finally:
            self.scene, self._derived_ns = None, FLEET_NAMESPACE
        self._derive(fleet.update_walls, key)

    def record_maze(self, info: MazeInfo, *, namespace: str | None = None) -> None:
        for ns in (namespace,) if namespace else self.namespaces:
            super().record_maze(info, namespace=ns)
        fleet = self.fleet_scene
        if fleet is not None:
            self._derive(lambda: fleet.set_maze(info), maze_key(namespace or self.namespaces[0]))

    def _derived(self, items: list[Derived]) -> None:
        for d in items:
            key = f"{self._derived_ns}/{d.channel}"
            self._write(key, self._derived_channel(key, d.channel), d.stamp_ns, d.data)


def fleet_recorder(router: MemoryRouter | Callable[[str], BaseBus],
                   namespaces: Sequence[str], path: Path, *,
                   metadata: Mapping[str, str], stop: StopFlag,
                   cfg: RecorderConfig | None = None,
                   foxglove: bool = False) -> Callable[[], int]:
    """Record every message published on ``router`` under any of ``namespaces`` to the
    MCAP file ``path`` (replaced if it exists). ``router``: the in-memory bus, or a function
    opening the recorder's session of a namespace (a zenoh :class:`Bus`).

    When called, it opens the file (its header and ``metadata`` written; a file that
    cannot be written is a :class:`MazebotError` here, before anything runs), opens one
    ``recorder`` session per namespace, subscribes it to ``<ns>/**`` and declares its
    liveliness token (``<ns>/alive/recorder``). From then on every message is queued: call
    it before starting the clocks. The returned thread target writes the queue (and the
    true maze, once a simulator's queryable answers) until ``stop`` is set, then closes the
    sessions, writes what is queued and the file's summary; it returns 0, or 1 when writing
    failed (the file is finished up to the error). It returns early, with 1, on a write
    error, so a caller watching its threads sees the failure. Always run it, even for a run
    that failed to start (set ``stop`` first: it then finishes the file at once).

    Set ``stop`` once the publishers have stopped (their threads joined): what is put
    after the sessions close is not recorded. ``foxglove``: also write the fleet's Foxglove
    scene (see the module docstring), unless ``cfg.foxglove`` is false. ``cfg``: chunking,
    compression, flushing and the scene's look (default ``deploy/recorder.toml``); its
    priority, drain and acknowledgement settings do not apply (one process; the bus
    delivers as it publishes; the fleet's clocks wait for no acknowledgement), and
    ``ros2 = true`` is refused (MCAP only).
    """
    nss = check_namespaces(namespaces)
    cfg = cfg or load_config(deploy_path("recorder.toml"), RecorderConfig)
    if cfg.ros2:
        raise ConfigError("fleet recorder: ros2 = true: a fleet is recorded to MCAP only")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = FleetBagWriter(path, namespaces=nss, metadata=metadata,
                                chunk_size_bytes=cfg.chunk_size_bytes,
                                compression=cfg.compression,
                                flush_interval_s=cfg.flush_interval_s,
                                foxglove=foxglove and cfg.foxglove, scene=cfg.scene)
    except OSError as e:
        raise MazebotError(f"{path}: cannot write the recording: {e.strerror or e}") from e
    q = Pending()

    def on_sample(key: str, data: bytes, _ts: int | None) -> None:
        # Never blocks; the writer wakes every ``wake_every`` items or on its timeout
        # (a wake-up per message would take the interpreter from the pipelines).
        q.put((key, data))

    opener: Callable[[str], BaseBus] = (
        (lambda ns: MemoryBus(router, "recorder", namespace=ns))
        if isinstance(router, MemoryRouter) else router)
    buses = [opener(ns) for ns in nss]
    for bus in buses:
        bus.subscribe_raw(T.all_topics_key(bus.ns), on_sample)
        bus.declare_alive()

    def target() -> int:
        thread = WriterThread(writer, q)  # no acknowledgement: no fleet clock waits for one
        fetch_stop = threading.Event()
        fetcher = threading.Thread(target=_fetch_maze, name="maze-fetch", daemon=True,
                                   args=(buses[0], q, fetch_stop, cfg.maze_retry_s))
        try:
            thread.start()
            fetcher.start()
            log.info("recorder: recording %s to %s",
                     ", ".join(f"{ns}/*" for ns in nss), path)
            while not stop.wait(0.2):
                if not thread.is_alive():
                    break  # writing failed: end now, the caller sees this thread stop
            fetch_stop.set()
            fetcher.join(timeout=cfg.maze_retry_s + 2.0)
        finally:
            # The sessions are closed: nothing more arrives. Write what is queued.
            for bus in buses:
                bus.close()
            q.put((_END, None), wake=True)
            if thread.is_alive():
                thread.join()
        line = finish_file(writer, thread, path)
        if line is None:
            log.error("recorder: writing %s failed: %r", path, thread.error)
            return 1
        log.info("%s", line)
        return 0

    return target


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot fleet recorder",
                                description="record every robot of a fleet to one MCAP file")
    add_bus_args(p)
    p.add_argument("--robots", required=True, help="robot names, comma separated")
    p.add_argument("--out", type=Path, required=True, help="the MCAP file")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE",
                   help="metadata of the recording (repeatable)")
    p.add_argument("--no-foxglove", action="store_true",
                   help="record the bus channels only, no Foxglove scene")
    return p


def _main(args: argparse.Namespace) -> int:
    from mazebot.common.bus import Bus
    from mazebot.common.service import bus_config

    meta = {}
    for item in args.meta:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--meta {item!r}: expected KEY=VALUE")
        meta[key] = value
    base = bus_config(args)
    stop = StopFlag().install()
    opened: list[Bus] = []

    def session(ns: str) -> BaseBus:
        bus = Bus(msgspec.structs.replace(base, namespace=ns), "recorder").__enter__()
        opened.append(bus)
        return bus

    try:
        target = fleet_recorder(session, [n for n in args.robots.split(",") if n], args.out,
                                metadata=meta, stop=stop, foxglove=not args.no_foxglove)
    except BaseException:
        for bus in opened:
            bus.close()
        raise
    print(f"fleet recorder: recording to {args.out}", flush=True)
    return target()


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot fleet recorder", _main, parser(), argv)


__all__ = ["FleetBagWriter", "check_namespaces", "fleet_recorder"]
