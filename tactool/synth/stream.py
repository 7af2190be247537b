"""One episode as container-neutral records in log-time order; images are rendered lazily as they are due.

Each sensor is a generator in its own time order; `heapq.merge` interleaves them by log time, so at most one
frame per stream is alive at a time. Per-stream random generators are keyed by (seed + episode, stream), so a
stream's content does not depend on the container format or on the other streams.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tactool.core.kinematics import panda_fk
from tactool.messages.records import (
    ARM_JOINTS,
    COMPRESSED_SUFFIX,
    FINGER_JOINTS,
    JPEG_FORMAT,
    JPEG_QUALITY,
    SPACENAV_DEADBAND,
    SPACENAV_FULL_SCALE,
    SPACENAV_HZ,
    TOPIC_FRANKA,
    TOPIC_GRIPPER,
    TOPIC_JOINTS,
    TOPIC_JOY,
    TOPIC_TAC_L,
    TOPIC_TAC_R,
    TOPIC_TASK,
    TOPIC_THIRD,
    TOPIC_TWIST,
    TOPIC_WRIST,
    V_MAX,
    W_MAX,
    FrankaSample,
    Joints,
    Record,
)
from tactool.synth import tactile, timing
from tactool.synth.scene import SceneRenderer
from tactool.synth.trajectory import Script

F64 = npt.NDArray[np.float64]

def _rng(script: Script, stream: int) -> np.random.Generator:
    return np.random.default_rng([script.rng_seed, stream])


def records(script: Script, scale: float, compressed: bool, drop_rate: float) -> Iterator[Record]:
    """All messages of an episode, in log-time order."""
    yield Record(TOPIC_TASK, "task", script.start_ns, script.start_ns, 0, "", script.spec.text)
    yield from heapq.merge(*device_streams(script, scale, compressed, drop_rate).values(), key=lambda r: r.log_ns)


def device_streams(script: Script, scale: float, compressed: bool, drop_rate: float) -> dict[str, Iterator[Record]]:
    """Each device's messages, in its own log-time order, by device: third_person, wrist, tactile_left,
    tactile_right, robot (franka state and joint states), gripper, spacemouse (twist and joy)."""
    secs, start = script.seconds, script.start_ns
    scene = SceneRenderer(script, scale, _rng(script, 1))
    w, h = tactile.frame_size(scale)
    bank = tactile.noise_bank(h, w, _rng(script, 2))
    left = tactile.TactileRenderer(script, "left", scale, _rng(script, 3), bank)
    right = tactile.TactileRenderer(script, "right", scale, _rng(script, 4), bank)
    cams = [("third_person", TOPIC_THIRD, "camera_third_color_optical_frame", scene.third_person, 10),
            ("wrist", TOPIC_WRIST, "camera_wrist_color_optical_frame", scene.wrist, 11)]
    streams: dict[str, Iterator[Record]] = {}
    for device, topic, frame_id, render, k in cams:
        times = timing.stream_times(timing.CAMERA, secs, start, drop_rate, _rng(script, k))
        streams[device] = _camera(topic, frame_id, render, times, compressed)
    for device, topic, frame_id, rend, k in [("tactile_left", TOPIC_TAC_L, "xense_left", left, 12),
                                             ("tactile_right", TOPIC_TAC_R, "xense_right", right, 13)]:
        times = timing.stream_times(timing.TACTILE, secs, start, drop_rate, _rng(script, k))
        streams[device] = _images(topic, frame_id, rend.frame, times, "bgr8")
    robot = timing.stream_times(timing.ROBOT, secs, start, 0.0, _rng(script, 14))
    streams["robot"] = _robot(script, robot, _rng(script, 15))
    grip = timing.stream_times(timing.GRIPPER, secs, start, 0.0, _rng(script, 16))
    streams["gripper"] = _gripper(script, grip)
    streams["spacemouse"] = _spacenav(script, _rng(script, 17))
    return streams


def _images(topic: str, frame_id: str, render: Any, times: timing.StreamTimes, encoding: str) -> Iterator[Record]:
    for i, (t, hdr, log) in enumerate(zip(times.capture_s, times.header_ns, times.log_ns, strict=True)):
        yield Record(topic, "image", int(log), int(hdr), i, frame_id, render(float(t)), encoding)


def _camera(topic: str, frame_id: str, render: Any, times: timing.StreamTimes,
            compressed: bool) -> Iterator[Record]:
    if not compressed:
        yield from _images(topic, frame_id, render, times, "rgb8")
        return
    for rec in _images(topic, frame_id, render, times, "rgb8"):
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rec.data, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError(f"JPEG encoding failed for {topic} frame {rec.seq}")
        yield Record(topic + COMPRESSED_SUFFIX, "jpeg", rec.log_ns, rec.header_ns, rec.seq, frame_id,
                     buf.tobytes(), JPEG_FORMAT)


def _gravity(q: F64) -> F64:
    """Rough Panda gravity torques [Nm]: enough for plausible tau_J, not a dynamics model."""
    return np.array([0.0, -28.0 * np.sin(q[1]) - 8.0 * np.sin(q[1] + q[3]), 0.5 * np.sin(q[2]),
                     14.0 * np.sin(q[1] + q[3]) + 1.2, 0.6 * np.sin(q[4]), 1.6 * np.sin(q[5] - q[3] - q[1]), 0.0])


def _robot(script: Script, times: timing.StreamTimes, rng: np.random.Generator) -> Iterator[Record]:
    q = script.sample(script.q, times.capture_s) + rng.normal(0.0, 2e-6, (len(times.capture_s), 7))
    dq = script.sample(np.gradient(script.q, script.t, axis=0), times.capture_s)
    load = script.sample(script.contact, times.capture_s)
    boot_s = 1234.5 + float(rng.uniform(0, 1000))  # libfranka's time counts from the controller's boot
    held = script.spec.grasp
    ee = [panda_fk(x) for x in q]
    pos = np.array([t[:3, 3] for t in ee])
    vel = np.gradient(pos, times.capture_s, axis=0) if len(pos) > 1 else np.zeros((len(pos), 3))
    for i, t in enumerate(times.capture_s):
        force = np.array([0.0, 0.0, -6.0 * load[i], 0.0, 0.0, 0.0]) + rng.normal(0.0, 0.15, 6)
        tau = _gravity(q[i]) + rng.normal(0.0, 0.05, 7)
        fs = FrankaSample(q=q[i], dq=dq[i], o_t_ee=ee[i].flatten(order="F"),
                          o_dp_ee=np.concatenate([vel[i], np.zeros(3)]), tau_j=tau, o_f_ext=force,
                          m_load=0.15 * load[i] if held else 0.0, time_s=boot_s + float(t))
        hdr, log = int(times.header_ns[i]), int(times.log_ns[i])
        yield Record(TOPIC_FRANKA, "franka", log, hdr, i, "", fs)
        # joint_states comes from the same controller update, published right after.
        yield Record(TOPIC_JOINTS, "joints", log + 40_000, hdr, i, "", Joints(ARM_JOINTS, q[i], dq[i], tau))


def _gripper(script: Script, times: timing.StreamTimes) -> Iterator[Record]:
    width = script.sample(script.width, times.capture_s)
    vel = script.sample(np.gradient(script.width, script.t), times.capture_s)
    for i in range(len(width)):
        js = Joints(FINGER_JOINTS, np.full(2, width[i] / 2), np.full(2, vel[i] / 2), np.zeros(2))
        yield Record(TOPIC_GRIPPER, "joints", int(times.log_ns[i]), int(times.header_ns[i]), i, "", js)


def spacenav_axes(script: Script, poll_s: F64) -> F64:
    """The operator's SpaceMouse deflection at each poll: the ee velocity the teleop node will command
    ~50 ms later, scaled to full deflection, quantised to the device's counts, with a deadband."""
    lead = poll_s + 0.05  # sampling holds the last pose beyond the end
    ee = [panda_fk(q) for q in script.sample(script.q, lead)]
    pos = np.array([t[:3, 3] for t in ee])
    axes: F64 = np.zeros((len(poll_s), 6))
    axes[:, :3] = np.gradient(pos, lead, axis=0) / V_MAX
    for i in range(1, len(ee)):
        rel = ee[i][:3, :3] @ ee[i - 1][:3, :3].T
        dt = max(lead[i] - lead[i - 1], 1e-6)
        axes[i, 3:] = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]) / (2 * dt)
    axes[:, 3:] /= W_MAX
    axes = np.clip(np.round(axes * SPACENAV_FULL_SCALE) / SPACENAV_FULL_SCALE, -1.0, 1.0)
    axes[np.abs(axes) < SPACENAV_DEADBAND] = 0.0
    return axes


