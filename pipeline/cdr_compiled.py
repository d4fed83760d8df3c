"""Compiled CDR readers of small fixed-layout messages, built from their definitions: one struct unpack per run
of fixed-size fields.

Why our own: rosbags' generated deserialisers read field by field and build a dataclass per nested message and a
numpy array per fixed array: 6-15 us for a sensor_msgs/Imu, a VectorNav TimeGroup or a CAN frame inside a
decode pass, where these types are a third of the mini bag's messages. A message of these types is a few strings
or byte sequences between runs of fixed-size fields, so it can be read with a handful of precompiled `struct`s.

`compile_view(msgtype, fielddefs)` returns a reader `bytes -> object` whose result has the attributes of
rosbags' message (nested messages as named tuples of their fields, constants as class attributes), with these
differences: a fixed array is a
tuple, a uint8[] sequence a read-only uint8 numpy view of the message bytes (no copy).
Supported fields: bool, byte, char, (u)int8-64, float32/64, string; fixed arrays of those (not of strings);
nested messages; sequences of uint8. Another field (a sequence of another type, a wstring, a bounded string, an
array of messages) makes `compile_view` return None (rosbags reads the type).

Layout: CDR (XCDR1) little endian after the 4-byte encapsulation header; a primitive is aligned to its size
counted from the byte after that header (so a run's padding depends only on where it starts, modulo 8: each run
is compiled for the 8 starts); a string is a uint32 length (NUL included) and its bytes; a sequence a uint32
count and its elements. A message that does not fit its bytes raises ValueError naming the type and the byte.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

_BASE = 4  # alignment origin: the byte after the encapsulation header
_U32 = struct.Struct("<I")
_PRIMITIVES = {  # ROS type -> struct code (its size is its alignment)
    "bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
    "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d",
}
_BASE_NODE, _NAME_NODE, _ARRAY_NODE, _SEQUENCE_NODE = 1, 2, 3, 4  # rosbags' Nodetype values

FieldDefs = dict[str, Any]  # rosbags' Typestore.fielddefs: msgtype -> (constants, [(name, (nodetype, detail))])


@dataclass
class _Layout:
    """A message flattened in wire order: runs of primitive codes, split by variable-length fields."""

    runs: list[list[str]] = field(default_factory=lambda: [[]])  # struct codes of each fixed run
    variable: list[str] = field(default_factory=list)  # "string" / "bytes" after run i
    names: list[str] = field(default_factory=list)  # the field path of each variable field, for errors


class _UnsupportedError(Exception):
    """A field `compile_view` does not read."""


def compile_view(msgtype: str, fielddefs: FieldDefs) -> Callable[[bytes], Any] | None:
    """A reader of `msgtype` CDR messages (see the module docstring), or None when a field is not supported."""
    classes: dict[str, type] = {}
    layout = _Layout()
    try:
        expr = _flatten(msgtype, fielddefs, layout, classes, msgtype)
    except _UnsupportedError:
        return None
    runs = [_compile_run(codes) for codes in layout.runs]
    variable = list(zip(layout.variable, layout.names, strict=True))
    env: dict[str, Any] = dict(classes)
    build = eval(f"lambda v, s: {expr}", env)  # our own expression, from the typestore's definitions
    return _Reader(msgtype, runs, variable, build)


class _Reader:
    """Reads one message: each fixed run with its compiled struct, each variable field by its length."""

    def __init__(self, msgtype: str, runs: list[list[tuple[struct.Struct, int]]],
                 variable: list[tuple[str, str]], build: Callable[[tuple[Any, ...], list[Any]], Any]) -> None:
        self.msgtype = msgtype
        self.runs = runs
        self.variable = variable
        self.build = build

    def __call__(self, data: bytes) -> Any:
        n = len(data)
        pos = _BASE
        values: tuple[Any, ...] = ()
        var: list[Any] = []
        runs, variable = self.runs, self.variable
        for k, run in enumerate(runs):
            compiled, size = run[(pos - _BASE) % 8]
            if pos + size > n:
                raise ValueError(f"CDR message {self.msgtype} of {n} B ends inside its fields at byte {pos}")
            values += compiled.unpack_from(data, pos)
            pos += size
            if k < len(variable):
                kind, name = variable[k]
                pos += -(pos - _BASE) % 4
                if pos + 4 > n:
                    raise ValueError(f"CDR message {self.msgtype} of {n} B ends inside the length of {name}")
                (length,) = _U32.unpack_from(data, pos)
                pos += 4
                if pos + length > n:
                    raise ValueError(f"CDR message {self.msgtype} of {n} B: {name} of {length} B at byte {pos} "
                                     "does not fit")
                if kind == "string":
                    if length < 1 or data[pos + length - 1] != 0:
                        raise ValueError(f"CDR message {self.msgtype}: string {name} at byte {pos} lacks its NUL")
                    var.append(data[pos:pos + length - 1].decode())
                else:
                    var.append(np.frombuffer(data, dtype=np.uint8, count=length, offset=pos))
                pos += length
        return self.build(values, var)


def _compile_run(codes: list[str]) -> list[tuple[struct.Struct, int]]:
    """The run's struct (explicit padding) and byte size for each start position modulo 8."""
    out = []
    for start in range(8):
        fmt, pos = "<", start
        for code in codes:
            size = struct.calcsize("<" + code)
            pad = -pos % size
            fmt += "x" * pad + code
            pos += pad + size
        out.append((struct.Struct(fmt), pos - start))
    return out


