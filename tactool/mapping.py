"""Topic -> role mapping: auto-detection of common driver layouts, or a mapping file that overrides it.

Detection looks at topic names and types only (no message is read). Image topics are grouped into streams
(`/cam/color/image_raw` and `/cam/color/image_raw/compressed` are one stream); per role, the stream whose name
says the role most clearly wins, and a tie between different streams is an error that lists them, since
guessing wrong would silently swap cameras or fingers.
"""

from __future__ import annotations

import difflib
import json
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tactool.core.roles import (
    ALL_ROLES,
    ARM_ROLES,
    IMAGE_ROLES,
    LOWDIM_ROLES,
    NAME_RE,
    STANDARD_CAMERAS,
    STANDARD_TACTILE,
    TACTILE_ROLE_PREFIX,
    camera_key,
    is_camera_key,
    is_tactile_key,
    key_name,
    key_of_role,
    role_of_key,
    tactile_key,
)
from tactool.decode import is_image_type, lowdim_kind
from tactool.errors import MappingError
from tactool.sources.base import TopicInfo

TASK_TOPICS = ("/task", "task", "/language_instruction", "/instruction")  # std_msgs/String: the task text
FILE_KEYS = ("version", "task", "roles", "cameras", "tactile", "arms", "unmapped", "candidates")
V2_ONLY = ("cameras", "tactile", "arms")

_TACTILE = ("xense", "tactile", "gelsight", "digit", "gelslim", "tacto", "9dtact")
_TAXEL = ("anyskin", "taxel", "taxels", "skin", "xela", "uskin", "reskin", "magnetic")  # non-image tactile
_THIRD = {"front", "third", "external", "agent", "agentview", "static", "scene", "top", "exo", "overhead"}
_THIRD_STRONG = {"third", "external", "agentview", "exo"}  # beat the others ("top" may be a second view)
_WRIST = {"wrist", "hand", "eye_in_hand", "gripper_cam", "gripper_camera", "handeye", "ee_cam", "inhand"}
_NOT_RGB = re.compile(r"^(depth.*|infra\d*|ir|disparity|confidence|aligned_depth.*|compresseddepth)$")
_LEAVES = {"compressed", "image", "image_raw", "image_rect", "image_rect_raw", "image_rect_color", "image_color",
           "image_mono", "image_rectified", "image_rectify", "rect", "rectified", "rectify", "raw", "img"}
_SPACEMOUSE = {"spacenav", "spacemouse", "space_mouse", "3dconnexion", "spnav"}
_DEPRIORITISED = {"desired", "command", "cmd", "target", "goal", "reference"}
_KIND_OF_ROLE = {"robot_state": "robot", "joint_states": "joint", "gripper": "joint",
                 "spacemouse_twist": "twist", "spacemouse_joy": "joy", "wrench": "wrench", "joint_target": "joint",
                 "pose_target": "pose"}
_GRIPPER = {"gripper", "finger", "fingers", "hand"}
_TARGET = {"target", "command", "cmd", "desired", "goal", "reference"}
# words that say "a camera" or "a tactile sensor" but not which one: left out of a name derived from a topic
_GENERIC = {"camera", "cam", "cameras", "color", "colour", "rgb", "image", "images", "img", "usb", "realsense",
            "d435", "d435i", "d405", "zed", "raw", "video", "view", "sensor", "sensors", "data", "stream",
            "driver", "node", "mini", *_TACTILE, *_TAXEL}


