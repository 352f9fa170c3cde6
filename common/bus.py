"""The Zenoh bus: sessions from a typed config, typed publish/subscribe by topic, decode at
the edge, liveliness tokens, latched state via queryables, clean close on SIGINT/SIGTERM.

Received messages are decoded in the Zenoh callback (pure Python, no Zenoh calls, no
blocking) and handed to the service's thread through a queue: the service's main loop does
the work. A payload that does not decode is logged with its key, counted and dropped.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from types import FrameType
from typing import Any, ClassVar, Literal

import msgspec
import zenoh

from . import topics as T
from .errors import MazebotError
from .messages import decode, encode
from .timing import Timing, for_service

log = logging.getLogger("mazebot.bus")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: A client session connects in attempts this long at first, then up to the longest: between
#: two, the process's stop flag is looked at, so a signal stops a service that is still
#: waiting for its router (zenoh.open blocks, signal handlers run only when it returns).
CONNECT_ATTEMPTS_S = (0.25, 0.5)


class BusConfig(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """How a service joins the bus.

    ``client`` (default) connects to routers in ``connect`` and retries until one is up, so
    start order does not matter; ``peer`` talks to the endpoints directly.
    """

    mode: Literal["client", "peer"] = "client"
    connect: list[str] = msgspec.field(default_factory=lambda: [DEFAULT_ENDPOINT])
    listen: list[str] = msgspec.field(default_factory=list)
    namespace: str = T.DEFAULT_NAMESPACE
    multicast_scouting: bool = False
    lease_ms: int = 10000
    #: A credentials file (``<identity>.cred``, docs/security.md); "" = the session's own in
    #: the folder named by $MAZEBOT_SECRETS, if any. Routers refuse sessions without.
    credentials: str = ""
    #: For ``tls/`` endpoints: the deployment's CA and this side's certificate and key
    #: (mutual TLS).
    tls_root_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""


def zenoh_config(cfg: BusConfig, *, identity: str = "",
                 max_rate_hz: Mapping[str, float] | None = None) -> zenoh.Config:
    """The zenoh.Config of a client or peer session joining as ``identity``.

    ``max_rate_hz`` maps keys to the most samples a second this session takes in on each
    (zenoh's ingress downsampling: the rest are dropped inside zenoh, before any Python
    callback runs). For a subscriber that needs a state, not every sample of it."""
    from .security import client_auth

    conf = zenoh.Config()
    for key, value in client_auth(cfg, identity).items():
        conf.insert_json5(key, json.dumps(value))
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    if cfg.mode == "client":
        conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5("connect/retry", json.dumps(
        {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}))
    conf.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("transport/link/tx/lease", str(cfg.lease_ms))
    if max_rate_hz:
        conf.insert_json5("downsampling", json.dumps(
            downsampling("max_rate", max_rate_hz, flow="ingress")))
    return conf


def downsampling(name: str, max_rate_hz: Mapping[str, float], *, flow: str,
                 link_protocols: Iterable[str] = ()) -> list[dict[str, object]]:
    """zenoh's ``downsampling`` config: the puts on each key at most ``max_rate_hz[key]``
    times a second, on ``flow`` (``ingress`` or ``egress``), on every link or on those of
    ``link_protocols``; [] when no rate is set."""
    rules = [{"key_expr": k, "freq": float(hz)} for k, hz in max_rate_hz.items() if hz > 0]
    if not rules:
        return []
    item: dict[str, object] = {"id": name, "flows": [flow], "messages": ["put"],
                               "rules": rules}
    if link_protocols:
        item["link_protocols"] = list(link_protocols)
    return [item]


class StopFlag:
    """Set by SIGINT/SIGTERM: the first signal asks for a graceful stop, the second forces."""

    #: The flag that receives this process's signals (the last one installed), if any: a
    #: :class:`Bus` still connecting gives up when it has been signalled.
    installed: ClassVar[StopFlag | None] = None

    def __init__(self) -> None:
        self.event = threading.Event()
        self._count = 0
        self._woken = False

    def install(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            # A Python signal handler runs in the main thread only, between two bytecodes.
            # The kernel may deliver the signal to any thread (zenoh's own included), and then
            # a main thread blocked in Event.wait never runs the handler: the stop would wait
            # for a second signal. The C-level handler writes the signal number to the wakeup
            # pipe from whichever thread it lands on; a thread of its own sets the Event
            # (outside signal context, so it never takes that Event's lock re-entrantly).
            wake_r, wake_w = os.pipe()
            os.set_blocking(wake_w, False)
            threading.Thread(target=self._watch, args=(wake_r,), name="stop-signal",
                             daemon=True).start()
            signal.signal(signal.SIGINT, self._handle)
            signal.signal(signal.SIGTERM, self._handle)
            signal.set_wakeup_fd(wake_w, warn_on_full_buffer=False)
            StopFlag.installed = self
        return self

    @property
    def signalled(self) -> bool:
        """Whether a signal (not only :meth:`set`) asked for the stop."""
        return self._count > 0 or self._woken

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        # The first signal's Event is set by _watch; the second forces.
        self._count += 1
        if self._count > 1:
            raise KeyboardInterrupt(f"second signal {signum}: forced stop")
        log.info("signal %d: stopping", signum)

    def _watch(self, wake_r: int) -> None:
        with os.fdopen(wake_r, "rb", buffering=0) as pipe:
            got = pipe.read(1)
        if got:
            self._woken = True
            if not self._count:  # the handler has not run: the main thread is busy in C
                log.info("signal %d: stopping", got[0])
            self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def set(self) -> None:
        self.event.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)


class TypedPublisher:
    """Publishes one topic's message type on its key, over any bus (``put`` sends bytes)."""

    def __init__(self, put: Callable[[bytes], None], topic: T.Topic, key: str, *,
                 matching: Callable[[], bool] = lambda: True) -> None:
        self._put = put
        self._matching = matching
        self.topic = topic
        self.key = key
        self.sent = 0
        #: Set by the runtime when the run is profiled ($MAZEBOT_PROFILE).
        self.timing: Timing | None = None

    def put(self, msg: msgspec.Struct) -> bytes:
        if not isinstance(msg, self.topic.type):
            raise TypeError(f"{self.key} carries {self.topic.type.__name__}, "
                            f"not {type(msg).__name__}")
        tm = self.timing
        if tm is None:
            data = encode(msg)
            self._put(data)
        else:
            t0 = time.perf_counter()
            data = encode(msg)
            t1 = time.perf_counter()
            tm.mark("sent", self.topic.name, getattr(msg, "stamp_ns", 0), time.time_ns())
            self._put(data)
            tm.add(f"encode {self.topic.name}", t1 - t0)
            tm.add(f"put {self.topic.name}", time.perf_counter() - t1)
        self.sent += 1
        return data

    def put_raw(self, data: bytes) -> None:
        """Publish bytes as they are (replay, or a repeated answer)."""
        self._put(data)
        self.sent += 1
        if self.timing is not None:
            self.timing.add(f"put_raw {self.topic.name}", 0.0)

    def matching(self) -> bool:
        """Whether a subscriber for this key is known to be there."""
        return self._matching()


