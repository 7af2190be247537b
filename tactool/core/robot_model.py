"""Robot models for forward kinematics: the base -> end-effector transform of a chain of joints.

tactool derives an end-effector pose from joint positions only for a robot it knows (the Franka Panda, whose
kinematics are tactool.core.kinematics's `panda_fk`) or from a URDF file the user gives; for any other robot
there is no end-effector pose rather than the Panda's.

A URDF is read by urchin, without its meshes (a robot description often comes without them), and its forward
kinematics are urchin's, batched over joint vectors. The chain runs from a base link (the URDF's root unless
given) down to an end-effector link (the leaf at the end of the longest chain of moving joints unless given);
its joint values are those of the chain's revolute, continuous and prismatic joints in base -> end-effector
order, fixed joints included in the transforms, mimic joints following the joint they mimic.
"""

from __future__ import annotations

import difflib
import warnings
import xml.etree.ElementTree as ET
from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.kinematics import panda_fk

MOVING = ("revolute", "continuous", "prismatic")
PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
# what logs and datasets call the Panda: tactool's own "franka" (the robot_type of a Franka driver's log) included;
# not the FR3, whose kinematics differ slightly
PANDA_TYPES = frozenset({"panda", "franka", "franka_panda"})

# numpy's text parser warns, rather than fails, on a number attribute with text in it ("1 x 2")
_UNREAD_NUMBERS = "string or file could not be read to its end"


class RobotModelError(ValueError):
    """A robot model cannot be built, or joint values do not fit it. The message starts with the model's source:
    "URDF <file>", or "Panda" for the built-in one."""


Transforms = npt.NDArray[np.float64]


class RobotModel(ABC):
    """A chain of joints from `base_link` to `ee_link`; `joint_names` are its joint values in chain order."""

    def __init__(self, *, name: str, joint_names: Sequence[str], base_link: str, ee_link: str,
                 source: str) -> None:
        self.name = name
        self.joint_names = tuple(joint_names)
        self.base_link = base_link
        self.ee_link = ee_link
        self.source = source  # "URDF <file>" or the built-in model's name, what every message starts with

    def __repr__(self) -> str:
        chain = f"{self.base_link}->{self.ee_link}, {len(self.joint_names)} joints"
        return f"<{type(self).__name__} {self.source}: {chain}>"

    def fk(self, q: npt.ArrayLike) -> Transforms:
        """(M, n) joint vectors -> (M, 4, 4) base -> end-effector transforms."""
        qa = np.asarray(q, dtype=np.float64)
        if qa.ndim != 2:
            raise RobotModelError(f"{self.source}: fk takes an (M, {len(self.joint_names)}) array of joint vectors, "
                                  f"got shape {qa.shape} (fk_one takes one vector)")
        self.check_joints(qa.shape[1])
        if qa.shape[0] == 0:
            return np.empty((0, 4, 4))
        return self._fk(qa)

    def fk_one(self, q: npt.ArrayLike) -> Transforms:
        """(n,) joint vector -> (4, 4) base -> end-effector transform."""
        qa = np.asarray(q, dtype=np.float64)
        if qa.ndim != 1:
            raise RobotModelError(f"{self.source}: fk_one takes one joint vector, got shape {qa.shape}")
        return self.fk(qa[None])[0]

    def check_joints(self, n: int) -> None:
        """Raise RobotModelError unless a log's joint vectors of length `n` fit the chain."""
        if n != len(self.joint_names):
            raise RobotModelError(
                f"{self.source}: the chain {self.base_link}->{self.ee_link} has {len(self.joint_names)} joints "
                f"({', '.join(self.joint_names)}), the log's joint states have {n}")

    def joint_index(self, names_in_log: Sequence[str]) -> list[int] | None:
        """Where each of the model's joints is in a log's joint names (another order, extra joints such as
        fingers); None when any of them is missing. A name listed twice counts where it first appears."""
        where: dict[str, int] = {}
        for i, n in enumerate(names_in_log):
            where.setdefault(n, i)
        if not all(n in where for n in self.joint_names):
            return None
        return [where[n] for n in self.joint_names]

    @abstractmethod
    def _fk(self, q: npt.NDArray[np.float64]) -> Transforms:
        """fk of a checked (M, n) float64 array, M >= 1."""