@dataclass(frozen=True)
class Mapping:
    """Which topic each stream of the dataset comes from: cameras and tactile sensors by name, the
    low-dimensional streams by role."""

    cameras: dict[str, str] = field(default_factory=dict)  # camera name -> topic
    tactile: dict[str, str] = field(default_factory=dict)  # tactile sensor name -> topic
    lowdim: dict[str, str] = field(default_factory=dict)  # role (robot_state, ...) -> topic
    arms: dict[str, dict[str, str]] = field(default_factory=dict)  # several arms: name -> {arm role -> topic}
    task: str | None = None
    origin: str = "auto"  # "auto" or the mapping file path

    @property
    def images(self) -> dict[str, str]:
        """Feature key -> topic, cameras first."""
        return {**{camera_key(n): t for n, t in self.cameras.items()},
                **{tactile_key(n): t for n, t in self.tactile.items()}}

    @property
    def roles(self) -> dict[str, str]:
        """Every stream by its role label (camera name, tactile_<name>, low-dim role) -> topic."""
        return {**{role_of_key(k): t for k, t in self.images.items()}, **self.lowdim}

    @property
    def standard(self) -> bool:
        """Expressible as a version-1 mapping (the standard rig's roles only)."""
        return (set(self.cameras) <= set(STANDARD_CAMERAS) and set(self.tactile) <= set(STANDARD_TACTILE)
                and not self.arms)

    def to_dict(self) -> dict[str, Any]:
        """The form episode records keep: version 1's `roles` for the standard rig's streams (so its
        datasets stay as they were), version 2's cameras / tactile / roles otherwise."""
        if self.standard:
            roles = {r: t for r, t in self.roles.items()}
            return {"roles": {r: roles[r] for r in ALL_ROLES if r in roles}, "task": self.task,
                    "origin": self.origin}
        arms = {"arms": {a: dict(r) for a, r in self.arms.items()}} if self.arms else {}
        return {"version": 2, "cameras": dict(self.cameras), "tactile": dict(self.tactile),
                "roles": dict(self.lowdim), **arms, "task": self.task, "origin": self.origin}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Mapping:
        """The inverse of to_dict (either version)."""
        roles = {r: t for r, t in (d.get("roles") or {}).items() if t}
        cameras = {n: t for n, t in (d.get("cameras") or {}).items() if t}
        tactile = {n: t for n, t in (d.get("tactile") or {}).items() if t}
        for r in IMAGE_ROLES:
            if r in roles:
                k = key_of_role(r)
                (tactile if is_tactile_key(k) else cameras)[key_name(k)] = roles.pop(r)
        arms = {a: {r: t for r, t in rs.items() if t} for a, rs in (d.get("arms") or {}).items()}
        return cls(cameras=_ordered(cameras, STANDARD_CAMERAS), tactile=_ordered(tactile, STANDARD_TACTILE),
                   lowdim=roles, arms=arms, task=d.get("task"), origin=str(d.get("origin", "auto")))


def _ordered(names: dict[str, str], standard: tuple[str, ...]) -> dict[str, str]:
    """The standard names first, in their order, then the others as given."""
    return {**{n: names[n] for n in standard if n in names}, **{n: t for n, t in names.items() if n not in standard}}


@dataclass
class _Cand:
    topic: str
    stream: str  # variants of one stream share it
    score: int  # how clearly the name says the role
    pref: tuple[Any, ...] = field(default=())  # among variants of one stream, lower wins


def _tokens(text: str) -> list[str]:
    return [t for t in re.split(r"[^a-z0-9]+", text.lower()) if t]


def _joined(text: str) -> str:
    return "_" + "_".join(_tokens(text)) + "_"


def _has_word(text: str, words: set[str]) -> bool:
    j = _joined(text)
    return any(f"_{w}_" in j for w in words)


def _is_tactile(text: str) -> bool:
    return any(re.fullmatch(rf"{kw}(mini|s)?\d*", tok) for tok in _tokens(text) for kw in _TACTILE)


def _stream_key(topic: str) -> tuple[str, bool, bool]:
    """(stream key, rectified?, compressed?) of an image topic."""
    parts = [p for p in topic.split("/") if p]
    low = [p.lower() for p in parts]
    rect = any("rect" in p for p in low)
    compressed = "compressed" in low
    while len(parts) > 1 and parts[-1].lower() in _LEAVES:
        parts.pop()
    return "/" + "/".join(parts), rect, compressed