Received = tuple[T.Topic, Any]


class BaseBus:
    """What every bus shares, whatever carries the bytes: the inbox, decoding at the edge
    (a malformed payload is logged with its key, counted and dropped), the message loop.

    Implementations (:class:`Bus` over Zenoh, :class:`~mazebot.common.membus.MemoryBus` in
    one process) carry encoded bytes and give the same semantics: per-subscriber order, one
    wildcard subscriber keeping a publisher's order across keys, queryables for latched
    state, liveliness tokens."""

    def __init__(self, service: str, namespace: str) -> None:
        self.service = service
        self.ns = namespace
        #: A SimpleQueue: put and get in C, no Condition to notify, where queue.Queue took
        #: tens of microseconds per message on the in-memory bus (a few per tick).
        self.inbox: queue.SimpleQueue[Received] = queue.SimpleQueue()
        #: Rejected input by topic name, and by (key, reason).
        self.rejected: Counter[str] = Counter()
        self.rejected_by: Counter[tuple[str, str]] = Counter()
        self.received: Counter[str] = Counter()
        self.timing = for_service(service)
        #: Set by the runtime before it declares publishers: realtime may drop droppable
        #: topics under congestion, lockstep never.
        self.lockstep = True

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError

    # ----- the bus primitives every implementation provides --------------------------------
    def publisher(self, topic: T.Topic, *, source: str | None = None) -> TypedPublisher:
        """A publisher of ``topic``; a per-sender topic goes on this session's key, or on
        ``source``'s (a replay republishing what another service sent)."""
        raise NotImplementedError

    def subscribe_raw(self, key_expr: str,
                      callback: Callable[[str, bytes, int | None], None]) -> None:
        """Raw samples (key, payload bytes, timestamp ns or None), e.g. for the recorder."""
        raise NotImplementedError

    def serve(self, q: T.Queryable, supplier: Callable[[], msgspec.Struct | None]) -> None:
        """Answer ``q`` with ``supplier()`` (cheap and non-blocking); no reply while it
        returns None."""
        raise NotImplementedError

    def _replies(self, key: str, timeout_s: float) -> Iterator[bytes]:
        raise NotImplementedError

    def declare_alive(self) -> None:
        """Declare this service's liveliness token; call once its subscriptions exist."""
        raise NotImplementedError

    def alive_services(self, *, timeout_s: float = 1.0) -> set[str]:
        """Services whose liveliness tokens are visible now."""
        raise NotImplementedError

    def wait_alive(self, services: Iterable[str], *, timeout_s: float,
                   stop: StopFlag | None = None) -> set[str]:
        """Wait until every named service has a liveliness token; returns the ones missing
        when ``timeout_s`` runs out (empty set on success)."""
        raise NotImplementedError

    # ----- built on the primitives ---------------------------------------------------------
    def subscribe(self, topic: T.Topic, callback: Callable[[T.Topic, Any], None] | None = None,
                  *, namespace: str | None = None) -> None:
        """Subscribe to a topic (of ``namespace``, default this session's: a fleet's robot
        hears the others'); decoded messages go to ``callback`` (called in the bus's
        thread: it must not block; it may publish) or, by default, to :attr:`inbox`.

        Each subscriber has its own delivery thread: messages of *different* topics
        subscribed this way may reach the inbox out of publication order. Use
        :meth:`subscribe_many` when that order matters."""
        deliver = callback or self._to_inbox
        self.subscribe_raw(topic.key(self.ns if namespace is None else namespace),
                           lambda key, data, _ts: self._deliver(topic, key, data, deliver))

    def subscribe_many(self, wanted: Iterable[T.Topic], *, ordered: bool = True,
                       callback: Callable[[T.Topic, Any], None] | None = None) -> None:
        """Subscribe to several topics so they reach :attr:`inbox` (or ``callback``, as in
        :meth:`subscribe`) in publication order (``ordered``, the default; else each in its
        own order, for inputs joined by stamp).

        One wildcard subscriber on the namespace keeps the order of one publisher's
        messages across keys (with one Zenoh subscriber per topic, 299 of 300 scan/odom
        pairs arrived swapped through a router); samples of other keys are ignored before
        decoding."""
        by_key = {t.key(self.ns): t for t in wanted}
        if len(by_key) == 1 or not ordered:
            # No order across keys wanted: one subscriber per key, so only these keys'
            # samples are routed here (a wildcard gets every key of the namespace).
            for topic in by_key.values():
                self.subscribe(topic, callback)
            return

        wanted_topics = set(by_key.values())
        deliver = callback or self._to_inbox

        def on_sample(key: str, data: bytes, _ts: int | None) -> None:
            topic = by_key.get(key) or T.topic_for_key(key, self.ns)
            if topic is not None and topic in wanted_topics:
                self._deliver(topic, key, data, deliver)

        self.subscribe_raw(T.all_topics_key(self.ns), on_sample)

    def _to_inbox(self, topic: T.Topic, msg: Any) -> None:
        self.inbox.put((topic, msg))

    def _deliver(self, topic: T.Topic, key: str, payload: bytes,
                 deliver: Callable[[T.Topic, Any], None]) -> None:
        """Decode at the edge: a payload over the topic's size limit, one that does not
        decode to the topic's type (unknown fields included), or one whose sender does not
        match its key is logged (once per key and reason, with the count), counted, dropped."""
        tm = self.timing
        if tm is not None:
            t_recv, t0 = time.time_ns(), time.perf_counter()
        if len(payload) > topic.max_bytes:
            self._reject(topic, key, "too_large", f"oversized {topic.type.__name__}",
                         f"{len(payload)} bytes, over the {topic.max_bytes} allowed")
            return
        try:
            msg = decode(payload, topic.type)
        except (msgspec.DecodeError, msgspec.ValidationError) as e:
            self._reject(topic, key, "malformed", f"malformed {topic.type.__name__}", str(e))
            return
        source = topic.source_of(key)
        if source is not None and getattr(msg, "source", source) != source:
            self._reject(topic, key, "wrong_source", f"{topic.type.__name__} of another source",
                         f"says it is from {msg.source!r}, sent on {source!r}'s key")
            return
        self.received[topic.name] += 1
        if tm is not None:
            tm.add(f"decode {topic.name}", time.perf_counter() - t0)
            tm.mark("recv", topic.name, msg.stamp_ns, t_recv)
        deliver(topic, msg)

    def _reject(self, topic: T.Topic, key: str, reason: str, what: str, detail: str) -> None:
        self.rejected[topic.name] += 1
        self.rejected_by[(key, reason)] += 1
        n = self.rejected_by[(key, reason)]
        if n == 1 or n % 1000 == 0:  # once per key and reason, then a reminder with the count
            log.warning("%s: dropped %s on %s (%d so far): %s", self.service, what, key, n,
                        detail)

    def messages(self, stop: StopFlag, *, timeout_s: float = 0.1) -> Iterator[Received]:
        """Yield received messages until ``stop`` is set (checks it every ``timeout_s``)."""
        while not stop.is_set():
            try:
                yield self.inbox.get(timeout=timeout_s)
            except queue.Empty:
                continue

    def fetch(self, q: T.Queryable, *, timeout_s: float = 2.0,
              best: Callable[[Any], Any] | None = None) -> Any | None:
        """The latched state behind ``q``, or None when nobody answers. With several
        servers, the first valid reply, or with ``best`` the reply for which ``best(msg)`` is
        largest (e.g. the newest map version)."""
        key = q.key(self.ns)
        chosen: Any | None = None
        for payload in self._replies(key, timeout_s):
            try:
                msg = decode(payload, q.type)
            except (msgspec.DecodeError, msgspec.ValidationError) as e:
                self.rejected[q.name] += 1
                log.warning("%s: dropped malformed reply on %s: %s", self.service, key, e)
                continue
            if best is None:
                return msg
            if chosen is None or best(msg) > best(chosen):
                chosen = msg
        return chosen


