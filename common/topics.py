"""The topic registry: the one place where Zenoh keys are spelled.

Keys mirror the seed's ROS topics under a robot namespace (Zenoh keys take no leading slash):
``/odom`` becomes ``<ns>/odom``. Everything else asks this module for keys and types.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec

from .messages import (
    Event,
    LaserScan,
    MazeInfo,
    Odometry,
    Plan,
    RecorderAck,
    VelocityCommand,
    WallMap,
)

DEFAULT_NAMESPACE = "bot"


@dataclass(frozen=True)
class Topic:
    """A published topic: its name, key suffix under the namespace and message type. Who
    publishes and who subscribes is the pipeline's to say (common.pipeline)."""

    name: str
    suffix: str
    type: type[msgspec.Struct]
    ros_topic: str
    #: One key per publishing service, ``<ns>/<suffix>/<service>``: the router's access
    #: control lets each service put on its own key only, so the key names the sender.
    per_source: bool = False
    #: Payloads over this many bytes are dropped before decoding.
    max_bytes: int = 4096
    #: Quality of service (docs/performance.md): Zenoh's priority by
    #: name ("interactive_high", "data_high", "data"), whether a sample is sent at once
    #: rather than batched (``express``: every lockstep hop is on the tick's path), and
    #: whether it may be dropped under congestion in realtime (lockstep never drops).
    priority: str = "data"
    express: bool = True
    droppable: bool = False

    @property
    def encoding(self) -> str:
        """The payload's declared encoding: JSON of the topic's message type, so a generic
        Zenoh subscriber can tell what it is."""
        return f"application/json;mazebot.{self.type.__name__}"

    def key(self, namespace: str = DEFAULT_NAMESPACE) -> str:
        """The key expression to subscribe to (every source's key, for a per-source topic)."""
        base = f"{namespace}/{self.suffix}"
        return f"{base}/*" if self.per_source else base

    def publish_key(self, namespace: str, source: str) -> str:
        """The key ``source`` publishes this topic on."""
        base = f"{namespace}/{self.suffix}"
        return f"{base}/{source}" if self.per_source else base

    def owns(self, suffix: str) -> bool:
        """Whether a key suffix (the key without ``<ns>/``) belongs to this topic. A
        per-source topic also owns its bare suffix, as recordings of earlier versions
        have it."""
        if suffix == self.suffix:
            return True
        head, sep, source = suffix.rpartition("/")
        return self.per_source and bool(sep) and head == self.suffix and "/" not in source

    def source_of(self, key: str) -> str | None:
        """The publishing service named by a per-source key, else None."""
        if not self.per_source:
            return None
        head, sep, source = key.rpartition("/")
        if not sep or not head.endswith("/" + self.suffix) or not source.isidentifier():
            return None  # a bare key of an earlier version, or a key expression
        return source


ODOM = Topic("odom", "odom", Odometry, "/odom", priority="data_high")
SCAN = Topic("scan", "scan", LaserScan, "/scan", max_bytes=128 * 1024, droppable=True)
OBSTACLES = Topic("obstacles", "obstacles", WallMap, "/obstacles", max_bytes=8 * 1024 * 1024,
                  priority="data_high")
PLANNER = Topic("planner", "planner", Plan, "/planner", max_bytes=1024 * 1024,
                priority="data_high")
CMD_VEL = Topic("cmd_vel", "cmd_vel", VelocityCommand, "/cmd_vel", priority="interactive_high")
EVENTS = Topic("events", "events", Event, "", per_source=True, max_bytes=16 * 1024,
               priority="interactive_high")
#: The recorder's acknowledgement of each tick: in lockstep the simulator steps only once
#: the recorder has the tick, so a recorder that dies stops the clock instead of losing it.
RECORDER_ACK = Topic("recorder_ack", "recorder/ack", RecorderAck, "",
                     priority="interactive_high")

#: Who may end a run with an event of each kind (the owner's key is the only one believed).
EVENT_OWNERS: dict[str, str] = {"goal_reached": "planner", "no_path": "planner",
                                "collision": "sim"}

#: Every published topic, in pipeline order.
TOPICS: tuple[Topic, ...] = (ODOM, SCAN, OBSTACLES, PLANNER, CMD_VEL, EVENTS, RECORDER_ACK)
BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}


@dataclass(frozen=True)
class Queryable:
    """A latched state answered on request (Zenoh queryable)."""

    name: str
    suffix: str
    type: type[msgspec.Struct]
    server: str

    def key(self, namespace: str = DEFAULT_NAMESPACE) -> str:
        return f"{namespace}/{self.suffix}"


#: The true maze, answered by the simulator.
MAZE = Queryable("maze", "state/maze", MazeInfo, "sim")
#: The current wall map, answered by range_detect (a restarted planner picks up from it).
MAP = Queryable("map", "state/map", WallMap, "range_detect")
QUERYABLES: tuple[Queryable, ...] = (MAZE, MAP)


def topic(name: str) -> Topic:
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown topic {name!r}; known: {', '.join(BY_NAME)}") from None


def all_topics_key(namespace: str = DEFAULT_NAMESPACE) -> str:
    """Key expression matching every published topic of a robot."""
    return f"{namespace}/**"


def alive_key(service: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """Liveliness token key of a running service."""
    return f"{namespace}/alive/{service}"


def alive_prefix(namespace: str = DEFAULT_NAMESPACE) -> str:
    return f"{namespace}/alive/**"


def topic_for_key(key: str, namespace: str = DEFAULT_NAMESPACE) -> Topic | None:
    """The registered topic a key belongs to, or None."""
    prefix = f"{namespace}/"
    if not key.startswith(prefix):
        return None
    suffix = key[len(prefix):]
    for t in TOPICS:
        if t.owns(suffix):
            return t
    return None