def _side(text: str) -> str | None:
    toks = set(_tokens(text))
    left, right = bool(toks & {"left", "l"}), bool(toks & {"right", "r"})
    return "left" if left and not right else "right" if right and not left else None


@dataclass
class _ImageStream:
    key: str  # the stream's topic with variant leaves (image_raw, compressed, ...) stripped
    topic: str  # its best variant
    tactile: bool
    claim: str | None = None  # the role or side its name says (third_person, wrist / left, right)
    score: int = 0  # how clearly


def _image_streams(topics: list[TopicInfo], used: set[str]) -> list[_ImageStream]:
    """Every RGB image stream of the log (variants of one grouped, the best kept), but those with a topic
    in `used` (placed by a mapping file)."""
    variants: dict[str, list[tuple[tuple[Any, ...], str, bool]]] = {}
    for t in topics:
        if not is_image_type(t.msgtype) or any(_NOT_RGB.match(tok) for tok in _tokens(t.name)):
            continue
        key, rect, compressed = _stream_key(t.name)
        tactile = _is_tactile(key)
        pref = (0 if rect else 1, int(compressed)) if tactile else (int(compressed), int(rect))
        variants.setdefault(key, []).append(((*pref, len(t.name), t.name), t.name, tactile))
    out = []
    for key, vs in sorted(variants.items()):
        if any(v[1] in used for v in vs):
            continue
        _, topic, tactile = min(vs)
        s = _ImageStream(key, topic, tactile)
        last = key.rsplit("/", 1)[-1].lower()
        if tactile:
            if (side := _side(key)) is not None:
                s.claim, s.score = side, 2 + (last == f"tactile_{side}")
        elif last in STANDARD_CAMERAS:
            s.claim, s.score = last, 3
        elif _has_word(key, _WRIST):
            s.claim, s.score = "wrist", 2
        elif _has_word(key, _THIRD):
            s.claim, s.score = "third_person", 2 if _has_word(key, _THIRD_STRONG) else 1
        out.append(s)
    return out


def _claim(streams: list[_ImageStream], name: str) -> _ImageStream | None:
    """The one stream whose name says `name` most clearly; None when none does or several tie."""
    cands = [s for s in streams if s.claim == name]
    if not cands:
        return None
    top = max(s.score for s in cands)
    best = [s for s in cands if s.score == top]
    return best[0] if len(best) == 1 else None


def _derived_names(streams: list[_ImageStream], taken: set[str], camera: bool) -> dict[str, str]:
    """stream key -> a name from its topic's words, without the generic ones ("/camera_side/color" ->
    "side"); unique among `taken` and each other, never a low-dimensional role's."""
    out: dict[str, str] = {}
    for s in streams:
        toks = _tokens(s.key)
        kept = [t for t in toks if t not in _GENERIC and not _is_tactile(t)]
        cands = ["_".join(kept) or "_".join(toks), "_".join(toks)]
        cands = [c if c and c[0].isalpha() else f"{'camera' if camera else 'tactile'}_{c}".rstrip("_")
                 for c in cands]
        if camera:
            cands = [f"{c}_camera" if c in LOWDIM_ROLES or c.startswith(TACTILE_ROLE_PREFIX) else c for c in cands]
        used = taken | set(out.values())
        name = next((c for c in cands if c not in used), None)
        if name is None:
            n = 2
            while f"{cands[0]}_{n}" in used:
                n += 1
            name = f"{cands[0]}_{n}"
        out[s.key] = name
    return out


def _claimed(streams: list[_ImageStream], standard: tuple[str, ...],
             taken: dict[str, str]) -> tuple[dict[str, _ImageStream], list[str], list[_ImageStream]]:
    """(standard name -> the one stream whose name says it, the standard names no stream claims or is given,
    the streams whose names claim none)."""
    named = {n: s for n in standard if n not in taken and (s := _claim(streams, n)) is not None}
    contested = {s.claim for s in streams}
    free = [n for n in standard if n not in taken and n not in named and n not in contested]
    return named, free, [s for s in streams if s.claim is None]