#: Topic priorities (common/topics.py) as Zenoh's.
PRIORITIES = {"interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
              "data_high": zenoh.Priority.DATA_HIGH, "data": zenoh.Priority.DATA}


class NoRouterError(MazebotError):
    """No router answered a bounded connect in time (the endpoint may still come up)."""


#: What a refused session says when it had no credentials at all.
NO_CREDENTIALS = ("none (no --credentials, no $MAZEBOT_SECRETS, no runs/stack/secrets in "
                  "the working folder)")


class CredentialsRefused(NoRouterError):
    """A router listens at the endpoint but refused the session: its credentials (none, or
    a stack's other than this router's)."""


def _listening(endpoints: Iterable[str], *, timeout_s: float = 0.5) -> str:
    """The first ``tcp/``/``tls/`` endpoint where something accepts a TCP connection ("" if
    none): a router that refused a session is there, one that is missing is not."""
    import socket

    for ep in endpoints:
        proto, _, rest = ep.partition("/")
        host, _, port = rest.split("#", 1)[0].split("?", 1)[0].rpartition(":")
        if proto not in ("tcp", "tls") or not port.isdigit():
            continue
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
                return ep
        except OSError:
            continue
    return ""


class Interrupted(SystemExit):
    """A stop was asked for (a signal, or ``stop``) while the bus was still connecting.

    Nothing had started, so this is a clean exit, code 0: a SystemExit goes through every
    ``with`` and ``finally`` on its way out, and no ``except Exception`` takes it for an
    error."""

    def __init__(self, message: str) -> None:
        super().__init__(0)
        self.message = message

    def __str__(self) -> str:
        return self.message


