"""ROS 2 messages on the DDS wire without ROS 2: Cyclone DDS types made from rosbags' field definitions (so no
message is written twice), named as rmw names them (``geometry_msgs::msg::dds_::Twist_``), with ROS 2's topic
names on the wire (``rt/<name>``). A message crosses as the CDR bytes rosbags makes: ``to_dds`` turns them into
the Cyclone sample, ``from_dds`` back (the two serialisations are the same bytes; tests/services/ros2)."""
from __future__ import annotations

import dataclasses
import functools
import types as pytypes

from services.ros2.types import typestore

BASE_TYPES = {"byte": "uint8", "char": "uint8", "int8": "int8", "uint8": "uint8", "int16": "int16",
              "uint16": "uint16", "int32": "int32", "uint32": "uint32", "int64": "int64", "uint64": "uint64",
              "float32": "float32", "float64": "float64"}
"""ROS 2 primitive -> cyclonedds.idl.types name (strings are Python str)."""


def dds_typename(msgtype: str) -> str:
    """rmw's DDS type name of a ROS 2 message type: pkg/msg/Name -> pkg::msg::dds_::Name_."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def wire_topic(topic: str) -> str:
    """ROS 2's DDS topic name of a topic: /cmd_vel -> rt/cmd_vel."""
    return "rt/" + topic.lstrip("/")


def dds_type(msgtype: str, distro: str = "jazzy"):
    """The Cyclone IdlStruct of a ROS 2 message type (one class per type and distro; nested types made on the
    way)."""
    return _dds_type(msgtype, distro)


@functools.cache
def _dds_type(msgtype: str, distro: str):
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl import types as t

    _consts, fields = typestore(distro).fielddefs[msgtype]

    def annotation(desc):
        kind, detail = desc
        if kind.name == "BASE":
            name, bound = detail
            if name == "string":
                return t.bounded_str[bound] if bound else str
            if name == "bool":
                return bool
            return getattr(t, BASE_TYPES[name])
        if kind.name == "NAME":
            return _dds_type(detail, distro)
        sub, size = detail
        if kind.name == "ARRAY":
            return t.array[annotation(sub), size]
        return t.sequence[annotation(sub), size] if size else t.sequence[annotation(sub)]

    ann = {name: annotation(desc) for name, desc in fields} or {"structure_needs_at_least_one_member": t.uint8}
    name = msgtype.replace("/", "_")
    return dataclasses.dataclass(pytypes.new_class(name, (IdlStruct,), {"typename": dds_typename(msgtype)},
                                                   lambda ns: ns.update({"__annotations__": ann, "__module__": __name__})))


def to_dds(ros, distro: str = "jazzy"):
    """The Cyclone sample of a rosbags message (through its CDR bytes)."""
    store = typestore(distro)
    return dds_type(ros.__msgtype__, distro).deserialize(bytes(store.serialize_cdr(ros, ros.__msgtype__)))


def from_dds(sample, msgtype: str, distro: str = "jazzy"):
    """The rosbags message of a Cyclone sample (through its CDR bytes)."""
    return typestore(distro).deserialize_cdr(sample.serialize(), msgtype)


def write_cdr(writer, cdr: bytes) -> None:
    """Writes rosbags' CDR bytes of a message as the sample of ``writer`` (a Cyclone DataWriter of its type):
    the bytes DataWriter.write would make from the sample (its own serialisation, padded to 4 bytes), without
    building the sample first. Types with XCDR2 (none of ROS 2's) go through the sample."""
    from cyclonedds._clayer import ddspy_write

    if writer._use_version_2:
        writer.write(writer.data_type.deserialize(cdr))
        return
    ret = ddspy_write(writer._ref, cdr.ljust((len(cdr) + 3) & ~3, b"\0"))
    if ret < 0:
        from cyclonedds.core import DDSException

        raise DDSException(ret, f"while writing a sample in {writer!r}")