def _with_the_rest(streams: list[_ImageStream], named: dict[str, _ImageStream], taken: dict[str, str],
                   camera: bool) -> dict[str, str]:
    """The named streams, then every other one under a name from its topic."""
    placed = {s.key for s in named.values()}
    rest = [s for s in streams if s.key not in placed]
    derived = _derived_names(rest, set(taken) | set(named), camera=camera)
    return {**{n: s.topic for n, s in named.items()}, **{derived[s.key]: s.topic for s in rest}}


def _detect_cameras(streams: list[_ImageStream], taken: dict[str, str]) -> dict[str, str]:
    """Camera name -> topic for every camera stream: third_person and wrist where a name says so (or a lone
    camera whose name says nothing fills the first one no stream claims), the others named after their
    topics. Streams that tie for a role are named after their topics too, so no camera is guessed into a
    role or dropped."""
    cams = [s for s in streams if not s.tactile]
    named, free, unnamed = _claimed(cams, STANDARD_CAMERAS, taken)
    if len(unnamed) == 1 and free:
        named[free[0]] = unnamed[0]
    return _with_the_rest(cams, named, taken, camera=True)


def _detect_taxels(topics: list[TopicInfo], used: set[str], taken: set[str]) -> dict[str, str]:
    """Non-image tactile sensors (taxel grids, magnetometer skins: Float32MultiArray and the like) whose topic
    says tactile: by side where it is free, else named after the topic."""
    streams = [_ImageStream(t.name, t.name, True) for t in topics if t.name not in used
               and lowdim_kind(t.msgtype) == "array"
               and any(tok in _TAXEL or _is_tactile(tok) for tok in _tokens(t.name))]
    out: dict[str, str] = {}
    for side in STANDARD_TACTILE:
        sided = [s for s in streams if _side(s.key) == side]
        if side not in taken and len(sided) == 1:
            out[side] = sided[0].topic
    rest = [s for s in streams if s.topic not in out.values()]
    derived = _derived_names(rest, taken | set(out), camera=False)
    return {**out, **{derived[s.key]: s.topic for s in rest}}


def _detect_tactile(streams: list[_ImageStream], taken: dict[str, str]) -> dict[str, str]:
    """Tactile name -> topic for every tactile stream: left and right where a name says so, or by their
    number (two unsided streams, the lower number left), or a lone unsided one on the one free side; the
    others named after their topics."""
    tac = [s for s in streams if s.tactile]
    named, free, unsided = _claimed(tac, STANDARD_TACTILE, taken)
    numbers = {s.key: re.findall(r"\d+", s.key) for s in unsided}
    if (len(unsided) == 2 and len(free) == 2 and all(numbers.values())
            and len({int(n[-1]) for n in numbers.values()}) == 2):
        lo, hi = sorted(unsided, key=lambda s: int(numbers[s.key][-1]))
        named["left"], named["right"] = lo, hi
    elif len(unsided) == 1 and len(free) == 1:
        named[free[0]] = unsided[0]
    return _with_the_rest(tac, named, taken, camera=False)


