"""Foxglove's own schemas as the reference, and the checks against them.

The Foxglove channels are built and encoded by ``foxglove-sdk`` (protobuf, with the SDK's
schemas). The reference here is the other official publication of the same schemas, the
PyPI package ``foxglove-schemas-protobuf``. This module holds the check of one Foxglove
message (:func:`check_message`, used by ``tests/test_foxglove_channels.py`` and
``tests/test_view.py`` on everything the converter, the recorder and the live view produce):

- the bytes parse into the official message class;
- nothing in them is unknown to the official schema, at any depth, and they are exactly what
  the official message serialises back to (so no field has another wire type or number);
- enum values are ones Foxglove defines.

Here: every schema the SDK hands us (a ``FileDescriptorSet``) describes, message for
message and field for field, the official descriptors; and the check catches what it is
there for.
"""

from __future__ import annotations

import importlib
from typing import Any

import pytest
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import Descriptor
from google.protobuf.message import DecodeError, Message

from mazebot.services.recorder.foxglove import CHANNELS, channel_schema


def official(schema_name: str) -> type[Message]:
    """The foxglove_schemas_protobuf message class for a schema name (``foxglove.Log``)."""
    pkg, name = schema_name.split(".")
    assert pkg == "foxglove", schema_name
    cls: type[Message] = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"),
                                 name)
    assert cls.DESCRIPTOR.full_name == schema_name
    return cls


def _unknown(msg: Message, path: str = "$") -> list[str]:
    """Fields the official schema does not know, anywhere in ``msg``."""
    from google.protobuf.unknown_fields import UnknownFieldSet

    out = [f"{path}: unknown field number {f.field_number}" for f in UnknownFieldSet(msg)]
    for fd, value in msg.ListFields():
        if fd.message_type is None:
            continue
        items = list(value) if fd.is_repeated else [value]
        for i, v in enumerate(items):
            out += _unknown(v, f"{path}.{fd.name}[{i}]")
    return out


def _bad_enums(msg: Message, path: str = "$") -> list[str]:
    out: list[str] = []
    for fd, value in msg.ListFields():
        items = list(value) if fd.is_repeated else [value]
        for i, v in enumerate(items):
            if fd.enum_type is not None and v not in fd.enum_type.values_by_number:
                out.append(f"{path}.{fd.name}[{i}]: {v} is not a {fd.enum_type.full_name}")
            elif fd.message_type is not None:
                out += _bad_enums(v, f"{path}.{fd.name}[{i}]")
    return out


def check_message(schema_name: str, data: bytes) -> Message:
    """One Foxglove protobuf message checked against the official schema (see the module
    docstring); returns the parsed official message."""
    cls = official(schema_name)
    pb = cls.FromString(data)
    assert _unknown(pb) == []
    assert _bad_enums(pb) == []
    assert pb.SerializeToString() == data, f"{schema_name}: does not round-trip"
    return pb


# ----- the SDK's schemas against the official descriptors ------------------------------------
def _message_shape(d: descriptor_pb2.DescriptorProto, prefix: str) -> dict[str, Any]:
    return {
        "name": f"{prefix}.{d.name}",
        "fields": [(f.name, f.number, f.label, f.type, f.type_name) for f in d.field],
        "enums": {e.name: [(v.name, v.number) for v in e.value] for e in d.enum_type},
        "nested": [_message_shape(n, f"{prefix}.{d.name}") for n in d.nested_type],
    }


def _file_shapes(files: list[descriptor_pb2.FileDescriptorProto]) -> dict[str, Any]:
    return {f"{f.package}.{m.name}": _message_shape(m, f.package)
            for f in files for m in f.message_type}


def _official_files(desc: Descriptor) -> list[descriptor_pb2.FileDescriptorProto]:
    seen: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def visit(fd: Any) -> None:
        if fd.name in seen:
            return
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        seen[fd.name] = proto
        for dep in fd.dependencies:
            visit(dep)

    visit(desc.file)
    return list(seen.values())


PROTOBUF_CHANNELS = sorted(c for c in CHANNELS if channel_schema(c).encoding == "protobuf")


@pytest.mark.parametrize("channel", PROTOBUF_CHANNELS)
def test_the_sdk_schema_of_each_channel_is_the_official_one(channel: str) -> None:
    s = channel_schema(channel)
    assert (s.encoding, s.message_encoding) == ("protobuf", "protobuf")
    fds = descriptor_pb2.FileDescriptorSet.FromString(s.data)
    ours = _file_shapes(list(fds.file))
    theirs = _file_shapes(_official_files(official(s.name).DESCRIPTOR))
    assert s.name in ours
    assert ours == theirs


def test_the_check_catches_unknown_fields_wrong_types_and_bad_enums() -> None:
    from foxglove import messages as fm

    good = fm.Log(timestamp=fm.Timestamp(1, 2), level=fm.LogLevel.Info, message="hi",
                  name="sim", file="", line=3).encode()
    pb = check_message("foxglove.Log", good)
    assert (pb.message, pb.line, pb.timestamp.ToNanoseconds()) == ("hi", 3, 1_000_000_002)
    with pytest.raises(AssertionError, match="unknown field number 15"):
        check_message("foxglove.Log", good + bytes([15 << 3 | 0, 1]))  # field 15, varint 1
    # Field 6 (line, fixed32) sent as a varint: parsed as unknown.
    with pytest.raises(AssertionError, match="unknown field number 6"):
        check_message("foxglove.Log", fm.Log(message="x").encode() + bytes([6 << 3 | 0, 5]))
    with pytest.raises(AssertionError, match="is not a foxglove.Log.Level"):
        check_message("foxglove.Log", bytes([2 << 3 | 0, 9]))  # level 9
    with pytest.raises(DecodeError):
        check_message("foxglove.Log", b"\x0a\xff")
