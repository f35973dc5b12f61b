"""ROS 2 messages on the wire, without ROS: the standard definitions (from ``rosbags``' type
store) as Cyclone DDS types that carry ROS 2's names and encode to the same CDR bytes.

ROS 2 spells a topic ``/cmd_vel`` as the DDS topic ``rt/cmd_vel`` (:func:`dds_topic`) and a type
``geometry_msgs/msg/Twist`` as ``geometry_msgs::msg::dds_::Twist_`` (:func:`dds_type_name`);
since Iron its nodes read the type hash (``RIHS01_…``, :func:`type_hash`) from the endpoint's
USER_DATA. :func:`idl_type` builds the ``cyclonedds`` ``IdlStruct`` of a message type from its
ROS 2 definition, so nothing is written out by hand; :func:`to_idl` and :func:`from_idl` move a
message between ``rosbags``' dataclasses (numpy arrays for the primitive arrays) and those
structs. The CDR both produce is the same, byte for byte (tested against ``rosbags``'
serializer).

Examples:
    >>> dds_topic("/cmd_vel"), dds_type_name("geometry_msgs/msg/Twist")
    ('rt/cmd_vel', 'geometry_msgs::msg::dds_::Twist_')
    >>> Twist, Vector3 = message("geometry_msgs/msg/Twist"), message("geometry_msgs/msg/Vector3")
    >>> msg = Twist(linear=Vector3(x=0.5, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.2))
    >>> wire = to_idl(msg, "geometry_msgs/msg/Twist")
    >>> type(wire).__name__, wire.serialize() == serialize(msg, "geometry_msgs/msg/Twist")
    ('Twist_', True)
    >>> from_idl(wire, "geometry_msgs/msg/Twist") == msg
    True
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

__all__ = ["dds_topic", "dds_type_name", "from_idl", "idl_type", "message", "serialize",
           "to_idl", "type_hash", "typestore"]

_BASE = {"float32": "float32", "float64": "float64", "int8": "int8", "uint8": "uint8",
         "int16": "int16", "uint16": "uint16", "int32": "int32", "uint32": "uint32",
         "int64": "int64", "uint64": "uint64", "byte": "uint8", "char": "uint8"}
_NUMPY = {"float32": np.float32, "float64": np.float64, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
          "int64": np.int64, "uint64": np.uint64, "byte": np.uint8, "char": np.uint8,
          "bool": np.bool_}
_NAME, _BASETYPE, _ARRAY, _SEQUENCE = 2, 1, 3, 4  # rosbags' Nodetype values


@cache
def typestore():
    """The ROS 2 message definitions (``rosbags``, ROS 2 Jazzy's store)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:  # the extra is in dev; a user may lack it
        raise ImportError("CogRun's ROS 2 bridge needs the ros2 extra: pip install "
                          "'cogrun[ros2]' (cyclonedds, rosbags)") from err
    return get_typestore(Stores.ROS2_JAZZY)


def dds_topic(name: str) -> str:
    """ROS 2's DDS name of a topic: ``/cmd_vel`` and ``cmd_vel`` are ``rt/cmd_vel``."""
    if not name or name.startswith("rt/"):
        raise ValueError(f"a ROS 2 topic name, such as '/cmd_vel', got {name!r}")
    return "rt/" + name.lstrip("/")


def dds_type_name(msgtype: str) -> str:
    """ROS 2's DDS name of a type: ``pkg/msg/Name`` is ``pkg::msg::dds_::Name_``."""
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"a ROS 2 message type, such as 'geometry_msgs/msg/Twist', got "
                         f"{msgtype!r}")
    return f"{parts[0]}::msg::dds_::{parts[2]}_"


def type_hash(msgtype: str) -> str:
    """The type hash ROS 2 (Iron and later) reads from an endpoint's USER_DATA."""
    return typestore().hash_rihs01(msgtype)


def message(msgtype: str) -> type:
    """``rosbags``' dataclass of a message type (fields as in the ROS 2 definition)."""
    return typestore().types[msgtype]


def serialize(msg: Any, msgtype: str) -> bytes:
    """``msg``'s CDR (little endian, with its encapsulation header), by ``rosbags``."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def _field_type(node: tuple) -> Any:
    from cyclonedds.idl import types as t

    kind, spec = node
    if kind == _NAME:
        return idl_type(spec)
    if kind == _BASETYPE:
        name, bound = spec
        if name == "string":
            return t.bounded_str[bound] if bound else str
        if name == "bool":
            return bool
        return getattr(t, _BASE[name])
    inner, size = spec
    if kind == _ARRAY:
        return t.array[_field_type(inner), size]
    if kind == _SEQUENCE:
        return t.sequence[_field_type(inner), size] if size else t.sequence[_field_type(inner)]
    raise ValueError(f"unknown field kind {kind!r}")  # pragma: no cover


@cache
def idl_type(msgtype: str) -> type:
    """The ``cyclonedds`` struct of ``msgtype``, named as ROS 2 names it on the wire."""
    from cyclonedds.idl import make_idl_struct

    _, fields = typestore().fielddefs[msgtype]
    return make_idl_struct(msgtype.split("/")[-1] + "_", dds_type_name(msgtype),
                           {name: _field_type(node) for name, node in fields})


def _fields(msgtype: str) -> list:
    return typestore().fielddefs[msgtype][1]


def to_idl(msg: Any, msgtype: str) -> Any:
    """``msg`` (a ``rosbags`` dataclass) as its ``cyclonedds`` struct."""
    return idl_type(msgtype)(**{name: _field(getattr(msg, name), node, to_idl, _as_list)
                                for name, node in _fields(msgtype)})


def from_idl(wire: Any, msgtype: str) -> Any:
    """A ``cyclonedds`` struct of ``msgtype`` as ``rosbags``' dataclass (numpy arrays for the
    primitive arrays and sequences, as ``rosbags`` gives them)."""
    return message(msgtype)(**{name: _field(getattr(wire, name), node, from_idl, _as_array)
                               for name, node in _fields(msgtype)})


def _as_list(values: Any, base: str) -> list:
    return np.asarray(values).tolist()


def _as_array(values: Any, base: str) -> np.ndarray:
    return np.asarray(values, dtype=_NUMPY[base])


def _field(value: Any, node: tuple, nested: Any, primitive: Any) -> Any:
    """One field's value moved by ``nested`` (a message: :func:`to_idl` or :func:`from_idl`)
    or ``primitive`` (an array or sequence of numbers); scalars and strings as they are."""
    kind, spec = node
    if kind == _NAME:
        return nested(value, spec)
    if kind == _BASETYPE:
        return value
    inner = spec[0]
    if inner[0] == _NAME:
        return [nested(v, inner[1]) for v in value]
    if inner[0] == _BASETYPE and inner[1][0] != "string":
        return primitive(value, inner[1][0])
    return list(value)