def _lowdim_cands(topics: list[TopicInfo]) -> dict[str, list[_Cand]]:
    cands: dict[str, list[_Cand]] = {r: [] for r in _KIND_OF_ROLE}
    for t in topics:
        kind, name, toks = lowdim_kind(t.msgtype), t.name, set(_tokens(t.name))
        low = 0 if toks & _DEPRIORITISED else None
        if kind == "robot":
            known = any(k in name for k in ("franka_state_controller", "franka_robot_state_broadcaster"))
            score = 3 if known or name.strip("/") == "robot_state" else 2
            cands["robot_state"].append(_Cand(name, name, score if low is None else low))
        elif kind == "joint":
            if toks & _GRIPPER:
                score = 3 if "franka_gripper" in name else 2
                cands["gripper"].append(_Cand(name, name, score if low is None else low))
            elif toks & _TARGET:
                cands["joint_target"].append(_Cand(name, name, 2))
                cands["joint_states"].append(_Cand(name, name, 0))
            else:
                score = 4 if "franka" in name and name.endswith("joint_states") else 3 \
                    if name.strip("/") == "joint_states" else 2
                cands["joint_states"].append(_Cand(name, name, score if low is None else low))
        elif kind == "pose":  # a commanded end-effector pose (--action target)
            cands["pose_target"].append(_Cand(name, name, 2 if toks & _TARGET else 1))
        elif kind == "wrench":  # a force/torque sensor (or an external wrench estimate)
            cands["wrench"].append(_Cand(name, name, 2 if low is None else low))
        elif kind in ("twist", "joy") and (_has_word(name, _SPACEMOUSE) or name.strip("/") == f"spacemouse_{kind}"):
            role = f"spacemouse_{kind}"
            score = 3 if name.strip("/") in (f"spacenav/{kind}", role) else 2
            cands[role].append(_Cand(name, name, score if low is None else low))
    return cands


def _choose(cands: list[_Cand], used: set[str]) -> tuple[str | None, list[str]]:
    """(chosen topic, []) or (None, competing topics) or (None, []) when nothing fits."""
    cands = [c for c in cands if c.topic not in used]
    if not cands:
        return None, []
    top = max(c.score for c in cands)
    best = [c for c in cands if c.score == top]
    per_stream = {s: min((c for c in best if c.stream == s), key=lambda c: c.pref)
                  for s in sorted({c.stream for c in best})}
    if len(per_stream) == 1:
        return next(iter(per_stream.values())).topic, []
    return None, [c.topic for c in per_stream.values()]


def _around(fixed: dict[str, str | None], find: Any, streams: list[_ImageStream]) -> dict[str, str]:
    """The fixed names, then what `find` detects around them; a name fixed to None is detected as usual and
    then left out, with its stream."""
    found = find(streams, {n: t for n, t in fixed.items() if t})
    return {**{n: t for n, t in fixed.items() if t}, **{n: t for n, t in found.items() if n not in fixed}}


@dataclass
class _Found:
    cameras: dict[str, str]
    tactile: dict[str, str]
    lowdim: dict[str, str]
    ambiguous: dict[str, list[str]]  # low-dimensional role -> the topics that tie for it
    arms: dict[str, dict[str, str]] = field(default_factory=dict)


def _detect_arms(topics: list[TopicInfo], used: set[str]) -> dict[str, dict[str, str]]:
    """Two arms, left and right, where each side has exactly one robot state (a FrankaState, else a
    JointState) in its name, with its joint target and gripper topics; {} otherwise (one arm)."""
    per: dict[str, dict[str, list[str]]] = {"left": {}, "right": {}}
    for t in topics:
        if t.name in used or (side := _side(t.name)) is None:
            continue
        kind, toks = lowdim_kind(t.msgtype), set(_tokens(t.name))
        role = ({"robot": "robot_state", "pose": "pose_target"}.get(kind or "") if kind != "joint" else
                "gripper" if toks & _GRIPPER else "joint_target" if toks & _TARGET else "joint_states")
        if role is not None:
            per[side].setdefault(role, []).append(t.name)
    arms: dict[str, dict[str, str]] = {}
    for side, roles in per.items():
        state = "robot_state" if len(roles.get("robot_state", [])) == 1 else "joint_states"
        if len(roles.get(state, [])) != 1:
            return {}
        arms[side] = {state: roles[state][0], **{r: roles[r][0] for r in ("gripper", "joint_target", "pose_target")
                                                 if len(roles.get(r, [])) == 1}}
        if state == "robot_state" and len(roles.get("joint_states", [])) == 1:
            arms[side]["joint_states"] = roles["joint_states"][0]
    return arms


