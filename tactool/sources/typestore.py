"""rosbags typestores that can decode what a log carries, and what it does not.

Humble .db3 bags and some MCAP files carry no message definitions; for those, types come from rosbags'
bundled stores (Noetic for ROS1, Humble for ROS2) plus the franka_msgs definitions tactool ships.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import cache
from typing import Any, Literal

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from tactool.decode.msgdefs import custom_types
from tactool.decode.registry import normalize_msgtype

Ros = Literal["ros1", "ros2"]


@cache
def fallback_defs(ros: Ros) -> dict[str, Any]:
    store = get_typestore(Stores.ROS1_NOETIC if ros == "ros1" else Stores.ROS2_HUMBLE)
    defs: dict[str, Any] = dict(store.fielddefs)
    defs.update(custom_types(ros))
    return defs


def _names_in(desc: Any) -> Iterable[str]:
    node, spec = desc
    if node == Nodetype.NAME:
        yield spec
    elif node in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        yield from _names_in(spec[0])


def _closure(name: str, defs: dict[str, Any], have: dict[str, Any]) -> dict[str, Any] | None:
    """The types that `name` needs (itself included) that `have` lacks, taken from `defs`; None when some
    are in neither."""
    out: dict[str, Any] = {}
    seen: set[str] = set()
    todo = [name]
    while todo:
        cur = todo.pop()
        if cur in seen:
            continue
        seen.add(cur)
        if cur in have:
            fields = have[cur][1]
        elif cur in defs:
            out[cur] = defs[cur]
            fields = defs[cur][1]
        else:
            return None
        for _, desc in fields:
            todo.extend(_names_in(desc))
    return out


def ensure_types(store: Typestore, msgtypes: Iterable[str], ros: Ros) -> dict[str, str]:
    """Register in `store` the given types (normalised names) that it lacks. Returns {msgtype: why} for the
    ones that cannot be provided; reading those topics fails later with that reason."""
    missing: dict[str, str] = {}
    for raw in sorted(set(msgtypes)):
        name = normalize_msgtype(raw)
        add = _closure(name, fallback_defs(ros), store.fielddefs)
        if add is None:
            missing[raw] = f"the log carries no (complete) definition of {raw} and tactool knows none"
            continue
        if not add:
            continue
        try:
            store.register(add)
        except TypesysError as err:
            missing[raw] = f"cannot register a definition of {raw}: {err}"
    return missing


def store_from_schema(name: str, encoding: str, text: str) -> Typestore:
    """A typestore for one MCAP schema (ros1msg / ros2msg / ros2idl), completed from the bundled types."""
    ros: Ros = "ros1" if encoding == "ros1msg" else "ros2"
    store = get_typestore(Stores.EMPTY)
    typs: dict[str, Any]
    if encoding == "ros2idl":
        typs = {}
        sep = "=" * 80 + "\n"
        for part in text.split(sep) if text.startswith(sep) else [text]:
            body = part.split("\n", 1)[1] if part.startswith("IDL: ") else part
            if body.strip():
                typs.update(get_types_from_idl(body))
    else:
        typs = dict(get_types_from_msg(text, normalize_msgtype(name))) if text.strip() else {}
    if typs:
        store.register(typs)
    missing = ensure_types(store, [name], ros)
    if missing:
        raise TypesysError(missing[name])
    return store
