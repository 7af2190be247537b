"""One log -> an Episode (pass 1: times and low-dimensional data; no image pixels are decoded), then its
frames in grid order (pass 2: only the messages the grid uses are decoded)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tactool import decode
from tactool.core.episode import Episode, ImagePlan
from tactool.core.kinematics import rotation_from_matrix
from tactool.core.robot_model import RobotModel, panda
from tactool.core.roles import ARM_ROLES, is_image_key, role_of_key
from tactool.core.sync import (
    NS,
    SyncSettings,
    choose_times,
    hold,
    interpolate,
    interpolate_rotations,
    make_grid,
    nearest,
    unwrapped_rotvecs,
    window_mean,
)
from tactool.decode.types import (
    ArraySample,
    ImageMeta,
    JointSample,
    JoySample,
    PoseSample,
    RobotSample,
    TwistSample,
    WrenchSample,
)
from tactool.errors import DecodeError, SourceError, SyncError
from tactool.sources.base import LogSource

ActionMode = Literal["auto", "ee-next", "joint-next", "target", "spacemouse"]
ACTION_MODES: tuple[str, ...] = ("auto", "ee-next", "joint-next", "target", "spacemouse")
EE_NAMES: tuple[str, ...] = ("ee_x", "ee_y", "ee_z", "ee_rx", "ee_ry", "ee_rz")


@dataclass
class _Stream:
    topic: str
    msgtype: str
    log_ns: list[int] = field(default_factory=list)
    header_ns: list[int] = field(default_factory=list)
    samples: list[Any] = field(default_factory=list)
    first_meta: ImageMeta | None = None

    def times(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        return np.asarray(self.log_ns, dtype=np.int64), np.asarray(self.header_ns, dtype=np.int64)


def _read_pass1(src: LogSource, ids: dict[str, str]) -> dict[str, _Stream]:
    """`ids`: stream id (an image stream's feature key, a low-dimensional role) -> topic."""
    topic_id = {t: r for r, t in ids.items()}
    types = {t.name: t.msgtype for t in src.topics()}
    streams = {r: _Stream(t, types.get(t, "")) for r, t in ids.items()}
    for m in src.messages(list(topic_id)):
        sid = topic_id[m.topic]
        s = streams[sid]
        try:
            stamp = decode.header_stamp_ns(m.msg)
            if is_image_key(sid) and decode.is_image_type(m.msgtype):
                meta = decode.image_meta(m.msgtype, m.msg)
                _check_size(meta)
                if s.first_meta is None:
                    s.first_meta = meta
                elif meta != s.first_meta:
                    if meta.width is None and s.first_meta.width is not None:
                        raise ValueError(f"{meta.encoding} image header unreadable (an empty or truncated file?)")
                    raise ValueError(f"image changed from {_meta_str(s.first_meta)} to {_meta_str(meta)} "
                                     "mid-episode")
            else:
                s.samples.append(decode.decode_lowdim(m.msgtype, m.msg))
        except ValueError as err:
            raise DecodeError(src.path, str(err), topic=m.topic, index=m.index, time_ns=m.log_time_ns) from err
        s.log_ns.append(m.log_time_ns)
        s.header_ns.append(stamp or 0)
    return streams


MAX_IMAGE_SIDE = 16384  # beyond any camera or tactile sensor: a larger header is corrupt, not a frame to allocate


def _check_size(meta: ImageMeta) -> None:
    if meta.width is not None and meta.height is not None and max(meta.width, meta.height) > MAX_IMAGE_SIDE:
        raise ValueError(f"image header says {meta.width}x{meta.height}, beyond {MAX_IMAGE_SIDE} px a side "
                         "(a corrupt header?)")


def _meta_str(m: ImageMeta) -> str:
    return f"{m.width}x{m.height} {m.encoding}" if m.width is not None else m.encoding


@dataclass
class Robot:
    """The robot state's joint positions, and the end-effector pose where the log gives it or a known model
    derives it."""

    role: str  # robot_state or joint_states
    times_ns: npt.NDArray[np.int64]
    q: npt.NDArray[np.float64]  # (M, n)
    ee: npt.NDArray[np.float64] | None  # (M, 4, 4), None: no end-effector pose
    robot_type: str | None  # what the log says the robot is


def _robot(src_path: Any, streams: dict[str, _Stream], settings: SyncSettings, notes: list[str],
           model: RobotModel | None) -> Robot:
    """The robot state stream (robot_state, else joint_states) as arrays. The end-effector pose: the
    message's own, else the forward kinematics of `model` (a URDF), else the Panda's for a Panda; else none."""
    for role in ("robot_state", "joint_states"):
        s = streams.get(role)
        if s is None or not s.samples:
            continue
        rtype = _robot_type(s)
        names = _arm_names(s.samples[0])
        index = model.joint_index(names) if model is not None and names else None
        fk = model if model is not None else (panda() if rtype == "franka" else None)
        qs: list[npt.NDArray[np.float64]] = []
        ees: list[npt.NDArray[np.float64] | None] = []
        for i, smp in enumerate(s.samples):
            q = _joints_of(smp, index)
            if q is None or q.ndim != 1 or (qs and q.shape != qs[0].shape) or not q.size:
                got = None if q is None else q.shape
                want = f"{qs[0].shape[0]} joint positions as before" if qs else "joint positions"
                raise DecodeError(src_path, f"robot state has no {want} (got {got})", topic=s.topic, index=i)
            if not np.all(np.isfinite(q)):
                raise DecodeError(src_path, "robot state has NaN/inf joint positions", topic=s.topic, index=i,
                                  time_ns=s.log_ns[i])
            ee = smp.ee_pose if isinstance(smp, RobotSample) else None
            if ee is not None and not np.all(np.isfinite(ee)):  # the ROS decoders refuse these; the folder format
                raise DecodeError(src_path, "robot state has a NaN/inf end-effector pose", topic=s.topic, index=i,
                                  time_ns=s.log_ns[i])
            qs.append(q)
            ees.append(ee)
        q_all = np.asarray(qs)
        ee_all: npt.NDArray[np.float64] | None = None
        if all(e is not None for e in ees):
            ee_all = np.asarray(ees)
        elif fk is not None:
            try:
                fk.check_joints(q_all.shape[1])
            except ValueError as err:
                raise DecodeError(src_path, str(err), topic=s.topic) from err
            ee_all = fk.fk(q_all)
            notes.append("end-effector pose from Panda forward kinematics" if model is None
                         else f"end-effector pose ({fk.ee_link}) from the forward kinematics of {fk.source}")
        else:
            notes.append(f"no end-effector pose: {s.topic} gives joint positions of a robot tactool has no "
                         "kinematics for (give its URDF with --urdf)")
        st = choose_times(*s.times(), settings)
        return Robot(role, st.times_ns, q_all, ee_all, rtype)
    raise SourceError(src_path, "no robot state: the log has no FrankaState or joint_states topic "
                                "(map one with --mapping)")


GRIPPER_WORDS = ("finger", "gripper", "hand")
WRENCH, EFFORT = "observation.wrench", "observation.effort"
WRENCH_NAMES = ("fx", "fy", "fz", "tx", "ty", "tz")
EXTRAS = ("wrench", "effort")  # what --extras takes from the robot state message


def _extras(src_path: Any, streams: dict[str, _Stream], robot: Robot, grid: npt.NDArray[np.int64],
            settings: SyncSettings, wanted: tuple[str, ...], left_out: list[dict[str, str]],
            notes: list[str]) -> dict[str, tuple[npt.NDArray[np.float32], tuple[str, ...]]]:
    """observation.wrench from a wrench topic (or, with --extras wrench, the robot state's external wrench
    estimate), averaged over each grid step; observation.effort (--extras effort) from the robot state's
    joint torques, interpolated as the joints are. What the robot state holds and is not kept gets a note."""
    out: dict[str, tuple[npt.NDArray[np.float32], tuple[str, ...]]] = {}
    period = NS // settings.fps
    rs = streams[robot.role]
    w = streams.get("wrench")
    if w is not None and w.samples:
        vals = np.stack([x.wrench for x in w.samples if isinstance(x, WrenchSample)])
        if len(vals) != len(w.samples):
            raise DecodeError(src_path, "wrench topic holds messages that are not wrenches", topic=w.topic)
        t = choose_times(*w.times(), settings).times_ns
        out[WRENCH] = window_mean(t, vals, grid, period).astype(np.float32), WRENCH_NAMES
        notes.append(f"{WRENCH} from {w.topic}, the mean over each grid step")
    state_wrench = [x.wrench if isinstance(x, RobotSample) else None for x in rs.samples]
    if all(x is not None for x in state_wrench) and state_wrench:
        if "wrench" in wanted and WRENCH not in out:
            vals = np.stack(state_wrench)  # type: ignore[arg-type]
            out[WRENCH] = window_mean(robot.times_ns, vals, grid, period).astype(np.float32), WRENCH_NAMES
            notes.append(f"{WRENCH} from {rs.topic} (O_F_ext_hat_K), the mean over each grid step")
        elif WRENCH not in out:
            left_out.append({"topic": rs.topic, "msgtype": rs.msgtype, "field": "external wrench estimate",
                             "why": "not kept by default (--extras wrench keeps it as observation.wrench)"})
    torques = [x.tau if isinstance(x, RobotSample) else x.effort if isinstance(x, JointSample) else None
               for x in rs.samples]
    n = robot.q.shape[1]
    if torques and all(x is not None and len(x) >= n for x in torques):
        index = None
        first = rs.samples[0]
        if isinstance(first, JointSample) and len(first.names) == len(first.position):
            index = [i for i, nm in enumerate(first.names) if not any(g in nm.lower() for g in GRIPPER_WORDS)]
        tau = np.stack([np.asarray(x)[index] if index is not None else np.asarray(x)[:n] for x in torques])
        if "effort" in wanted:
            out[EFFORT] = interpolate(robot.times_ns, tau, grid).astype(np.float32), \
                tuple(f"joint_{i + 1}" for i in range(n))
            notes.append(f"{EFFORT} from the joint torques of {rs.topic}")
        else:
            left_out.append({"topic": rs.topic, "msgtype": rs.msgtype, "field": "joint torques",
                             "why": "not kept by default (--extras effort keeps them as observation.effort)"})
    elif "effort" in wanted:
        raise SourceError(src_path, f"--extras effort: {rs.topic} has no joint torques (tau_J or effort)",
                          topic=rs.topic)
    if "wrench" in wanted and WRENCH not in out:
        raise SourceError(src_path, f"--extras wrench: the log has no wrench topic and {rs.topic} no external "
                          "wrench estimate", topic=rs.topic)
    return out


def _arm_names(smp: Any) -> list[str]:
    """The arm's joint names of a JointState (its gripper's fingers left out); [] without names."""
    if isinstance(smp, JointSample) and len(smp.names) == len(smp.position):
        return [n for n in smp.names if not any(w in n.lower() for w in GRIPPER_WORDS)]
    return []


FRANKA_TYPES = ("franka_msgs/msg/FrankaState", "franka_msgs/msg/FrankaRobotState", "tactool/RobotSample")


def _robot_type(s: _Stream) -> str | None:
    """What the log says the robot is: a Franka driver's state message (or the folder format's robot state,
    the same record), or joint states with the Panda's joint names; None when it does not say."""
    if decode.normalize_msgtype(s.msgtype) in FRANKA_TYPES:
        return "franka"
    first = s.samples[0] if s.samples else None
    if isinstance(first, JointSample) and any(re.search(r"(^|_)panda_joint\d$", n) for n in first.names):
        return "franka"
    return None


def _joints_of(smp: Any, index: list[int] | None = None) -> npt.NDArray[np.float64] | None:
    """The arm's joint positions: a robot state's q; a JointState's positions of its arm joints (the order of
    a URDF's chain when `index` gives it, else the message's, fingers left out)."""
    if isinstance(smp, RobotSample):
        return None if smp.q is None else np.asarray(smp.q, dtype=np.float64)
    if isinstance(smp, JointSample):
        pos = np.asarray(smp.position, dtype=np.float64)
        names = list(smp.names)
        if index is not None and len(names) == len(pos):
            return pos[index]
        if len(names) == len(pos):
            return pos[[i for i, n in enumerate(names) if not any(w in n.lower() for w in GRIPPER_WORDS)]]
        return pos
    return None


def _gripper_cmd(joy: _Stream | None, grid: npt.NDArray[np.int64],
                 times: npt.NDArray[np.int64] | None) -> npt.NDArray[np.float64] | None:
    """Latched gripper command from SpaceMouse buttons (button 0 closes -> 1, button 1 opens -> 0), on the
    raw messages so that a press shorter than a grid period is not lost."""
    if joy is None or not joy.samples or times is None:
        return None
    state = 0.0
    prev = np.zeros(2)
    latched = np.zeros(len(joy.samples))
    for i, smp in enumerate(joy.samples):
        b = np.zeros(2)
        if isinstance(smp, JoySample):
            b[: min(2, len(smp.buttons))] = smp.buttons[:2]
        if b[0] > 0 and prev[0] <= 0:
            state = 1.0
        if b[1] > 0 and prev[1] <= 0:
            state = 0.0
        prev = b
        latched[i] = state
    return hold(times, latched[:, None], grid, np.zeros(1))[:, 0]


def build_episode(src: LogSource, mapping: dict[str, Any], task: str, settings: SyncSettings,
                  action_mode: ActionMode = "auto", model: RobotModel | None = None,
                  extras: tuple[str, ...] = ()) -> Episode:
    """Pass 1 over `src`: every mapped stream's times and low-dim data, synced onto the grid."""
    from tactool.mapping import Mapping

    mp = Mapping.from_dict(mapping)
    ids = {**mp.images, **mp.lowdim, **{f"{a}.{r}": t for a, roles in mp.arms.items() for r, t in roles.items()}}
    streams = _read_pass1(src, ids)
    notes: list[str] = list(getattr(src, "notes", []))  # how the source read the log (QoS, WAL replay, ...)
    for sid, s in streams.items():
        role = role_of_key(sid) if is_image_key(sid) else sid
        if not s.log_ns:
            raise SourceError(src.path, f"topic has no messages (role {role})", topic=s.topic)
        if is_image_key(sid) and len(s.log_ns) < 2:
            raise SourceError(src.path, f"only {len(s.log_ns)} message: cannot sync a single frame (role {role})",
                              topic=s.topic)
    arm_streams = ({a: {r: streams[f"{a}.{r}"] for r in roles} for a, roles in mp.arms.items()} if mp.arms
                   else {"": {r: streams[r] for r in ARM_ROLES if r in streams}})
    robots = {a: _robot(src.path, st, settings, notes, model) for a, st in arm_streams.items()}
    robot = next(iter(robots.values()))
    taxels = {k: streams[k] for k in mp.images if not decode.is_image_type(streams[k].msgtype)}
    img_times = {}
    for key in (k for k in mp.images if k not in taxels):
        try:
            img_times[key] = choose_times(*streams[key].times(), settings)
        except ValueError as err:
            raise SourceError(src.path, str(err), topic=streams[key].topic) from err
    tax_times = {k: choose_times(*s.times(), settings).times_ns for k, s in taxels.items()}
    spans = [(int(st.times_ns.min()), int(st.times_ns.max())) for st in img_times.values()]
    spans += [(int(t.min()), int(t.max())) for t in tax_times.values()]
    spans += [(int(r.times_ns.min()), int(r.times_ns.max())) for r in robots.values()]
    starts, ends = [a for a, _ in spans], [b for _, b in spans]
    grid = make_grid(starts, ends, settings)
    if len(grid) < 2:
        raise SyncError(f"{src.path}: streams do not overlap in time (a grid of {len(grid)} frames)")

    images: dict[str, ImagePlan] = {}
    for key, st in img_times.items():
        s = streams[key]
        res = nearest(st.times_ns, grid, settings)
        meta = s.first_meta
        assert meta is not None
        images[key] = ImagePlan(
            role=role_of_key(key), topic=s.topic, msgtype=s.msgtype, msg_index=res.msg_index, skew_ns=res.skew_ns,
            height=meta.height, width=meta.width, encoding=meta.encoding, stamp_source=st.source,
            stamp_reason=st.reason,
            quality={"messages": len(s.log_ns), "gaps": res.gaps, "duplicated": res.duplicated,
                     "unused": res.unused, "dropped": res.dropped, "out_of_order": res.out_of_order,
                     "same_time": res.same_time,
                     "max_abs_skew_ms": float(np.abs(res.skew_ns).max()) / 1e6,
                     "skew_ms_p95": float(np.percentile(np.abs(res.skew_ns), 95)) / 1e6},
        )

    arrays = {k: _taxels_on_grid(src.path, taxels[k], tax_times[k], grid, settings) for k in taxels}
    arms = {a: _arm_on_grid(src.path, arm_streams[a], r, settings, grid, notes, f"{a}_" if a else "")
            for a, r in robots.items()}
    state = np.concatenate([x for arm in arms.values() for x in arm.state()], axis=1).astype(np.float32)
    state_names = tuple(n for arm in arms.values() for n in arm.state_names())

    twist, joy = streams.get("spacemouse_twist"), streams.get("spacemouse_joy")
    sm = np.zeros((len(grid), 8))
    joy_times = None
    if twist is not None and twist.samples:
        t_times = choose_times(*twist.times(), settings).times_ns
        axes = np.stack([s.axes if isinstance(s, TwistSample) else np.zeros(6) for s in twist.samples])
        sm[:, :6] = hold(t_times, axes, grid, np.zeros(6))
    if joy is not None and joy.samples:
        joy_times = choose_times(*joy.times(), settings).times_ns
        btn = np.zeros((len(joy.samples), 2))
        jaxes = np.zeros((len(joy.samples), 6))
        for i, smp in enumerate(joy.samples):
            if isinstance(smp, JoySample):
                nb, na = min(2, len(smp.buttons)), min(6, len(smp.axes))
                btn[i, :nb] = smp.buttons[:nb]
                jaxes[i, :na] = smp.axes[:na]
        sm[:, 6:] = hold(joy_times, btn, grid, np.zeros(2))
        if twist is None:  # spacenav's Joy carries the same six axes
            sm[:, :6] = hold(joy_times, jaxes, grid, np.zeros(6))
    grip_cmd = _gripper_cmd(joy, grid, joy_times)

    from tactool.mapping import TASK_TOPICS
    from tactool.mapping import left_out as unused_topics

    left_out = unused_topics(src.topics(), mp, TASK_TOPICS)
    extra = _extras(src.path, {**streams, **arm_streams[next(iter(arms))]}, robot, grid, settings, extras, left_out,
                    notes)
    has_ee = all(arm.pos is not None for arm in arms.values())
    mode = action_mode if action_mode != "auto" else "ee-next" if has_ee else "joint-next"
    if mode == "ee-next" and not has_ee:
        raise SourceError(src.path, "--action ee-next needs the end-effector pose, which this log does not give "
                          f"({robot.role} {arm_streams[next(iter(arms))][robot.role].topic}: joint positions of a "
                          "robot tactool has no kinematics for); give the robot's URDF with --urdf, or choose "
                          "--action joint-next")
    if mode == "target" and (missing := [a or "the arm" for a, arm in arms.items()
                                         if arm.target is None and arm.target_pose is None]):
        raise SourceError(src.path, f"--action target needs a joint or pose target topic ({', '.join(missing)} has "
                          "none; map one as joint_target or pose_target, or under arms: in a mapping file)")
    action, names = _action(mode, arms, grip_cmd, sm, notes)
    return Episode(
        source_path=src.path, source_format=src.format, mapping=mapping, task=task, grid_ns=grid,
        state=state, action=action.astype(np.float32), action_names=names,
        spacemouse=sm.astype(np.float32), images=images, state_names=state_names, extras=extra, arrays=arrays,
        meta={"robot_state_role": robot.role, "notes": notes, "robot_type": robot.robot_type, "arms": list(arms),
              "action_mode": mode, "left_out": left_out},
    )


def _gripper_width(src_path: Any, s: _Stream | None, robot: _Stream, settings: SyncSettings,
                   grid: npt.NDArray[np.int64], notes: list[str]) -> npt.NDArray[np.float64]:
    """Finger opening on the grid, from the gripper topic or else the robot state's own gripper_width (the
    folder format's column); samples without a width are skipped, not taken as closed."""
    if (s is None or not s.samples) and any(isinstance(x, RobotSample) and x.gripper_width is not None
                                            for x in robot.samples):
        s = robot
        notes.append("gripper_width from the robot state")
    fingers: list[int] | None = None
    first = robot.samples[0] if robot.samples else None
    if (s is None or not s.samples) and isinstance(first, JointSample) and len(first.names) == len(first.position):
        fingers = [i for i, n in enumerate(first.names) if "finger" in n.lower()] or None
        if fingers is not None:  # the arm's JointState carries its fingers (a Panda's, through its description)
            s = robot
            notes.append(f"gripper_width from the finger joints of {robot.topic}")
    if s is None or not s.samples:
        notes.append("no gripper topic: gripper_width is 0")
        return np.zeros(len(grid))
    rows, widths = [], []
    for i, x in enumerate(s.samples):
        if fingers is not None and isinstance(x, JointSample) and len(x.position) > max(fingers):
            w = float(np.sum(np.asarray(x.position)[fingers]))
        elif fingers is None and isinstance(x, JointSample) and len(x.position):
            w = float(np.sum(x.position[:2]))
        elif isinstance(x, RobotSample) and x.gripper_width is not None:
            w = x.gripper_width
        else:
            continue
        if not np.isfinite(w):
            raise DecodeError(src_path, "gripper width is NaN/inf", topic=s.topic, index=i, time_ns=s.log_ns[i])
        rows.append(i)
        widths.append(w)
    if not rows:
        notes.append(f"no gripper width in {s.topic}: gripper_width is 0")
        return np.zeros(len(grid))
    st = choose_times(*s.times(), settings)
    return interpolate(st.times_ns[rows], np.asarray(widths)[:, None], grid)[:, 0]


def _taxels_on_grid(src_path: Any, s: _Stream, times: npt.NDArray[np.int64], grid: npt.NDArray[np.int64],
                    settings: SyncSettings) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """A non-image tactile sensor (taxel grid, magnetometer skin) on the grid as images are: the nearest
    message per grid time -> ((N, *shape) values, (N,) message index)."""
    shape: tuple[int, ...] | None = None
    vals = []
    for i, x in enumerate(s.samples):
        if not isinstance(x, ArraySample):
            raise DecodeError(src_path, "tactile array topic holds a message that is not an array", topic=s.topic,
                              index=i)
        if shape is None:
            shape = x.shape
        elif x.shape != shape:
            raise DecodeError(src_path, f"tactile array changed shape from {shape} to {x.shape} mid-episode",
                              topic=s.topic, index=i)
        if not np.all(np.isfinite(x.data)):
            raise DecodeError(src_path, "tactile array has NaN/inf values", topic=s.topic, index=i,
                              time_ns=s.log_ns[i])
        vals.append(x.data.reshape(x.shape))
    res = nearest(times, grid, settings)
    return np.asarray(vals, dtype=np.float32)[res.msg_index], res.msg_index


@dataclass
class _Arm:
    """One arm's streams on the grid; `prefix` names its features apart when there are several."""

    prefix: str
    q: npt.NDArray[np.float64]  # (N, n)
    width: npt.NDArray[np.float64]  # (N,)
    pos: npt.NDArray[np.float64] | None  # (N, 3)
    rot: npt.NDArray[np.float64] | None  # (N, 3) unwrapped rotation vectors
    target: npt.NDArray[np.float64] | None  # (N, n) the joint target topic's positions
    target_pose: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None  # (N, 3) xyz, (N, 3) rotvec

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(f"{self.prefix}joint_{i + 1}" for i in range(self.q.shape[1]))

    def state(self) -> list[npt.NDArray[np.float64]]:
        parts = [self.q, self.width[:, None]]
        return parts + ([self.pos, self.rot] if self.pos is not None and self.rot is not None else [])

    def state_names(self) -> tuple[str, ...]:
        ee = tuple(self.prefix + n for n in EE_NAMES) if self.pos is not None else ()
        return (*self.joint_names, f"{self.prefix}gripper_width", *ee)


def _arm_on_grid(src_path: Any, st: dict[str, _Stream], robot: Robot, settings: SyncSettings,
                 grid: npt.NDArray[np.int64], notes: list[str], prefix: str) -> _Arm:
    q_g = interpolate(robot.times_ns, robot.q, grid)
    width_g = _gripper_width(src_path, st.get("gripper"), st[robot.role], settings, grid, notes)
    pos_g = rot_g = None
    if robot.ee is not None:
        pos_g = interpolate(robot.times_ns, robot.ee[:, :3, 3], grid)
        rot_g = unwrapped_rotvecs(interpolate_rotations(robot.times_ns, rotation_from_matrix(robot.ee[:, :3, :3]),
                                                        grid))
    target = None
    if (t := st.get("joint_target")) is not None and t.samples:
        names = _arm_names(st[robot.role].samples[0])
        vals = []
        for i, smp in enumerate(t.samples):
            index = None
            if isinstance(smp, JointSample) and names and set(names) <= set(smp.names):
                index = [list(smp.names).index(n) for n in names]
            v = _joints_of(smp, index)
            if v is None or v.shape != (q_g.shape[1],) or not np.all(np.isfinite(v)):
                raise DecodeError(src_path, f"joint target is not {q_g.shape[1]} finite joint positions as the "
                                  f"robot state's (got {None if v is None else v.shape})", topic=t.topic, index=i)
            vals.append(v)
        target = interpolate(choose_times(*t.times(), settings).times_ns, np.asarray(vals), grid)
    target_pose = None
    if (tp := st.get("pose_target")) is not None and tp.samples:
        poses = np.stack([x.pose for x in tp.samples if isinstance(x, PoseSample)])
        tt = choose_times(*tp.times(), settings).times_ns
        target_pose = (interpolate(tt, poses[:, :3, 3], grid),
                       unwrapped_rotvecs(interpolate_rotations(tt, rotation_from_matrix(poses[:, :3, :3]), grid)))
    return _Arm(prefix, q_g, width_g, pos_g, rot_g, target, target_pose)


def _action(mode: str, arms: dict[str, _Arm], grip_cmd: npt.NDArray[np.float64] | None,
            sm: npt.NDArray[np.float64], notes: list[str]) -> tuple[npt.NDArray[np.float64], tuple[str, ...]]:
    """The action of each grid step for `mode`, arm after arm; the gripper part: the SpaceMouse's latched
    command (one arm), else the next gripper width."""
    parts: list[npt.NDArray[np.float64]] = []
    names: list[str] = []
    single = len(arms) == 1
    if grip_cmd is None or not single:
        notes.append("no SpaceMouse buttons: gripper action is the next gripper width" if single
                     else "gripper actions: each arm's next gripper width")
    for arm in arms.values():
        n = len(arm.q)
        nxt = np.minimum(np.arange(n) + 1, n - 1)  # the last frame's target is its own state
        grip, gname = ((grip_cmd, "gripper_close") if grip_cmd is not None and single
                       else (arm.width[nxt], "gripper_width_next"))
        if mode == "ee-next" and arm.pos is not None and arm.rot is not None:
            parts.append(np.concatenate([arm.pos[nxt], arm.rot[nxt]], axis=1))
            names += [arm.prefix + x for x in EE_NAMES]
        elif mode == "joint-next":
            parts.append(arm.q[nxt])
            names += arm.joint_names
        elif mode == "target" and arm.target is not None:
            parts.append(arm.target)
            names += [f"{x}_target" for x in arm.joint_names]
        elif mode == "target" and arm.target_pose is not None:
            parts += list(arm.target_pose)
            names += [f"{arm.prefix}{x}_target" for x in EE_NAMES]
        elif mode == "spacemouse" and single:
            parts.append(sm[:, :6])
            names += ["x", "y", "z", "roll", "pitch", "yaw"]
        else:
            raise ValueError(f"action mode {mode!r} does not apply here; choose one of {', '.join(ACTION_MODES)}")
        parts.append(grip[:, None])
        names.append(arm.prefix + gname)
    return np.concatenate(parts, axis=1), tuple(names)


def iter_frames(src: LogSource, ep: Episode) -> Iterator[dict[str, npt.NDArray[np.uint8]]]:
    """Pass 2: {feature key: RGB frame} for each grid frame in order; each used message is decoded once."""
    n = ep.length
    if not ep.images:  # a log of proprioception only: rows without pictures
        yield from ({} for _ in range(n))
        return
    wanted: dict[str, dict[int, list[int]]] = {}
    for role, plan in ep.images.items():
        w: dict[int, list[int]] = {}
        for k, mi in enumerate(plan.msg_index.tolist()):
            w.setdefault(mi, []).append(k)
        wanted[role] = w
    topic_role = {p.topic: r for r, p in ep.images.items()}
    ready: dict[str, dict[int, npt.NDArray[np.uint8]]] = {r: {} for r in ep.images}
    nxt = 0
    for m in src.messages(list(topic_role)):
        role = topic_role[m.topic]
        ks = wanted[role].get(m.index)
        if not ks:
            continue
        try:
            frame = decode.decode_image(m.msgtype, m.msg)
        except ValueError as err:
            raise DecodeError(src.path, str(err), topic=m.topic, index=m.index, time_ns=m.log_time_ns) from err
        plan = ep.images[role]
        if plan.height is not None and frame.shape[:2] != (plan.height, plan.width):
            raise DecodeError(src.path, f"frame is {frame.shape[1]}x{frame.shape[0]}, the stream's first was "
                              f"{plan.width}x{plan.height}", topic=m.topic, index=m.index)
        for k in ks:
            ready[role][k] = frame
        while nxt < n and all(nxt in ready[r] for r in ready):
            yield {r: ready[r].pop(nxt) for r in ready}
            nxt += 1
    if nxt < n:
        missing = [r for r in ready if nxt not in ready[r]]
        raise SourceError(src.path, f"second read ended at grid frame {nxt} of {n}: messages of "
                          f"{', '.join(ep.images[r].topic for r in missing)} went missing between reads")


