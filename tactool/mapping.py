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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tactool.core.roles import ALL_ROLES, IMAGE_ROLES
from tactool.decode import is_image_type, lowdim_kind
from tactool.errors import MappingError
from tactool.sources.base import TopicInfo

FILE_KEYS = ("version", "task", "roles", "unmapped", "candidates")

_TACTILE = ("xense", "tactile", "gelsight", "digit", "gelslim", "tacto", "9dtact")
_THIRD = {"front", "third", "external", "agent", "agentview", "static", "scene", "top", "exo", "overhead"}
_WRIST = {"wrist", "hand", "eye_in_hand", "gripper_cam", "gripper_camera", "handeye", "ee_cam", "inhand"}
_NOT_RGB = re.compile(r"^(depth.*|infra\d*|ir|disparity|confidence|aligned_depth.*|compresseddepth)$")
_LEAVES = {"compressed", "image", "image_raw", "image_rect", "image_rect_raw", "image_rect_color", "image_color",
           "image_mono", "image_rectified", "image_rectify", "rect", "rectified", "rectify", "raw", "img"}
_SPACEMOUSE = {"spacenav", "spacemouse", "space_mouse", "3dconnexion", "spnav"}
_DEPRIORITISED = {"desired", "command", "cmd", "target", "goal", "reference"}
_KIND_OF_ROLE = {"robot_state": "robot", "joint_states": "joint", "gripper": "joint",
                 "spacemouse_twist": "twist", "spacemouse_joy": "joy"}


@dataclass(frozen=True)
class Mapping:
    roles: dict[str, str]  # role -> topic
    task: str | None = None
    origin: str = "auto"  # "auto" or the mapping file path

    def to_dict(self) -> dict[str, Any]:
        return {"roles": dict(self.roles), "task": self.task, "origin": self.origin}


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


def _image_cands(topics: list[TopicInfo]) -> dict[str, list[_Cand]]:
    cands: dict[str, list[_Cand]] = {r: [] for r in IMAGE_ROLES}
    unsided: list[_Cand] = []
    unnamed: list[_Cand] = []
    for t in topics:
        if not is_image_type(t.msgtype) or any(_NOT_RGB.match(tok) for tok in _tokens(t.name)):
            continue
        key, rect, compressed = _stream_key(t.name)
        last = key.rsplit("/", 1)[-1].lower()
        if _is_tactile(key):
            c = _Cand(t.name, key, 2, (0 if rect else 1, int(compressed), len(t.name), t.name))
            side = _side(key)
            if side is not None:
                c.score += last == f"tactile_{side}"
                cands[f"tactile_{side}"].append(c)
            else:
                unsided.append(c)
            continue
        c = _Cand(t.name, key, 2, (int(compressed), int(rect), len(t.name), t.name))
        if last in ("third_person", "wrist"):
            c.score = 3
            cands[last].append(c)
        elif _has_word(key, _WRIST):
            cands["wrist"].append(c)
        elif _has_word(key, _THIRD):
            cands["third_person"].append(c)
        else:
            c.score = 1
            unnamed.append(c)
    _place_unsided(cands, unsided)
    _place_unnamed(cands, unnamed)
    return cands


def _streams(cands: list[_Cand]) -> list[str]:
    return sorted({c.stream for c in cands})


def _place_unsided(cands: dict[str, list[_Cand]], unsided: list[_Cand]) -> None:
    """Tactile streams without left/right in the name: by their number (lower = left), or the free side."""
    streams = _streams(unsided)
    numbers = {s: re.findall(r"\d+", s) for s in streams}
    if len(streams) == 2 and all(numbers.values()) and len({int(n[-1]) for n in numbers.values()}) == 2:
        lo = min(streams, key=lambda s: int(numbers[s][-1]))
        for c in unsided:
            cands["tactile_left" if c.stream == lo else "tactile_right"].append(_Cand(c.topic, c.stream, 1, c.pref))
        return
    free = [r for r in ("tactile_left", "tactile_right") if not cands[r]]
    if len(streams) == 1 and len(free) == 1:
        cands[free[0]].extend(_Cand(c.topic, c.stream, 1, c.pref) for c in unsided)
    elif streams:
        for r in free:  # every free side is a tie between all of them
            cands[r].extend(_Cand(c.topic, c.stream, 1, c.pref) for c in unsided)


