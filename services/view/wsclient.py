"""A minimal Foxglove WebSocket client, as the Foxglove app talks to ``mazebot view``.

For the tests and the view benchmark (``mazebot bench view``): it needs the ``websockets``
package (the ``test`` extra). It offers the subprotocols ``foxglove.sdk.v1`` (what
foxglove-sdk 0.30 servers speak) and ``foxglove.websocket.v1``, reads the server info and the
advertised channels (JSON text frames), subscribes, and splits the binary frames: opcode 1
message data (subscription id u32, log time u64, payload), opcode 2 time (u64), little
endian.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA, OP_TIME = 1, 2


@dataclass(frozen=True)
class WsMessage:
    topic: str
    log_time_ns: int
    data: bytes


class FoxgloveClient:
    """One connection; ``channels`` holds every advertised channel by topic."""

    def __init__(self, url: str, *, open_timeout_s: float = 5.0) -> None:
        from websockets.sync.client import connect

        self._conn = connect(url, subprotocols=list(SUBPROTOCOLS),  # type: ignore[arg-type]
                             open_timeout=open_timeout_s, max_size=None, compression=None,
                             close_timeout=1.0)
        self.ws = self._conn.__enter__()
        self.subprotocol = self.ws.subprotocol
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self._subs: dict[int, str] = {}
        self._next_sub = 1
        self.server_time_ns: int | None = None

    def _control(self, text: str) -> None:
        msg = json.loads(text)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch
        elif op == "unadvertise":
            gone = set(msg["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}

    def wait_channels(self, topics: Iterable[str], *, timeout_s: float) -> None:
        """Read control frames until every topic is advertised (and the server info came)."""
        wanted = set(topics)
        deadline = time.monotonic() + timeout_s
        while not (self.server_info and wanted <= set(self.channels)):
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"not advertised within {timeout_s:g} s: "
                                   f"{sorted(wanted - set(self.channels))}")
            frame = self.ws.recv(timeout=left)
            if isinstance(frame, str):
                self._control(frame)

    @property
    def subscribed(self) -> set[str]:
        return set(self._subs.values())

    def subscribe(self, topics: Iterable[str]) -> None:
        subs = []
        for t in topics:
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = t
            subs.append({"id": sid, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, *, timeout_s: float, limit: int = 100_000,
                 duration_s: float | None = None) -> Iterator[WsMessage]:
        """Message data of the subscriptions, until ``timeout_s`` passes without a frame,
        ``limit`` messages or ``duration_s`` in all."""
        n = 0
        end = None if duration_s is None else time.monotonic() + duration_s
        while n < limit and (end is None or time.monotonic() < end):
            try:
                frame = self.ws.recv(timeout=timeout_s)
            except TimeoutError:
                return
            if isinstance(frame, str):
                self._control(frame)
                continue
            if frame[0] == OP_MESSAGE_DATA:
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                if sid in self._subs:
                    n += 1
                    yield WsMessage(self._subs[sid], log_time, bytes(frame[13:]))
            elif frame[0] == OP_TIME:
                (self.server_time_ns,) = struct.unpack_from("<Q", frame, 1)

    def close(self) -> None:
        self._conn.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