def _detect(topics: list[TopicInfo], fixed: dict[str, str | None], cameras: dict[str, str] | None = None,
            tactile: dict[str, str] | None = None, arms: dict[str, dict[str, str]] | None = None) -> _Found:
    """Detection around what a mapping file fixes: version-1 `fixed` roles (None un-maps one: the stream
    detection gives that role is left out), or version-2 `cameras` / `tactile` lists, which are complete."""
    img_fixed = {key_of_role(r): t for r, t in fixed.items() if r in IMAGE_ROLES}
    taken_c = {key_name(k): t for k, t in img_fixed.items() if is_camera_key(k)}
    taken_t = {key_name(k): t for k, t in img_fixed.items() if is_tactile_key(k)}
    used = {t for t in fixed.values() if t} | set((cameras or {}).values()) | set((tactile or {}).values())
    streams = _image_streams(topics, used)
    cams = dict(cameras) if cameras is not None else _around(taken_c, _detect_cameras, streams)
    tacs = dict(tactile) if tactile is not None else _around(taken_t, _detect_tactile, streams)
    if tactile is None:
        tacs.update(_detect_taxels(topics, used | set(cams.values()) | set(tacs.values()), set(tacs)))
    cands = _lowdim_cands(topics)
    lowdim: dict[str, str] = {r: t for r, t in fixed.items() if t and r not in IMAGE_ROLES}
    used |= set(cams.values()) | set(tacs.values())
    if arms is None:
        arms = _detect_arms(topics, used | set(lowdim.values())) if not any(r in fixed for r in ARM_ROLES) else {}
    used |= {t for rs in arms.values() for t in rs.values()}
    ambiguous: dict[str, list[str]] = {}
    for role in LOWDIM_ROLES:
        if role in fixed or (arms and role in ARM_ROLES):
            continue
        topic, competing = _choose(cands.get(role, []), used)
        if topic:
            lowdim[role] = topic
            used.add(topic)
        elif competing:
            ambiguous[role] = competing
    return _Found(_ordered(cams, STANDARD_CAMERAS), _ordered(tacs, STANDARD_TACTILE),
                  {r: lowdim[r] for r in LOWDIM_ROLES if r in lowdim}, ambiguous, arms)


def _episode_task(path: Path) -> str | None:
    meta = path / "episode.json"
    try:
        task = json.loads(meta.read_text()).get("task") if meta.is_file() else None
    except (OSError, ValueError, AttributeError):
        return None
    return str(task) if task else None


def _near(word: str, options: list[str] | tuple[str, ...]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.5)
    return f"; did you mean {close[0]!r}?" if close else ""


def _check_topic(source: str, where: str, topic: str, by_name: dict[str, TopicInfo], path: Path,
                 role: str | None) -> None:
    """A mapping file's topic exists in the log and has a type that can play its part (`role`: a
    low-dimensional or a version-1 image role; None: a version-2 image stream)."""
    if topic not in by_name:
        raise MappingError(f"{source}: {where} is {topic!r}, but {path} has no such topic"
                           f"{_near(topic, list(by_name))}")
    msgtype = by_name[topic].msgtype
    want = _KIND_OF_ROLE.get(role) if role is not None else None  # None: an image
    ok = lowdim_kind(msgtype) == want if want is not None else (
        is_image_type(msgtype) or (where.startswith("tactile.") and lowdim_kind(msgtype) == "array"))
    if not ok:
        part = role or where
        raise MappingError(f"{source}: {where} is {topic!r} of type {msgtype}, which cannot play {part} "
                           f"({'an image' if want is None else want} message needed)")