def _flatten(msgtype: str, fielddefs: FieldDefs, layout: _Layout, classes: dict[str, type], path: str) -> str:
    """Append the fields of `msgtype` to `layout`; the Python expression that builds it from the fixed values
    `v` and the variable ones `s`."""
    if msgtype not in fielddefs:
        raise _UnsupportedError(msgtype)
    consts, fields = fielddefs[msgtype][:2]
    parts = []
    for name, (node, detail) in fields:
        where = f"{path}.{name}"
        if node == _BASE_NODE:
            parts.append(_primitive(detail, layout, where))
        elif node == _NAME_NODE:
            parts.append(_flatten(detail, fielddefs, layout, classes, where))
        elif node == _ARRAY_NODE and detail[0][0] == _BASE_NODE and detail[0][1][0] in _PRIMITIVES:
            start = _fixed_count(layout)
            layout.runs[-1].extend([_PRIMITIVES[detail[0][1][0]]] * detail[1])
            parts.append(f"v[{start}:{start + detail[1]}]")
        elif node == _SEQUENCE_NODE and detail[0] == (_BASE_NODE, ("uint8", 0)):
            parts.append(_variable("bytes", layout, where))
        else:
            raise _UnsupportedError(where)
    key = msgtype.replace("/", "__")
    if key not in classes:
        try:
            classes[key] = NamedTuple(key, [(name, Any) for name, _ in fields])  # type: ignore[misc,assignment]
        except ValueError as err:  # a field name Python does not take (a keyword)
            raise _UnsupportedError(where) from err
        for name, _type, value in consts:  # as class attributes, like rosbags' message classes
            setattr(classes[key], name, value)
    return f"{key}({', '.join(parts)})"


def _primitive(detail: tuple[str, int], layout: _Layout, where: str) -> str:
    typename, bound = detail
    if typename == "string" and bound == 0:
        return _variable("string", layout, where)
    if typename not in _PRIMITIVES:
        raise _UnsupportedError(where)
    layout.runs[-1].append(_PRIMITIVES[typename])
    return f"v[{_fixed_count(layout) - 1}]"


def _variable(kind: str, layout: _Layout, where: str) -> str:
    layout.variable.append(kind)
    layout.names.append(where)
    layout.runs.append([])
    return f"s[{len(layout.variable) - 1}]"


def _fixed_count(layout: _Layout) -> int:
    return sum(len(run) for run in layout.runs)
