"""An in-memory bus: the whole pipeline in one process, with the Zenoh bus's semantics.

A :class:`MemoryRouter` stands in for the zenoh router; each service opens a
:class:`MemoryBus` on it. Payloads travel as the same encoded bytes as on Zenoh and are
decoded at the subscriber's edge, so malformed input, recording and replay behave the same.
Semantics kept from Zenoh:

- a subscriber sees one publisher's samples in publication order (delivery is synchronous,
  in the publisher's thread, so a wildcard subscriber keeps the order across keys);
- callbacks must not block; a callback may publish (a running node answers in the thread
  that delivered its input), and that put delivers in turn, nested in the same thread;
- a queryable answers a ``get`` with the supplier's current state; nobody serving means no
  reply, at once;
- liveliness tokens appear on ``declare_alive`` and vanish when the bus closes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Iterator

import msgspec

from . import topics as T
from .bus import BaseBus, StopFlag, TypedPublisher
from .messages import encode

RawCallback = Callable[[str, bytes, int | None], None]


def key_matches(expr: str, key: str) -> bool:
    """Zenoh key-expression matching for the forms mazebot uses: ``*`` is one chunk,
    ``**`` any number of chunks (zero included)."""
    return _match(expr.split("/"), key.split("/"))


def _match(ex: list[str], ks: list[str]) -> bool:
    if not ex:
        return not ks
    head, rest = ex[0], ex[1:]
    if head == "**":
        return any(_match(rest, ks[i:]) for i in range(len(ks) + 1))
    if not ks:
        return False
    return (head == "*" or head == ks[0]) and _match(rest, ks[1:])


class MemoryRouter:
    """The in-process meeting point of :class:`MemoryBus` sessions."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: list[tuple[int, str, RawCallback]] = []
        # key -> the callbacks of the subscriptions matching it: every tick puts the same
        # few keys, and matching each against every expression was a good part of a tick.
        self._routes: dict[str, list[RawCallback]] = {}
        self._queryables: list[tuple[int, str, Callable[[], msgspec.Struct | None]]] = []
        self._tokens: dict[str, int] = {}
        self._alive_changed = threading.Condition(self._lock)
        self._next_id = 0
        self.puts = 0

    def _id(self) -> int:
        with self._lock:
            self._next_id += 1
            return self._next_id

    def put(self, key: str, data: bytes) -> None:
        with self._lock:
            subs = self._routes.get(key)
            if subs is None:
                subs = self._routes[key] = [cb for _, expr, cb in self._subs
                                            if key_matches(expr, key)]
            self.puts += 1
        stamp = time.time_ns()
        for cb in subs:
            cb(key, data, stamp)

    def matching(self, key: str) -> bool:
        with self._lock:
            return any(key_matches(expr, key) for _, expr, _ in self._subs)

    def subscribe(self, owner: int, expr: str, cb: RawCallback) -> None:
        with self._lock:
            self._subs.append((owner, expr, cb))
            self._routes.clear()

    def serve(self, owner: int, key: str, supplier: Callable[[], msgspec.Struct | None]
              ) -> None:
        with self._lock:
            self._queryables.append((owner, key, supplier))

    def query(self, key: str) -> list[bytes]:
        with self._lock:
            suppliers = [s for _, k, s in self._queryables if key_matches(key, k)]
        out = []
        for supplier in suppliers:
            msg = supplier()
            if msg is not None:
                out.append(encode(msg))
        return out

    def declare_token(self, owner: int, key: str) -> None:
        with self._alive_changed:
            self._tokens[key] = owner
            self._alive_changed.notify_all()

    def tokens(self, expr: str) -> set[str]:
        with self._lock:
            return {k for k in self._tokens if key_matches(expr, k)}

    def wait_tokens(self, expr: str, wanted: set[str], *, timeout_s: float,
                    stop: StopFlag | None) -> set[str]:
        """Names (last key chunk) of ``wanted`` still missing after at most ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._alive_changed:
            while True:
                seen = {k.rsplit("/", 1)[-1] for k in self._tokens if key_matches(expr, k)}
                missing = wanted - seen
                left = deadline - time.monotonic()
                if not missing or left <= 0 or (stop is not None and stop.is_set()):
                    return missing
                # Woken by every token change; the bound lets a stop request through.
                self._alive_changed.wait(min(left, 0.1))

    def drop(self, owner: int) -> None:
        """Everything a closed session declared goes away, its liveliness tokens too."""
        with self._alive_changed:
            self._subs = [s for s in self._subs if s[0] != owner]
            self._routes.clear()
            self._queryables = [q for q in self._queryables if q[0] != owner]
            self._tokens = {k: o for k, o in self._tokens.items() if o != owner}
            self._alive_changed.notify_all()


class MemoryBus(BaseBus):
    """One service's session on a :class:`MemoryRouter`."""

    def __init__(self, router: MemoryRouter, service: str, *,
                 namespace: str = T.DEFAULT_NAMESPACE) -> None:
        super().__init__(service, namespace)
        self.router = router
        self._owner = router._id()
        self._open = True

    def close(self) -> None:
        if self._open:
            self.router.drop(self._owner)
            self._open = False

    def publisher(self, topic: T.Topic, *, source: str | None = None) -> TypedPublisher:
        key = topic.publish_key(self.ns, source or self.service)
        return TypedPublisher(lambda data: self.router.put(key, data), topic, key,
                              matching=lambda: self.router.matching(key))

    def put_raw(self, key: str, data: bytes) -> None:
        """Put bytes on any key (tests: malformed or foreign payloads)."""
        self.router.put(key, data)

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None:
        self.router.subscribe(self._owner, key_expr, callback)

    def serve(self, q: T.Queryable, supplier: Callable[[], msgspec.Struct | None]) -> None:
        self.router.serve(self._owner, q.key(self.ns), supplier)

    def _replies(self, key: str, timeout_s: float) -> Iterator[bytes]:
        yield from self.router.query(key)

    def declare_alive(self) -> None:
        self.router.declare_token(self._owner, T.alive_key(self.service, self.ns))

    def alive_services(self, *, timeout_s: float = 1.0) -> set[str]:
        return {k.rsplit("/", 1)[-1] for k in self.router.tokens(T.alive_prefix(self.ns))}

    def wait_alive(self, services: Iterable[str], *, timeout_s: float,
                   stop: StopFlag | None = None) -> set[str]:
        return self.router.wait_tokens(T.alive_prefix(self.ns), set(services),
                                       timeout_s=timeout_s, stop=stop)


__all__ = ["MemoryBus", "MemoryRouter", "key_matches"]