def resolve(topics: list[TopicInfo], path: Path, mapping_file: dict[str, Any] | None) -> Mapping:
    """Detection, overridden by the file's entries (version 1: a role's topic, null un-maps it; version 2:
    the complete `cameras:` and `tactile:` lists where given). Raises MappingError for a topic the log lacks,
    a topic of the wrong type, or low-dimensional roles detection cannot decide that the file does not
    settle."""
    mf = mapping_file or {}
    source = str(mf.get("__file__", "mapping file"))
    by_name = {t.name: t for t in topics}
    fixed: dict[str, str | None] = dict(mf.get("roles") or {})
    for role, topic in fixed.items():
        if role not in ALL_ROLES:
            raise MappingError(f"{source}: unknown role {role!r}{_near(role, ALL_ROLES)}")
        if topic is not None:
            _check_topic(source, f"roles.{role}", topic, by_name, path, role)
    arms = mf.get("arms")
    if arms is not None:
        for a, roles in arms.items():
            for role, topic in roles.items():
                _check_topic(source, f"arms.{a}.{role}", topic, by_name, path, role)
    lists: dict[str, dict[str, str] | None] = {}
    for section in ("cameras", "tactile"):
        given = mf.get(section)
        if given is not None:
            for name, topic in given.items():
                _check_topic(source, f"{section}.{name}", topic, by_name, path, None)
            lists[section] = dict(given)
    twice = [t for t, n in Counter([*(lists.get("cameras") or {}).values(),
                                    *(lists.get("tactile") or {}).values()]).items() if n > 1]
    if twice:
        raise MappingError(f"{source}: {twice[0]!r} is listed twice (one topic is one stream)")
    found = _detect(topics, fixed, lists.get("cameras"), lists.get("tactile"), arms)
    if found.ambiguous:
        lines = "; ".join(f"{role}: {' or '.join(c)}" for role, c in found.ambiguous.items())
        raise MappingError(f"{path}: cannot tell which topic plays which role ({lines}); name them in a mapping "
                           f"file with --mapping (`tactool inspect {path} --suggest-mapping rig.yaml` writes one)")
    task = mf.get("task") or _episode_task(path)
    return Mapping(cameras=found.cameras, tactile=found.tactile, lowdim=found.lowdim, arms=found.arms, task=task,
                   origin=source if mapping_file else "auto")


def detect(topics: list[TopicInfo], path: Path) -> Mapping:
    return resolve(topics, path, None)


def suggest(topics: list[TopicInfo], path: Path) -> dict[str, Any]:
    """A starter mapping file (version 2): what detection found, null for undecided roles (their candidates
    listed), and the topics no stream uses."""
    found = _detect(topics, {})
    out: dict[str, Any] = {"version": 2}
    task = _episode_task(path)
    if task:
        out["task"] = task
    out["cameras"] = found.cameras
    out["tactile"] = found.tactile
    out["roles"] = {r: found.lowdim.get(r) for r in LOWDIM_ROLES if r in found.lowdim or r in found.ambiguous}
    if found.arms:
        out["arms"] = found.arms
    if found.ambiguous:
        out["candidates"] = found.ambiguous
    used = {*found.cameras.values(), *found.tactile.values(), *found.lowdim.values(),
            *(t for rs in found.arms.values() for t in rs.values())}
    out["unmapped"] = sorted(t.name for t in topics if t.name not in used and t.name not in TASK_TOPICS)
    return out


