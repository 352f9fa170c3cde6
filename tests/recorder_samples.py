"""A short synthetic lockstep run (every topic) shared by the recorder, bag info and replay
tests: messages as the real services would publish them, in pipeline order per tick."""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterator
from typing import Any

import jsonschema
import msgspec

from mazebot.common import topics as T
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import Event, LaserScan, Odometry, Plan, VelocityCommand

TICK_NS = 100_000_000


def seed_maze() -> Maze:
    return load_maze(None)


def lockstep_run(ticks: int, *, maze: Maze | None = None, scan_every: int = 2
                 ) -> Iterator[tuple[T.Topic, msgspec.Struct]]:
    """(topic, message) in the order a lockstep run publishes them: scan (on scan ticks),
    odom, obstacles, planner, cmd_vel; an event every 10 ticks."""
    maze = maze or seed_maze()
    known = maze.unknown_copy()
    for k in range(ticks):
        s = k * TICK_NS
        y = 0.5 + 0.01 * k
        if k % scan_every == 0:
            yield T.SCAN, LaserScan(stamp_ns=s, angle_min_rad=-math.pi,
                                    angle_increment_rad=2 * math.pi / 36, range_min_m=0.12,
                                    range_max_m=3.5, ranges_m=[1.0 + 0.01 * i for i in range(36)])
        yield T.ODOM, Odometry(stamp_ns=s, x_m=0.5, y_m=y, yaw_rad=math.pi / 2, v_mps=0.1)
        if k % 5 == 0:  # sense a cell's walls now and then: the map version changes
            cell = (0, min(k // 5, maze.height - 1))
            for d in "ENWS":
                known.set_wall(cell, d, maze.wall(cell, d))
        yield T.OBSTACLES, known.to_wallmap(stamp_ns=s, version=k // 5, sensing="cell")
        yield T.PLANNER, Plan(stamp_ns=s, status="exploring", path=[(0, 0), (0, 1)],
                              next_x_m=0.5, next_y_m=1.5, planner="astar",
                              replans=k // 5)
        yield T.CMD_VEL, VelocityCommand(stamp_ns=s, linear_mps=0.1, angular_radps=0.01 * k,
                                         distance_error_m=1.0 - y, heading_error_rad=0.0)
        if k % 10 == 0:
            yield T.EVENTS, Event(stamp_ns=s, kind="info", source="test", message=f"tick {k}")


@functools.lru_cache(maxsize=64)
def _validator(schema_data: bytes) -> jsonschema.Draft202012Validator:
    schema = json.loads(schema_data)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def validate(schema_data: bytes, payload: bytes) -> None:
    """The payload is valid JSON against the channel's JSON Schema (raises otherwise)."""
    _validator(bytes(schema_data)).validate(json.loads(payload))


def assert_all_fields_present(value: Any, schema: dict[str, Any], path: str = "$") -> None:
    """Every property of every object schema is present in the value (recursively)."""
    if schema.get("type") == "object":
        assert isinstance(value, dict), path
        for name, sub in schema.get("properties", {}).items():
            assert name in value, f"{path}.{name} missing"
            assert_all_fields_present(value[name], sub, f"{path}.{name}")
    elif schema.get("type") == "array":
        for i, item in enumerate(value):
            assert_all_fields_present(item, schema["items"], f"{path}[{i}]")
    elif isinstance(value, float):
        assert math.isfinite(value), f"{path} is {value}"


def write_chunked_and_cut(writer: Any, records: Iterator[tuple[str, bytes]], full: Any,
                          part: Any, *, every: int, keep: float) -> Any:
    """Write ``records`` (key, bytes) with ``writer`` (a BagWriter), closing a chunk every
    ``every`` messages as the recorder does each flush interval, then copy the first ``keep``
    of the file's bytes to ``part``: a recording whose recorder was killed mid-run (no
    summary, no footer). Returns ``part``."""
    for i, (key, data) in enumerate(records):
        writer.record(key, data)
        if i % every == every - 1:
            writer.flush()
    writer.flush()
    data = full.read_bytes()
    part.write_bytes(data[:int(len(data) * keep)])
    return part


def record_key(topic: T.Topic, ns: str = "bot") -> str:
    """The key a sample is recorded on, as the live bus has it: events on the key of their
    sender ("test")."""
    return topic.publish_key(ns, "test")
