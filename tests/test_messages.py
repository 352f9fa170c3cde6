"""Every message survives encode/decode; malformed payloads are rejected; schemas are valid."""

from __future__ import annotations

import json

import jsonschema
import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mazebot.common import topics as T
from mazebot.common.maze import Maze
from mazebot.common.messages import (
    MESSAGE_TYPES,
    Event,
    LaserScan,
    MazeInfo,
    Odometry,
    Plan,
    VelocityCommand,
    WallMap,
    decode,
    encode,
    json_schema,
)

finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)
stamps = st.integers(min_value=0, max_value=2**62)


def samples() -> list[msgspec.Struct]:
    m = Maze.empty(3, 2)
    return [
        Odometry(stamp_ns=1, x_m=0.5, y_m=0.5, yaw_rad=0.1, v_mps=0.2, w_radps=-0.3),
        LaserScan(stamp_ns=2, angle_min_rad=0.0, angle_increment_rad=0.0174, range_min_m=0.12,
                  range_max_m=3.5, ranges_m=[0.5, 4.5, 1.0]),
        m.to_wallmap(stamp_ns=3, version=1),
        m.to_info(stamp_ns=0),
        Plan(stamp_ns=4, status="exploring", path=[(0, 0), (1, 0)], next_x_m=1.5,
             next_y_m=0.5, planner="seed"),
        VelocityCommand(stamp_ns=5, linear_mps=0.1, angular_radps=-0.2),
        Event(stamp_ns=6, kind="goal_reached", source="planner", message="goal (4, 4)"),
    ]


@pytest.mark.parametrize("msg", samples(), ids=lambda m: type(m).__name__)
def test_round_trip_and_schema(msg: msgspec.Struct) -> None:
    data = encode(msg)
    assert decode(data, type(msg)) == msg
    schema = json_schema(type(msg))
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(json.loads(data), schema)
    assert "stamp_ns" in schema["properties"]


def test_every_type_has_a_stamp_and_every_topic_a_type() -> None:
    for typ in MESSAGE_TYPES:
        assert "stamp_ns" in typ.__struct_fields__, typ
    assert {t.type for t in T.TOPICS} <= set(MESSAGE_TYPES)
    keys = [t.key("bot") for t in T.TOPICS]
    assert len(set(keys)) == len(keys)
    assert T.ODOM.key("bot") == "bot/odom" and T.CMD_VEL.key("r1") == "r1/cmd_vel"
    assert all(T.topic_for_key(t.key("ns"), "ns") is t for t in T.TOPICS)


@given(stamp=stamps, x=finite, y=finite, yaw=finite, v=finite, w=finite)
def test_odometry_round_trip(stamp: int, x: float, y: float, yaw: float, v: float,
                             w: float) -> None:
    msg = Odometry(stamp_ns=stamp, x_m=x, y_m=y, yaw_rad=yaw, v_mps=v, w_radps=w)
    assert decode(encode(msg), Odometry) == msg


@given(ranges=st.lists(st.floats(min_value=0, max_value=10, allow_nan=False), max_size=400))
def test_scan_round_trip(ranges: list[float]) -> None:
    msg = LaserScan(stamp_ns=0, angle_min_rad=0.0, angle_increment_rad=0.01, range_min_m=0.12,
                    range_max_m=3.5, ranges_m=ranges)
    assert decode(encode(msg), LaserScan) == msg


@pytest.mark.parametrize("typ,payload", [
    (Odometry, b'{"stamp_ns": 1, "x_m": null, "y_m": 0, "yaw_rad": 0}'),
    (Odometry, b'{"stamp_ns": -1, "x_m": 0, "y_m": 0, "yaw_rad": 0}'),
    (LaserScan, b'{"stamp_ns": 1, "angle_min_rad": 0, "angle_increment_rad": 0.1,'
                b' "range_min_m": 0.1, "range_max_m": 3.5, "ranges_m": [1.0, -2.0]}'),
    (WallMap, b'{"stamp_ns": 1, "width": 2, "height": 1, "cell_size_m": 1, "version": 0,'
              b' "h_walls": [0, 0], "v_walls": [1, 0, 1]}'),
    (WallMap, b'{"stamp_ns": 1, "width": 1, "height": 1, "cell_size_m": 1, "version": 0,'
              b' "h_walls": [2, 0], "v_walls": [1, 1]}'),
    (Plan, b'{"stamp_ns": 1, "status": "lost", "path": [], "next_x_m": 0, "next_y_m": 0,'
           b' "planner": "x"}'),
    (VelocityCommand, b'{"stamp_ns": 1, "linear_mps": NaN, "angular_radps": 0}'),
    (VelocityCommand, b"not json"),
    (MazeInfo, b"{}"),
])
def test_malformed_payloads_are_rejected(typ: type, payload: bytes) -> None:
    with pytest.raises((msgspec.ValidationError, msgspec.DecodeError)):
        decode(payload, typ)


def test_nan_is_never_encoded_as_a_number() -> None:
    with pytest.raises(ValueError, match="finite"):
        Odometry(stamp_ns=0, x_m=float("nan"), y_m=0.0, yaw_rad=0.0)
