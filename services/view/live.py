"""The live view: bus samples in, Foxglove WebSocket messages out, never holding anyone up.

:class:`LiveView` owns a foxglove-sdk WebSocket server on its own ``foxglove.Context`` (so
nothing else in the process logs to it) and one thread. The bus callback only puts ``(key,
bytes)`` into a bounded queue and, when the queue is full, drops the sample and counts it:
the view is never on the lockstep's critical path, however slow its clients are (the SDK
itself drops the oldest data for a client whose backlog is full).

The thread takes what is queued every 0.1 s and sends:

- the raw mazebot channel (``bot/odom``, ...), the bytes as they travelled, with the same
  JSON Schema as the recording's channel, so a layout made for a recording works live;
- the Foxglove channels the recording has (:mod:`mazebot.services.recorder.foxglove`, the
  same converter: walls, plan, robot, tf, scan, trail, log, status).

Every sample goes through the converter (the trail, the moves and the cross-track error
need them all), but the channels of a state (odometry, scan, map, plan, command; tf, trail,
status) send only their batch's last message: at real time that is every message, and a
lockstep run going 40 times faster sends a display's worth, not hundreds a second. Events,
walls, the plan's scene, the robot and the log go out in full.

The first message of each of those sampled channels always goes out, so a client that
subscribed before the first tick (``--wait-for-client``) has every channel from tick 0. The
raw channels of the registry's single-key topics are advertised from the start, for such a
client to subscribe to before anything is published.

Every message's log time is its ``stamp_ns`` (simulation time), and the server broadcasts
the latest stamp as its time, so Foxglove's clock follows the simulation. What a late client
would otherwise never see (the walls, the plan, the robot model, the trail, the true maze)
is sent again when a client subscribes to its channel.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass

import foxglove
import msgspec
from foxglove.websocket import Capability, ChannelView, Client, ServerListener

from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, StopFlag
from mazebot.common.messages import MazeInfo, decode, encode, json_schema
from mazebot.services.recorder.foxglove import (
    CHANNELS,
    Derived,
    FoxgloveScene,
    SceneConfig,
    channel_schema,
)

log = logging.getLogger("mazebot.view")

#: Seconds between the view thread's batches, and the most samples in one.
BATCH_S = 0.1
MAX_BATCH = 2000
#: Channels of a state sampled once per batch (its last message): a run going faster than
#: real time would otherwise send hundreds a second, more than a display shows, and load the
#: machine the pipeline runs on. At real time (10 Hz ticks) every message goes out. Events,
#: walls, the plan, the robot and the log are always sent in full.
LATEST_RAW = frozenset({"odom", "scan", "obstacles", "planner", "cmd_vel", "recorder_ack"})
LATEST_DERIVED = frozenset({"foxglove/tf", "foxglove/scan", "foxglove/trail",
                            "foxglove/status"})
#: How long a client's subscriptions must have been still, and at most how long to wait for
#: that, before a view awaited by the simulator says it is ready (s).
SUBSCRIBE_QUIET_S = 0.25
SUBSCRIBE_SETTLE_S = 2.0
#: Derived channels whose last message a newly subscribed client is sent.
LATCHED = ("foxglove/walls", "foxglove/plan", "foxglove/robot", "foxglove/trail")


@dataclass(frozen=True)
class ViewStats:
    received: int
    dropped: int
    malformed: int
    sent: int


class _Listener(ServerListener):
    """Server callbacks (in the server's thread): note which channels want a re-send."""

    def __init__(self, view: LiveView) -> None:
        self.view = view

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.view.want_resend(channel.topic)
        self.view.last_subscribe_t = time.monotonic()
        self.view.subscribed.set()


class LiveView:
    """A Foxglove WebSocket server fed from the bus (see the module docstring)."""

    def __init__(self, *, namespace: str, host: str = "127.0.0.1", port: int = 8765,
                 name: str = "mazebot", queue_size: int = 2048,
                 scene: SceneConfig | None = None, tls_cert: bytes | None = None,
                 tls_key: bytes | None = None, sampled: bool = False) -> None:
        self.namespace = namespace
        self.host = host
        self.tls = tls_cert is not None
        self.ctx = foxglove.Context()
        self.scene = FoxgloveScene(scene, sampled=sampled)
        self._q: queue.Queue[tuple[str, bytes] | None] = queue.Queue(maxsize=queue_size)
        # Raw channels are made per key as samples arrive (a topic may have a key per
        # publishing service).
        self._raw: dict[str, foxglove.Channel] = {}
        self._maze_key = T.MAZE.key(namespace)
        self._raw[self._maze_key] = self._json_channel(self._maze_key, MazeInfo)
        for topic in T.TOPICS:
            if not topic.per_source:
                self._raw[topic.key(namespace)] = self._json_channel(topic.key(namespace),
                                                                     topic.type)
        self._derived: dict[str, foxglove.Channel] = {}
        for ch in CHANNELS:
            s = channel_schema(ch)
            self._derived[ch] = foxglove.Channel(
                f"{namespace}/{ch}", schema=foxglove.Schema(name=s.name, encoding=s.encoding,
                                                            data=s.data),
                message_encoding=s.message_encoding, context=self.ctx)
        self._latched: dict[str, Derived] = {}
        self._maze_bytes: bytes | None = None
        self._resend: set[str] = set()
        self._resend_lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.dropped = 0
        self.malformed = 0
        self.sent = 0
        self._last_stamp = -1
        self._stop = threading.Event()
        self._latest: dict[str, tuple[foxglove.Channel, bytes, int]] = {}
        #: Sampled channels (raw keys, derived names) whose first message has gone out.
        self._first_sent: set[str] = set()
        #: Set once a client has subscribed to a channel (the server's thread sets it), and
        #: when it last subscribed to one.
        self.subscribed = threading.Event()
        self.last_subscribe_t = 0.0
        self._scan_keys = {T.SCAN.key(namespace)}
        #: Scans skipped for a later one in the same batch.
        self.sampled = 0
        self.server = foxglove.start_server(
            name=name, host=host, port=port, context=self.ctx,
            capabilities=[Capability.Time], server_listener=_Listener(self),
            tls_cert=tls_cert, tls_key=tls_key)
        self._thread = threading.Thread(target=self._run, name="view", daemon=True)
        self._thread.start()

    def _json_channel(self, key: str, typ: type[msgspec.Struct]) -> foxglove.Channel:
        schema = foxglove.Schema(name=f"mazebot.{typ.__name__}", encoding="jsonschema",
                                 data=msgspec.json.encode(json_schema(typ)))
        return foxglove.Channel(key, schema=schema, message_encoding="json", context=self.ctx)

    def has_subscriber(self) -> bool:
        """Whether a client is subscribed to any channel now."""
        return any(ch.has_sinks() for ch in (*self._raw.values(), *self._derived.values()))

    def wait_for_client(self, stop: threading.Event | StopFlag, *, poll_s: float = 0.05
                        ) -> bool:
        """Block until a client has subscribed (True) or ``stop`` is set (False). The
        subscription is seen through the server's callback, then confirmed on the channels,
        so a message logged from then on reaches that client."""
        while not stop.is_set():
            if self.subscribed.wait(poll_s) and self.has_subscriber():
                break
        else:
            return False
        # A client subscribes to its channels one by one: the first tick waits until its
        # subscriptions have come in (none for SUBSCRIBE_QUIET_S, at most
        # SUBSCRIBE_SETTLE_S), or a channel it subscribed to last would miss tick 0.
        first = time.monotonic()
        while not stop.is_set() and time.monotonic() - first < SUBSCRIBE_SETTLE_S:
            if time.monotonic() - self.last_subscribe_t >= SUBSCRIBE_QUIET_S:
                break
            stop.wait(poll_s)
        return not stop.is_set()

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{'wss' if self.tls else 'ws'}://{host}:{self.port}"

    # ----- inputs (any thread) -------------------------------------------------------------
    def on_sample(self, key: str, data: bytes, _ts: int | None = None) -> None:
        """A bus callback: queue the sample, or drop it when the queue is full."""
        try:
            self._q.put_nowait((key, data))
        except queue.Full:
            self.dropped += 1

    def set_maze(self, info: MazeInfo) -> None:
        self.on_sample(self._maze_key, encode(info))

    def want_resend(self, topic: str) -> None:
        with self._resend_lock:
            self._resend.add(topic)

    def attach(self, bus: BaseBus) -> None:
        """Subscribe to every topic under the bus's namespace."""
        bus.subscribe_raw(T.all_topics_key(bus.ns), self.on_sample)

    # ----- the thread -------------------------------------------------------------------------
    def _run(self) -> None:
        # In batches, BATCH_S apart: a display needs no more, and one wake-up per batch
        # rather than per sample keeps the view from contending for the interpreter with
        # the pipeline's threads (the in-memory stack runs them all in one process).
        while True:
            batch: list[tuple[str, bytes] | None] = []
            try:
                batch.append(self._q.get(timeout=0.2))
                while len(batch) < MAX_BATCH:
                    batch.append(self._q.get_nowait())
            except queue.Empty:
                pass
            stamp = self._last_stamp
            # A scan keeps no state in the scene: only a batch's last one per key is shown
            # (and the very first, see the module docstring).
            last_scan = {item[0]: i for i, item in enumerate(batch)
                         if item is not None and item[0] in self._scan_keys}
            for i, item in enumerate(batch):
                if item is None:
                    return
                if item[0] in last_scan and last_scan[item[0]] != i and \
                        self.counts[item[0]] > 0:
                    self.sampled += 1
                    continue
                try:
                    self._handle(*item)
                except Exception as e:  # noqa: BLE001 - a view never stops: log, count, go on
                    self.malformed += 1
                    log.warning("view: could not show a message on %s: %r", item[0], e)
            try:
                self._flush_latest()
                self._resend_latched()
                if self._last_stamp > stamp:
                    self.server.broadcast_time(self._last_stamp)
            except Exception as e:  # noqa: BLE001
                log.warning("view: %r", e)
            self._stop.wait(BATCH_S)

    def _handle(self, key: str, data: bytes) -> None:
        self.counts[key] += 1
        raw = self._raw.get(key)
        if key == self._maze_key:
            info = decode(data, MazeInfo)
            self._maze_bytes = data
            assert raw is not None
            raw.log(data, log_time=max(info.stamp_ns, 0))
            self._send(self.scene.set_maze(info))
            return
        topic = T.topic_for_key(key, self.namespace)
        if topic is None:
            return
        if topic.name == "scan" and not self._derived["foxglove/scan"].has_sinks() and (
                raw is None or not raw.has_sinks()):
            return  # nobody watches the scan, and the scene keeps no state of it
        try:
            msg = decode(data, topic.type)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as e:
            self.malformed += 1
            log.warning("view: malformed %s on %s (dropped, %d so far): %s",
                        topic.type.__name__, key, self.malformed, e)
            return
        stamp = int(msg.stamp_ns)
        if raw is None:
            raw = self._raw[key] = self._json_channel(key, topic.type)
        if topic.name in LATEST_RAW and self._sent_first(key, raw):
            self._latest[key] = (raw, data, stamp)
        else:
            raw.log(data, log_time=stamp)
        self._last_stamp = max(self._last_stamp, stamp)
        self._send(self.scene.on_message(topic, msg))

    def _send(self, items: list[Derived]) -> None:
        for d in items:
            if d.channel in LATCHED:
                self._latched[d.channel] = d
            if d.channel in LATEST_DERIVED and self._sent_first(d.channel,
                                                                  self._derived[d.channel]):
                self._latest[d.channel] = (self._derived[d.channel], d.data, d.stamp_ns)
                continue
            self._derived[d.channel].log(d.data, log_time=d.stamp_ns)
            self.sent += 1

    def _sent_first(self, name: str, channel: foxglove.Channel) -> bool:
        """Whether a sampled channel's first message has gone out to a client already
        (else the caller sends this one at once)."""
        if name in self._first_sent:
            return True
        if channel.has_sinks():
            self._first_sent.add(name)
        return False

    def _flush_latest(self) -> None:
        """Send the last message of each sampled channel this batch had (see LATEST_RAW)."""
        latest, self._latest = self._latest, {}
        for channel, data, stamp in latest.values():
            channel.log(data, log_time=stamp)
            self.sent += 1

    def _resend_latched(self) -> None:
        with self._resend_lock:
            topics, self._resend = self._resend, set()
        for topic in topics:
            if topic == self._maze_key and self._maze_bytes is not None:
                self._raw[self._maze_key].log(self._maze_bytes, log_time=0)
            ch = topic.removeprefix(f"{self.namespace}/")
            d = self._latched.get(ch)
            if d is not None:
                self._derived[ch].log(d.data, log_time=d.stamp_ns)

    # ----- lifecycle --------------------------------------------------------------------------
    def stats(self) -> ViewStats:
        return ViewStats(received=sum(self.counts.values()), dropped=self.dropped,
                         malformed=self.malformed, sent=self.sent)

    def close(self) -> None:
        """Stop the thread (what is queued is dropped) and the server."""
        self._stop.set()
        while True:
            try:
                self._q.put_nowait(None)
                break
            except queue.Full:
                try:
                    self._q.get_nowait()
                except queue.Empty:
                    pass
        self._thread.join(timeout=5.0)
        self.server.stop()