def _place_unnamed(cands: dict[str, list[_Cand]], unnamed: list[_Cand]) -> None:
    """Cameras whose name says no role fill the free camera roles; a lone one is the third-person view."""
    free = [r for r in ("third_person", "wrist") if not cands[r]]
    streams = _streams(unnamed)
    if not streams or not free:
        return
    if len(streams) == 1:
        cands[free[0]].extend(unnamed)
    else:
        for r in free:
            cands[r].extend(unnamed)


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
            if toks & {"gripper", "finger", "fingers", "hand"}:
                score = 3 if "franka_gripper" in name else 2
                cands["gripper"].append(_Cand(name, name, score if low is None else low))
            else:
                score = 4 if "franka" in name and name.endswith("joint_states") else 3 \
                    if name.strip("/") == "joint_states" else 2
                cands["joint_states"].append(_Cand(name, name, score if low is None else low))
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
    per_stream = {s: min((c for c in best if c.stream == s), key=lambda c: c.pref) for s in _streams(best)}
    if len(per_stream) == 1:
        return next(iter(per_stream.values())).topic, []
    return None, [c.topic for c in per_stream.values()]


def _detect(topics: list[TopicInfo], fixed: dict[str, str | None]) -> tuple[dict[str, str], dict[str, list[str]]]:
    cands = {**_image_cands(topics), **_lowdim_cands(topics)}
    used = {t for t in fixed.values() if t}
    roles: dict[str, str] = {r: t for r, t in fixed.items() if t}
    ambiguous: dict[str, list[str]] = {}
    for role in ALL_ROLES:
        if role in fixed:
            continue
        topic, competing = _choose(cands.get(role, []), used)
        if topic:
            roles[role] = topic
            used.add(topic)
        elif competing:
            ambiguous[role] = competing
    return {r: roles[r] for r in ALL_ROLES if r in roles}, ambiguous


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


def resolve(topics: list[TopicInfo], path: Path, mapping_file: dict[str, Any] | None) -> Mapping:
    """Detection, overridden by the file's entries (null un-maps a role). Raises MappingError for a topic the
    log lacks, a topic of the wrong type, or roles detection cannot decide that the file does not settle."""
    mf = mapping_file or {}
    source = str(mf.get("__file__", "mapping file"))
    by_name = {t.name: t for t in topics}
    fixed: dict[str, str | None] = dict(mf.get("roles") or {})
    for role, topic in fixed.items():
        if role not in ALL_ROLES:
            raise MappingError(f"{source}: unknown role {role!r}{_near(role, ALL_ROLES)}")
        if topic is None:
            continue
        if topic not in by_name:
            raise MappingError(f"{source}: roles.{role} is {topic!r}, but {path} has no such topic"
                               f"{_near(topic, list(by_name))}")
        msgtype = by_name[topic].msgtype
        want = _KIND_OF_ROLE.get(role)
        ok = is_image_type(msgtype) if role in IMAGE_ROLES else lowdim_kind(msgtype) == want
        if not ok:
            raise MappingError(f"{source}: roles.{role} is {topic!r} of type {msgtype}, which cannot play "
                               f"{role} ({'an image' if want is None else want} message needed)")
    roles, ambiguous = _detect(topics, fixed)
    if ambiguous:
        lines = "; ".join(f"{role}: {' or '.join(c)}" for role, c in ambiguous.items())
        raise MappingError(f"{path}: cannot tell which topic plays which role ({lines}); name them in a mapping "
                           f"file with --mapping (`tactool inspect {path} --suggest-mapping rig.yaml` writes one)")
    task = mf.get("task") or _episode_task(path)
    return Mapping(roles=roles, task=task, origin=source if mapping_file else "auto")


def detect(topics: list[TopicInfo], path: Path) -> Mapping:
    return resolve(topics, path, None)


def suggest(topics: list[TopicInfo], path: Path) -> dict[str, Any]:
    """A starter mapping file: what detection found, null for undecided roles (their candidates listed), and
    the topics no role uses."""
    roles, ambiguous = _detect(topics, {})
    out: dict[str, Any] = {"version": 1}
    task = _episode_task(path)
    if task:
        out["task"] = task
    out["roles"] = {r: roles.get(r) for r in ALL_ROLES if r in roles or r in ambiguous}
    if ambiguous:
        out["candidates"] = ambiguous
    out["unmapped"] = sorted(t.name for t in topics if t.name not in roles.values())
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
    roles = data.get("roles")
    if isinstance(roles, dict):
        problems += [f"unknown role {r!r}{_near(str(r), ALL_ROLES)}" for r in roles if r not in ALL_ROLES]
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