class Bus(BaseBus):
    """One Zenoh session of one service.

    A client session retries until a router answers (services: start order does not
    matter); with ``connect_timeout_s`` (tools such as ``mazebot status``) it fails instead
    with a :class:`~common.errors.MazebotError` naming the endpoints. While it waits, a
    signal to the process (its installed :class:`StopFlag`) or ``stop`` ends the wait with
    :class:`Interrupted`."""

    def __init__(self, cfg: BusConfig, service: str, *,
                 connect_timeout_s: float | None = None, stop: StopFlag | None = None,
                 max_rate_hz: Mapping[str, float] | None = None) -> None:
        super().__init__(service, cfg.namespace)
        self.cfg = cfg
        #: Keys this session takes in at most so often (see :func:`zenoh_config`).
        self.max_rate_hz = dict(max_rate_hz or {})
        self.connect_timeout_s = connect_timeout_s
        self.stop = stop
        self._session: zenoh.Session | None = None
        self._keep: list[Any] = []

    # ----- lifecycle ----------------------------------------------------------------------
    def __enter__(self) -> Bus:
        if self.cfg.mode != "client":
            self._session = zenoh.open(zenoh_config(self.cfg, identity=self.service,
                                                    max_rate_hz=self.max_rate_hz))
            return self
        if self.connect_timeout_s is not None and not self.connect_timeout_s > 0:
            raise MazebotError(f"connect timeout must be > 0, got {self.connect_timeout_s}")
        self._session = self._connect()
        return self

    def _connect(self) -> zenoh.Session:
        """A client session, connected in short attempts (CONNECT_ATTEMPTS_S) until a router
        answers, ``connect_timeout_s`` runs out or a stop is asked for."""
        where = ", ".join(self.cfg.connect) or "(no endpoint)"
        deadline = (None if self.connect_timeout_s is None
                    else time.monotonic() + self.connect_timeout_s)
        n = 0
        while True:  # bounded by the deadline, or by a signal
            if self.stop is not None and self.stop.is_set() or (
                    StopFlag.installed is not None and StopFlag.installed.signalled):
                log.info("%s: stop asked for while connecting to %s: exiting", self.service,
                         where)
                raise Interrupted(f"{self.service}: stopped while connecting to {where}")
            attempt_s = CONNECT_ATTEMPTS_S[min(n, len(CONNECT_ATTEMPTS_S) - 1)]
            if deadline is not None:
                attempt_s = min(attempt_s, deadline - time.monotonic())
            conf = zenoh_config(self.cfg, identity=self.service, max_rate_hz=self.max_rate_hz)
            conf.insert_json5("connect/timeout_ms", str(max(1, int(attempt_s * 1000))))
            conf.insert_json5("connect/exit_on_failure", "true")
            try:
                return zenoh.open(conf)
            except zenoh.ZError as e:
                if "Unable to connect" not in str(e):  # not a router missing: a bad config
                    raise MazebotError(f"{self.service}: cannot open a zenoh session to "
                                       f"{where}: {e}") from e
                if deadline is not None and time.monotonic() >= deadline:
                    there = _listening(self.cfg.connect)
                    if there:
                        from .security import find_credentials

                        creds = find_credentials(self.service,
                                                 explicit=self.cfg.credentials or "")
                        used = str(creds) if creds else NO_CREDENTIALS
                        what = ("this session (its credentials, or its TLS certificate)"
                                if there.startswith("tls/") else "these credentials")
                        raise CredentialsRefused(
                            f"router at {there} refused {what}: {used}") from e
                    raise NoRouterError(
                        f"no zenoh router answered at {where} within "
                        f"{self.connect_timeout_s:g} s (is `mazebot router` running "
                        f"there?)"
                    ) from e
                if n == 0:
                    log.info("%s: no router at %s yet: retrying", self.service, where)
            n += 1

    def close(self) -> None:
        if self._session is not None:
            for ent in reversed(self._keep):
                try:
                    ent.undeclare()
                except zenoh.ZError:  # already gone with a closed link
                    pass
            self._keep.clear()
            self._session.close()
            self._session = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("bus is not open: use 'with Bus(...) as bus'")
        return self._session

    # ----- publish / subscribe -------------------------------------------------------------
    def publisher(self, topic: T.Topic, *, source: str | None = None) -> TypedPublisher:
        key = topic.publish_key(self.ns, source or self.service)
        # Lockstep never drops (a lost sample stalls the clock until the resend); realtime
        # lets a droppable topic (the scan) go under congestion rather than delay the rest.
        drop = topic.droppable and not self.lockstep
        pub = self.session.declare_publisher(
            key, encoding=zenoh.Encoding(topic.encoding),
            congestion_control=(zenoh.CongestionControl.DROP if drop
                                else zenoh.CongestionControl.BLOCK),
            priority=PRIORITIES[topic.priority], express=topic.express,
            reliability=zenoh.Reliability.RELIABLE)
        self._keep.append(pub)
        return TypedPublisher(pub.put, topic, key,
                              # zenoh's stub says bool; the object is a MatchingStatus.
                              matching=lambda: bool(
                                  pub.matching_status.matching))  # type: ignore[attr-defined]

    def subscribe_raw(self, key_expr: str,
                      callback: Callable[[str, bytes, int | None], None]) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            ts = sample.timestamp
            callback(str(sample.key_expr), sample.payload.to_bytes(),
                     None if ts is None else int(ts.get_time().timestamp() * 1e9))

        self._keep.append(self.session.declare_subscriber(key_expr, on_sample))

    # ----- latched state -------------------------------------------------------------------
    def serve(self, q: T.Queryable, supplier: Callable[[], msgspec.Struct | None]) -> None:
        key = q.key(self.ns)

        def on_query(query: zenoh.Query) -> None:
            msg = supplier()
            if msg is not None:
                query.reply(key, encode(msg))

        self._keep.append(self.session.declare_queryable(key, on_query))

    def _replies(self, key: str, timeout_s: float) -> Iterator[bytes]:
        # Every replier's answer: Zenoh's default consolidation keeps one reply per key,
        # whoever sent it, and then "the newest version wins" could not hold.
        for reply in self.session.get(key, timeout=timeout_s,
                                      consolidation=zenoh.ConsolidationMode.NONE):
            if reply.ok is not None:
                yield reply.ok.payload.to_bytes()

    # ----- liveliness ----------------------------------------------------------------------
    def declare_alive(self) -> None:
        tok = self.session.liveliness().declare_token(T.alive_key(self.service, self.ns))
        self._keep.append(tok)

    def alive_services(self, *, timeout_s: float = 1.0, settle_s: float = 0.2) -> set[str]:
        # A liveliness get through a router was seen to return no reply now and then (2 of
        # 15 tries) while the tokens were there: ask both ways, a get and a subscriber with
        # history, and take the union once no new token came for ``settle_s``.
        names: set[str] = set()
        lock = threading.Lock()
        arrived = threading.Event()

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                with lock:
                    names.add(str(sample.key_expr).rsplit("/", 1)[-1])
                arrived.set()

        sub = self.session.liveliness().declare_subscriber(
            T.alive_prefix(self.ns), on_token, history=True)
        try:
            for reply in self.session.liveliness().get(T.alive_prefix(self.ns),
                                                       timeout=timeout_s):
                if reply.ok is not None:
                    with lock:
                        names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                arrived.clear()
                if not arrived.wait(min(settle_s, max(deadline - time.monotonic(), 0.0))):
                    break
        finally:
            sub.undeclare()
        with lock:
            return set(names)

    def wait_alive(self, services: Iterable[str], *, timeout_s: float,
                   stop: StopFlag | None = None) -> set[str]:
        wanted = set(services)
        seen: set[str] = set()
        changed = threading.Event()
        lock = threading.Lock()

        def on_token(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            with lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    seen.add(name)
                else:
                    seen.discard(name)
            changed.set()

        sub = self.session.liveliness().declare_subscriber(
            T.alive_prefix(self.ns), on_token, history=True)
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                with lock:
                    missing = wanted - seen
                if not missing or (stop is not None and stop.is_set()):
                    return missing
                left = deadline - time.monotonic()
                if left <= 0:
                    return missing
                changed.wait(min(left, 0.1))
                changed.clear()
        finally:
            sub.undeclare()


def configure_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
