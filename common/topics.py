"""The topic registry: the one place where Zenoh keys are spelled.

Keys mirror the seed's ROS topics under a robot namespace (Zenoh keys take no leading slash):
``/odom`` becomes ``<ns>/odom``. Everything else asks this module for keys and types.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec

from .messages import Event, LaserScan, MazeInfo, Odometry, Plan, VelocityCommand, WallMap

DEFAULT_NAMESPACE = "bot"


@dataclass(frozen=True)
class Topic:
    """A published topic: its name, key suffix under the namespace and message type."""

    name: str
    suffix: str
    type: type[msgspec.Struct]
    ros_topic: str
    publisher: str
    subscribers: tuple[str, ...]

    def key(self, namespace: str = DEFAULT_NAMESPACE) -> str:
        return f"{namespace}/{self.suffix}"


ODOM = Topic("odom", "odom", Odometry, "/odom", "sim", ("range_detect", "planner", "controller"))
SCAN = Topic("scan", "scan", LaserScan, "/scan", "sim", ("range_detect",))
OBSTACLES = Topic("obstacles", "obstacles", WallMap, "/obstacles", "range_detect", ("planner",))
PLANNER = Topic("planner", "planner", Plan, "/planner", "planner", ("controller", "range_detect"))
CMD_VEL = Topic("cmd_vel", "cmd_vel", VelocityCommand, "/cmd_vel", "controller", ("sim",))
EVENTS = Topic("events", "events", Event, "", "sim, planner, controller", ("recorder",))

#: Every published topic, in pipeline order.
TOPICS: tuple[Topic, ...] = (ODOM, SCAN, OBSTACLES, PLANNER, CMD_VEL, EVENTS)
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
    return f"{namespace}/*"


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
        if t.suffix == suffix:
            return t
    return None