def load_mapping_file(path: Path) -> dict[str, Any]:
    """Read and validate a YAML/JSON mapping file. The result carries its path under "__file__"."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise MappingError(f"{path}: cannot read mapping file: {err}") from err
    except yaml.YAMLError as err:
        raise MappingError(f"{path}: not valid YAML/JSON: {err}") from err
    if not isinstance(data, dict):
        raise MappingError(f"{path}: a mapping file must be a mapping with a 'roles' key, got {type(data).__name__}")
    problems: list[str] = []
    problems += [f"unknown key {k!r}{_near(str(k), FILE_KEYS)}" for k in data if k not in FILE_KEYS]
    v2 = data.get("version") == 2
    allowed = LOWDIM_ROLES if v2 else ALL_ROLES
    roles = data.get("roles")
    if isinstance(roles, dict):
        for r in roles:
            if r in IMAGE_ROLES and v2:
                k = key_of_role(str(r))
                section = "tactile" if is_tactile_key(k) else "cameras"
                problems.append(f"roles.{r}: version 2 lists image streams under {section}: ({section}: "
                                f"{{{key_name(k)}: TOPIC}})")
            elif r not in allowed:
                problems.append(f"unknown role {r!r}{_near(str(r), allowed)}")
    if not v2:
        problems += [f"{k}: only in a version 2 mapping file (add `version: 2`)" for k in V2_ONLY if k in data]
    arms = data.get("arms")
    if isinstance(arms, dict):
        for a, roles in arms.items():
            if not isinstance(a, str) or not NAME_RE.match(a):
                problems.append(f"arms.{a}: a name is lower case letters, digits and _, starting with a letter")
            for r in roles if isinstance(roles, dict) else ():
                if r not in ARM_ROLES:
                    problems.append(f"arms.{a}: unknown role {r!r}{_near(str(r), ARM_ROLES)}")
    for section in ("cameras", "tactile"):
        names = data.get(section)
        if isinstance(names, dict):
            for n in names:
                if not isinstance(n, str) or not NAME_RE.match(n):
                    problems.append(f"{section}.{n}: a name is lower case letters, digits and _, starting "
                                    "with a letter")
                elif section == "cameras" and (n in LOWDIM_ROLES or n.startswith(TACTILE_ROLE_PREFIX)):
                    problems.append(f"cameras.{n}: {n!r} is taken (a role, or a tactile sensor's label)")
    if not problems:
        import jsonschema

        from tactool.schemas import load as load_schema

        validator = jsonschema.Draft202012Validator(load_schema("mapping"))
        for issue in sorted(validator.iter_errors(data), key=lambda e: [str(p) for p in e.absolute_path]):
            where = ".".join(str(p) for p in issue.absolute_path) or "(top level)"
            problems.append(f"{where}: {issue.message}")
    if problems:
        raise MappingError(f"{path}: invalid mapping file: {'; '.join(problems)}")
    return {**data, "__file__": str(path)}


_DEPTH = re.compile(r"^(depth.*|aligned_depth.*|compresseddepth|disparity)$")


def left_out(topics: list[TopicInfo], mapping: Mapping, task_topics: tuple[str, ...] = ()) -> list[dict[str, str]]:
    """Every topic of the log no stream of the dataset takes: topic, type and why (for the episode metadata
    and `tactool inspect`). `task_topics`: topics read for the task text."""
    used = {*mapping.images.values(), *mapping.lowdim.values(), *task_topics,
            *(t for rs in mapping.arms.values() for t in rs.values())}
    out = []
    for t in topics:
        if t.name in used:
            continue
        toks = _tokens(t.name)
        if is_image_type(t.msgtype):
            if any(_DEPTH.match(tok) for tok in toks):
                why = ("depth image: not stored (LeRobot 0.6 stores frames as 8-bit RGB video or images; a 16-bit "
                       "depth map would lose its range)")
            elif any(_NOT_RGB.match(tok) for tok in toks):
                why = "infrared / confidence image: not an RGB camera"
            else:
                why = "image stream not mapped (a mapping file lists it under cameras: or tactile:)"
        elif (kind := lowdim_kind(t.msgtype)) is not None:
            why = f"a second {kind} stream: the dataset takes one per role (name it in a mapping file to choose)"
        else:
            why = f"no dataset stream takes {t.msgtype}"
        out.append({"topic": t.name, "msgtype": t.msgtype, "why": why})
    return out
