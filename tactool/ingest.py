"""One log -> an Episode (pass 1: times and low-dimensional data; no image pixels are decoded), then its
frames in grid order (pass 2: only the messages the grid uses are decoded)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tactool import decode
from tactool.core.episode import STATE_NAMES, Episode, ImagePlan
from tactool.core.kinematics import panda_fk, rotation_from_matrix
from tactool.core.roles import IMAGE_ROLES
from tactool.core.sync import (
    SyncSettings,
    choose_times,
    hold,
    interpolate,
    interpolate_rotations,
    make_grid,
    nearest,
    unwrapped_rotvecs,
)
from tactool.decode.types import ImageMeta, JointSample, JoySample, RobotSample, TwistSample
from tactool.errors import DecodeError, SourceError, SyncError
from tactool.sources.base import LogSource

ActionMode = Literal["ee-next", "joint-next", "spacemouse"]
ACTION_MODES: tuple[str, ...] = ("ee-next", "joint-next", "spacemouse")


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


def _read_pass1(src: LogSource, roles: dict[str, str]) -> dict[str, _Stream]:
    topic_role = {t: r for r, t in roles.items()}
    types = {t.name: t.msgtype for t in src.topics()}
    streams = {r: _Stream(t, types.get(t, "")) for r, t in roles.items()}
    for m in src.messages(list(topic_role)):
        role = topic_role[m.topic]
        s = streams[role]
        try:
            stamp = decode.header_stamp_ns(m.msg)
            if role in IMAGE_ROLES:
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


def _robot_arrays(src_path: Any, streams: dict[str, _Stream], settings: SyncSettings,
                  notes: list[str]) -> tuple[str, npt.NDArray[np.int64], npt.NDArray[np.float64],
                                             npt.NDArray[np.float64]]:
    """-> (role used, times, q (M, 7), ee transforms (M, 4, 4))."""
    for role in ("robot_state", "joint_states"):
        s = streams.get(role)
        if s is None or not s.samples:
            continue
        qs, ees = [], []
        for i, smp in enumerate(s.samples):
            q = _joints_of(smp)
            if q is None or q.shape != (7,):
                got = None if q is None else q.shape
                raise DecodeError(src_path, f"robot state has no 7 joint positions (got {got})", topic=s.topic,
                                  index=i)
            if not np.all(np.isfinite(q)):
                raise DecodeError(src_path, "robot state has NaN/inf joint positions", topic=s.topic, index=i,
                                  time_ns=s.log_ns[i])
            ee = smp.ee_pose if isinstance(smp, RobotSample) else None
            if ee is None:
                ee = panda_fk(q)
            elif not np.all(np.isfinite(ee)):  # the ROS decoders refuse these; the folder format hands them over
                raise DecodeError(src_path, "robot state has a NaN/inf end-effector pose", topic=s.topic, index=i,
                                  time_ns=s.log_ns[i])
            qs.append(q)
            ees.append(ee)
        if isinstance(s.samples[0], JointSample) or all(
                isinstance(x, RobotSample) and x.ee_pose is None for x in s.samples):
            notes.append("end-effector pose from Panda forward kinematics")
        st = choose_times(*s.times(), settings)
        return role, st.times_ns, np.asarray(qs), np.asarray(ees)
    raise SourceError(src_path, "no robot state: the log has no FrankaState or joint_states topic "
                                "(map one with --mapping)")


def _joints_of(smp: Any) -> npt.NDArray[np.float64] | None:
    if isinstance(smp, RobotSample):
        return None if smp.q is None else np.asarray(smp.q, dtype=np.float64)
    if isinstance(smp, JointSample):
        names = list(smp.names)
        arm = [n for n in names if "finger" not in n]
        if len(arm) >= 7 and len(names) == len(smp.position):
            idx = [names.index(n) for n in arm[:7]]
            return np.asarray(smp.position, dtype=np.float64)[idx]
        return np.asarray(smp.position[:7], dtype=np.float64)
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
                  action_mode: ActionMode = "ee-next") -> Episode:
    """Pass 1 over `src`: every mapped stream's times and low-dim data, synced onto the grid."""
    roles: dict[str, str] = dict(mapping["roles"])
    streams = _read_pass1(src, roles)
    notes: list[str] = list(getattr(src, "notes", []))  # how the source read the log (QoS, WAL replay, ...)
    for role, s in streams.items():
        if not s.log_ns:
            raise SourceError(src.path, f"topic has no messages (role {role})", topic=s.topic)
        if role in IMAGE_ROLES and len(s.log_ns) < 2:
            raise SourceError(src.path, f"only {len(s.log_ns)} message: cannot sync a single frame (role {role})",
                              topic=s.topic)
    robot_role, r_times, q, ee = _robot_arrays(src.path, streams, settings, notes)
    img_times = {}
    for role in IMAGE_ROLES:
        if role in streams:
            try:
                img_times[role] = choose_times(*streams[role].times(), settings)
            except ValueError as err:
                raise SourceError(src.path, str(err), topic=streams[role].topic) from err
    starts = [int(st.times_ns.min()) for st in img_times.values()] + [int(r_times.min())]
    ends = [int(st.times_ns.max()) for st in img_times.values()] + [int(r_times.max())]
    grid = make_grid(starts, ends, settings)
    if len(grid) < 2:
        raise SyncError(f"{src.path}: streams do not overlap in time (a grid of {len(grid)} frames)")

    images: dict[str, ImagePlan] = {}
    for role, st in img_times.items():
        s = streams[role]
        res = nearest(st.times_ns, grid, settings)
        meta = s.first_meta
        assert meta is not None
        images[role] = ImagePlan(
            role=role, topic=s.topic, msgtype=s.msgtype, msg_index=res.msg_index, skew_ns=res.skew_ns,
            height=meta.height, width=meta.width, encoding=meta.encoding, stamp_source=st.source,
            stamp_reason=st.reason,
            quality={"messages": len(s.log_ns), "gaps": res.gaps, "duplicated": res.duplicated,
                     "unused": res.unused, "dropped": res.dropped, "out_of_order": res.out_of_order,
                     "same_time": res.same_time,
                     "max_abs_skew_ms": float(np.abs(res.skew_ns).max()) / 1e6,
                     "skew_ms_p95": float(np.percentile(np.abs(res.skew_ns), 95)) / 1e6},
        )

    q_g = interpolate(r_times, q, grid)
    pos_g = interpolate(r_times, ee[:, :3, 3], grid)
    rot_g = unwrapped_rotvecs(interpolate_rotations(r_times, rotation_from_matrix(ee[:, :3, :3]), grid))
    width_g = _gripper_width(src.path, streams.get("gripper"), streams[robot_role], settings, grid, notes)
    state = np.concatenate([q_g, width_g[:, None], pos_g, rot_g], axis=1).astype(np.float32)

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

    action, names = _action(action_mode, q_g, pos_g, rot_g, width_g, grip_cmd, sm, notes)
    return Episode(
        source_path=src.path, source_format=src.format, mapping=mapping, task=task, grid_ns=grid,
        state=state, action=action.astype(np.float32), action_names=names,
        spacemouse=sm.astype(np.float32), images=images,
        meta={"robot_state_role": robot_role, "notes": notes},
    )