class PandaModel(RobotModel):
    """The Franka Panda with its hand: `panda_fk` itself, so poses are the same bit for bit as before."""

    def __init__(self) -> None:
        super().__init__(name="panda", joint_names=PANDA_JOINTS, base_link="panda_link0",
                         ee_link="panda_hand_tcp", source="Panda")

    def fk_one(self, q: npt.ArrayLike) -> Transforms:
        qa = np.asarray(q, dtype=np.float64)
        if qa.ndim != 1:
            raise RobotModelError(f"{self.source}: fk_one takes one joint vector, got shape {qa.shape}")
        self.check_joints(qa.shape[0])
        return panda_fk(qa)

    def _fk(self, q: npt.NDArray[np.float64]) -> Transforms:
        return np.stack([panda_fk(row) for row in q])


class UrdfModel(RobotModel):
    """A chain of a URDF loaded by urchin (see from_urdf)."""

    def __init__(self, urdf: Any, *, path: Path, joint_names: Sequence[str], base_link: str, ee_link: str) -> None:
        super().__init__(name=str(urdf.name or path.stem), joint_names=joint_names, base_link=base_link,
                         ee_link=ee_link, source=f"URDF {path}")
        self.path = path
        self._urdf = urdf
        self._from_root = base_link == urdf.base_link.name

    def _fk(self, q: npt.NDArray[np.float64]) -> Transforms:
        cfgs = {name: q[:, i] for i, name in enumerate(self.joint_names)}
        if self._from_root:
            return np.asarray(self._urdf.link_fk_batch(cfgs=cfgs, link=self.ee_link), dtype=np.float64)
        # urchin's poses are from the root: base -> ee = (root -> base)^-1 (root -> ee), whatever the joints above
        # the base are (both poses see the same ones)
        poses = self._urdf.link_fk_batch(cfgs=cfgs, links=[self.base_link, self.ee_link], use_names=True)
        return _rigid_inverse(np.asarray(poses[self.base_link])) @ np.asarray(poses[self.ee_link])


def _rigid_inverse(t: Transforms) -> Transforms:
    """Inverse of (M, 4, 4) rigid transforms: exact transpose of the rotation rather than a general inverse."""
    out = np.zeros_like(t)
    rt = np.swapaxes(t[:, :3, :3], 1, 2)
    out[:, :3, :3] = rt
    out[:, :3, 3] = -(rt @ t[:, :3, 3:4])[:, :, 0]
    out[:, 3, 3] = 1.0
    return out


def panda() -> RobotModel:
    """The Franka Panda: joints panda_joint1..7, base panda_link0, end effector the hand's TCP."""
    return PandaModel()


def known(robot_type: str) -> RobotModel | None:
    """The model of a robot tactool knows by a log's or dataset's robot_type (the Panda: "panda", "franka",
    "franka_panda"); None for any other."""
    key = robot_type.strip().lower().replace("-", "_").replace(" ", "_")
    return panda() if key in PANDA_TYPES else None


def from_urdf(path: Path | str, ee_link: str | None = None, base_link: str | None = None) -> RobotModel:
    """The chain base_link -> ee_link of a URDF file, loaded without its meshes.

    base_link defaults to the URDF's root link; ee_link to the leaf link below the base at the end of the
    longest chain of moving joints (an error lists the leaves where several tie). Raises RobotModelError,
    naming the file, for a missing or unreadable file, a file that is not XML or not a valid URDF, an unknown
    link, a base that is not above the end effector, or a chain without a moving joint."""
    p = Path(path)
    where = f"URDF {p}"
    urdf = _load(p, where)
    link_names = [lnk.name for lnk in urdf.links]
    joint_of_child = {j.child: j for j in urdf.joints}
    root = urdf.base_link.name
    base = root if base_link is None else _link(base_link, link_names, where, "base_link")
    ee = _default_ee(urdf, base, where) if ee_link is None else _link(ee_link, link_names, where, "ee_link")
    chain = []
    link = ee
    while link != base:
        if link not in joint_of_child:
            raise RobotModelError(f"{where}: base_link {base!r} is not above ee_link {ee!r} (the root is {root!r}), "
                                  "so there is no chain between them")
        chain.append(joint_of_child[link])
        link = joint_of_child[link].parent
    chain.reverse()
    for j in chain:
        if j.joint_type not in (*MOVING, "fixed"):
            raise RobotModelError(f"{where}: joint {j.name!r} between {base!r} and {ee!r} is {j.joint_type}, which "
                                  "forward kinematics here does not take; choose a base_link below it")
    names = _joint_values(urdf, chain, where)
    if not names:
        raise RobotModelError(f"{where}: no revolute, continuous or prismatic joint between {base!r} and {ee!r}")
    return UrdfModel(urdf, path=p, joint_names=names, base_link=base, ee_link=ee)


