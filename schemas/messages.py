"""ROS 2 message definitions of the rig's custom types, and the typestore that knows them.

The `.msg` texts live in `schemas/msg/<package>/msg/<Type>.msg`. `rig_typestore()` returns the ROS 2 Jazzy
standard types plus these. Definitions embedded in a bag take precedence over ours: `compare_definitions`
reports every field that differs so that a reader can say so (see `pipeline.bags`).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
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


def compare_definitions(msgtype: str, embedded_msgdef: str) -> list[str]:
    """Differences between the definition of `msgtype` embedded in a bag and ours.

    Args:
        msgtype: ROS type name, e.g. ``event_camera_msgs/msg/EventPacket``.
        embedded_msgdef: the concatenated msg definition text stored in the bag.

    Returns:
        One line per difference (empty when the definitions agree, or when `msgtype` is not one of ours).
    """
    ours = _custom_fielddefs()
    if msgtype not in ours:
        return []
    theirs = get_types_from_msg(embedded_msgdef, msgtype)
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