def _gripper_width(src_path: Any, s: _Stream | None, robot: _Stream, settings: SyncSettings,
                   grid: npt.NDArray[np.int64], notes: list[str]) -> npt.NDArray[np.float64]:
    """Finger opening on the grid, from the gripper topic or else the robot state's own gripper_width (the
    folder format's column); samples without a width are skipped, not taken as closed."""
    if (s is None or not s.samples) and any(isinstance(x, RobotSample) and x.gripper_width is not None
                                            for x in robot.samples):
        s = robot
        notes.append("gripper_width from the robot state")
    if s is None or not s.samples:
        notes.append("no gripper topic: gripper_width is 0")
        return np.zeros(len(grid))
    rows, widths = [], []
    for i, x in enumerate(s.samples):
        if isinstance(x, JointSample) and len(x.position):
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


def _action(mode: ActionMode, q: npt.NDArray[np.float64], pos: npt.NDArray[np.float64],
            rot: npt.NDArray[np.float64], width: npt.NDArray[np.float64],
            grip_cmd: npt.NDArray[np.float64] | None, sm: npt.NDArray[np.float64],
            notes: list[str]) -> tuple[npt.NDArray[np.float64], tuple[str, ...]]:
    nxt = np.minimum(np.arange(len(q)) + 1, len(q) - 1)  # the last frame's target is its own state
    if grip_cmd is None:
        grip = width[nxt]
        gname = "gripper_width_next"
        notes.append("no SpaceMouse buttons: gripper action is the next gripper width")
    else:
        grip = grip_cmd
        gname = "gripper_close"
    if mode == "ee-next":
        return (np.concatenate([pos[nxt], rot[nxt], grip[:, None]], axis=1),
                ("ee_x", "ee_y", "ee_z", "ee_rx", "ee_ry", "ee_rz", gname))
    if mode == "joint-next":
        return (np.concatenate([q[nxt], grip[:, None]], axis=1), (*STATE_NAMES[:7], gname))
    if mode == "spacemouse":
        return (np.concatenate([sm[:, :6], grip[:, None]], axis=1), ("x", "y", "z", "roll", "pitch", "yaw", gname))
    raise ValueError(f"unknown action mode {mode!r}; choose one of {', '.join(ACTION_MODES)}")


def iter_frames(src: LogSource, ep: Episode) -> Iterator[dict[str, npt.NDArray[np.uint8]]]:
    """Pass 2: {role: RGB frame} for each grid frame in order; each used message is decoded once."""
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


