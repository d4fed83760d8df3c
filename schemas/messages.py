"""ROS 2 message definitions of the rig's custom types, and the typestore that knows them.

The `.msg` texts live in `schemas/msg/<package>/msg/<Type>.msg`. `rig_typestore()` returns the ROS 2 Jazzy
standard types plus these. Definitions embedded in a bag take precedence over ours: `compare_definitions`
reports every field that differs so that a reader can say so (see `pipeline.bags`); `same_definitions` tells
whether a type and everything nested in it is defined as ours.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore

MSG_DIR = Path(__file__).resolve().parent / "msg"

BASE_STORE = Stores.ROS2_JAZZY  # the real rig records with ROS 2 Jazzy


def custom_msg_texts() -> dict[str, str]:
    """Map of ROS type name (`pkg/msg/Type`) to its `.msg` text, for every custom type in `schemas/msg`."""
    texts = {}
    for path in sorted(MSG_DIR.glob("*/msg/*.msg")):
        texts[f"{path.parent.parent.name}/msg/{path.stem}"] = path.read_text()
    return texts


CUSTOM_TYPES: tuple[str, ...] = tuple(custom_msg_texts())


@cache
def _custom_fielddefs() -> dict:
    fielddefs: dict = {}
    for name, text in custom_msg_texts().items():
        fielddefs.update(get_types_from_msg(text, name))
    return fielddefs


def rig_typestore() -> Typestore:
    """A fresh typestore: ROS 2 Jazzy standard types plus the rig's custom types."""
    store = get_typestore(BASE_STORE)
    store.register(_custom_fielddefs())
    return store


def _fields(fielddefs: dict, msgtype: str) -> list[tuple[str, str]]:
    """Flatten a type's fields to (name, type description) pairs, comparable across typestores."""
    _consts, fields = fielddefs[msgtype][:2]
    return [(fname, repr(fdesc)) for fname, fdesc in fields]


def compare_definitions(msgtype: str, theirs: dict) -> list[str]:
    """Differences between a bag's definition of `msgtype` and ours.

    Args:
        msgtype: ROS type name, e.g. ``event_camera_msgs/msg/EventPacket``.
        theirs: the bag's definitions as a typestore's fielddefs (rosbags' `AnyReader.typestore.fielddefs`, or
            `get_types_from_msg` of the definition text stored in the bag).

    Returns:
        One line per difference (empty when the definitions agree, or when `msgtype` is not one of ours).
    """
    ours = _custom_fielddefs()
    if msgtype not in ours or msgtype not in theirs:
        return []
    a, b = _fields(ours, msgtype), _fields(theirs, msgtype)
    if a == b:
        return []
    names_a, names_b = [f for f, _ in a], [f for f, _ in b]
    diffs = [f"field {f!r} missing from the bag's definition" for f in names_a if f not in names_b]
    diffs += [f"bag adds field {f!r}" for f in names_b if f not in names_a]
    da, db = dict(a), dict(b)
    diffs += [f"field {f!r}: ours {da[f]} vs bag {db[f]}" for f in names_a if f in db and da[f] != db[f]]
    if not diffs:
        diffs.append(f"field order differs: ours {names_a} vs bag {names_b}")
    return diffs


def same_definitions(msgtype: str, theirs: dict, ours: dict) -> bool:
    """Whether `theirs` (a bag's definitions, as fielddefs) gives `msgtype` and every type nested in it the fields
    `ours` (a typestore's fielddefs) gives them."""
    todo, seen = [msgtype], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if name not in theirs or name not in ours or _fields(theirs, name) != _fields(ours, name):
            return False
        for _field, (node, detail) in ours[name][1]:
            while node in (Nodetype.ARRAY, Nodetype.SEQUENCE):  # an array of messages: its element type
                node, detail = detail[0]
            if node == Nodetype.NAME:
                todo.append(detail)
    return True