def _spacenav(script: Script, rng: np.random.Generator) -> Iterator[Record]:
    poll = np.arange(0.0, script.seconds, 1.0 / SPACENAV_HZ, dtype=np.float64)
    poll += float(rng.uniform(0, 1.0 / SPACENAV_HZ))  # the puck's event clock has its own phase
    axes = spacenav_axes(script, poll)
    buttons = np.zeros((len(poll), 2))
    press_ns = [script.grasp_ns, script.release_ns] if script.spec.grasp else []
    for b, t_ns in enumerate(press_ns):  # button 0 closes the gripper, button 1 opens it
        t = (t_ns - script.start_ns) / 1e9
        buttons[(poll >= t) & (poll < t + 0.22), b] = 1
    idx_t, log_t = timing.on_change_times(axes, poll, script.start_ns, 0.6, rng)
    idx_j, log_j = timing.on_change_times(np.hstack([axes, buttons]), poll, script.start_ns, 0.5, rng)
    twist = (Record(TOPIC_TWIST, "twist", int(log), 0, n, "", axes[i])
             for n, (i, log) in enumerate(zip(idx_t, log_t, strict=True)))
    joy = (Record(TOPIC_JOY, "joy", int(log), script.start_ns + int(poll[i] * 1e9), n, "",
                  (axes[i], buttons[i].astype(np.int32)))
           for n, (i, log) in enumerate(zip(idx_j, log_j, strict=True)))
    yield from heapq.merge(twist, joy, key=lambda r: r.log_ns)