def _load(p: Path, where: str) -> Any:
    if not p.exists():
        raise RobotModelError(f"{where}: no such file")
    if not p.is_file():
        raise RobotModelError(f"{where}: not a file")
    # the standard library's parser first, for messages that say what is wrong with the XML itself
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as e:
        raise RobotModelError(f"{where}: not valid XML ({e})") from e
    except OSError as e:
        raise RobotModelError(f"{where}: cannot be read ({e.strerror or e})") from e
    if root.tag != "robot":
        raise RobotModelError(f"{where}: not a URDF: the root element is <{root.tag}>, not <robot>")
    import urchin  # several hundred ms (trimesh): only when a URDF is used

    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("error", message=_UNREAD_NUMBERS)
            return urchin.URDF.load(str(p), lazy_load_meshes=True)
    except DeprecationWarning as e:
        raise RobotModelError(f"{where}: not a valid URDF: a vector attribute (xyz, rpy, axis) has text that is "
                              "not a number") from e
    except Exception as e:  # urchin raises ValueError, KeyError, AttributeError... on a malformed URDF
        reason = " ".join(str(e).split()) or type(e).__name__
        raise RobotModelError(f"{where}: not a valid URDF: {reason}") from e


def _link(name: str, link_names: Sequence[str], where: str, what: str) -> str:
    if name in link_names:
        return name
    close = difflib.get_close_matches(name, link_names, n=3)
    hint = f"did you mean {', '.join(close)}?" if close else f"its links are {_listing(link_names)}"
    raise RobotModelError(f"{where}: no link {name!r} for {what} ({hint})")


def _listing(names: Sequence[str], limit: int = 12) -> str:
    shown = ", ".join(names[:limit])
    return shown if len(names) <= limit else f"{shown}, ... ({len(names)} in all)"


def _default_ee(urdf: Any, base: str, where: str) -> str:
    """The leaf below `base` with the most moving joints (mimic ones included) on its way from the base."""
    children: dict[str, list[Any]] = {}
    for j in urdf.joints:
        children.setdefault(j.parent, []).append(j)
    leaves: list[tuple[str, int]] = []
    stack = [(base, 0)]
    while stack:
        link, moving = stack.pop()
        if link not in children:
            leaves.append((link, moving))
        for j in children.get(link, ()):
            stack.append((j.child, moving + (j.joint_type in MOVING)))
    best = max(m for _, m in leaves)
    if best == 0:
        raise RobotModelError(f"{where}: no revolute, continuous or prismatic joint below {base!r}")
    tied = sorted(link for link, m in leaves if m == best)
    if len(tied) > 1:
        raise RobotModelError(f"{where}: several end-effector links at the end of {best} moving joints from "
                              f"{base!r}: {', '.join(tied)}; choose one with ee_link")
    return tied[0]


def _joint_values(urdf: Any, chain: Sequence[Any], where: str) -> list[str]:
    """The joints whose values the chain takes, base to end effector: its moving joints, or for a mimic joint
    the joint it follows (which may lie outside the chain, as a gripper's driving joint can)."""
    names: list[str] = []
    for j in chain:
        if j.joint_type not in MOVING:
            continue
        if j.mimic is None:
            src = j
        else:
            src = urdf.joint_map.get(j.mimic.joint)
            # urchin's batched kinematics follow one mimic step, and need a moving joint there
            if src is None or src.mimic is not None or src.joint_type not in MOVING:
                raise RobotModelError(f"{where}: joint {j.name!r} mimics {j.mimic.joint!r}, which is not a "
                                      "revolute, continuous or prismatic joint of its own")
        if src.name not in names:
            names.append(src.name)
    return names
