"""One episode as container-neutral records in log-time order; images are rendered lazily as they are due.

Each sensor is a generator in its own time order; `heapq.merge` interleaves them by log time, so at most one
frame per stream is alive at a time. Per-stream random generators are keyed by (seed + episode, stream), so a
stream's content does not depend on the container format or on the other streams. Which streams there are is
the config's rig (tactool.synth.rigs); without one, the standard rig's.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator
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
    TOPIC_TASK,
    TOPIC_TWIST,
    V_MAX,
    W_MAX,
    FrankaSample,
    Joints,
    Record,
)
from tactool.synth import rigs, tactile, timing
from tactool.synth.config import SynthConfig
from tactool.synth.rigs import Rig
from tactool.synth.scene import Arm, SceneRenderer
from tactool.synth.trajectory import Script

F64 = npt.NDArray[np.float64]
Render = Callable[[float], Any]


def _rng(script: Script, stream: int) -> np.random.Generator:
    return np.random.default_rng([script.rng_seed, stream])


def records(script: Script, scale: float, compressed: bool, drop_rate: float,
            rig: Rig | None = None) -> Iterator[Record]:
    """All messages of an episode, in log-time order."""
    yield Record(TOPIC_TASK, "task", script.start_ns, script.start_ns, 0, "", script.spec.text)
    yield from heapq.merge(*device_streams(script, scale, compressed, drop_rate, rig).values(),
                           key=lambda r: r.log_ns)


def standard_rig(compressed: bool) -> Rig:
    return rigs.rig_of(SynthConfig(compressed=compressed))


def device_streams(script: Script, scale: float, compressed: bool, drop_rate: float,
                   rig: Rig | None = None) -> dict[str, Iterator[Record]]:
    """Each device's messages, in its own log-time order, by device. The standard rig's: third_person,
    wrist, tactile_left, tactile_right, robot (franka state and joint states), gripper, spacemouse (twist and
    joy). Other rigs (`rig`, whose `compressed` then applies): each camera by its name, tactile_<name>, ft;
    arm6: robot (joint states), robot_target, gripper; bimanual: left_arm, right_arm, left_arm_target,
    right_arm_target."""
    rig = standard_rig(compressed) if rig is None else rig
    secs, start = script.seconds, script.start_ns
    right_arm = rigs.RightArm.of(script, _rng(script, rigs.RIGHT_ARM_KEY)) if rig.robot == "bimanual" else None
    arms = () if right_arm is None else (Arm(right_arm.base, right_arm.q, right_arm.width),)
    scene = SceneRenderer(script, scale, _rng(script, 1), arms)
    streams: dict[str, Iterator[Record]] = {}
    camera_clock = timing.at(timing.CAMERA, rig.camera_hz)
    for cam in rig.cameras:
        render = _view(scene, cam.name, script, arms)
        times = timing.stream_times(camera_clock, secs, start, drop_rate, _rng(script, cam.times_key))
        streams[cam.name] = _camera(cam.topic, cam.frame_id, render, times, rig.compressed)
    if rig.taxel:
        clock = timing.at(timing.TAXEL, rig.tactile_hz)
        for tac in rig.tactile:
            skin = tactile.TaxelRenderer(script, tac.name, _rng(script, tac.render_key))
            times = timing.stream_times(clock, secs, start, drop_rate, _rng(script, tac.times_key))
            streams[f"tactile_{tac.name}"] = _arrays(tac.topic, skin.frame, times)
    else:
        w, h = tactile.frame_size(scale)
        bank = tactile.noise_bank(h, w, _rng(script, 2))
        gels = [tactile.TactileRenderer(script, tac.name, scale, _rng(script, tac.render_key), bank)
                for tac in rig.tactile]
        clock = timing.at(timing.TACTILE, rig.tactile_hz)
        for tac, gel in zip(rig.tactile, gels, strict=True):
            times = timing.stream_times(clock, secs, start, drop_rate, _rng(script, tac.times_key))
            streams[f"tactile_{tac.name}"] = _images(tac.topic, tac.frame_id, gel.frame, times, "bgr8")
    if rig.robot == "panda":
        robot = timing.stream_times(timing.ROBOT, secs, start, 0.0, _rng(script, 14))
        streams["robot"] = _robot(script, robot, _rng(script, 15))
        grip = timing.stream_times(timing.GRIPPER, secs, start, 0.0, _rng(script, 16))
        streams["gripper"] = _gripper(script, grip)
        streams["spacemouse"] = _spacenav(script, _rng(script, 17))
    elif rig.robot == "arm6":
        streams.update(_arm6_streams(script))
    else:
        assert right_arm is not None
        streams.update(_bimanual_streams(script, right_arm))
    if rig.ft_hz is not None:
        times_key, noise_key = rigs.FT_KEYS
        times = timing.stream_times(timing.at(timing.FT, rig.ft_hz), secs, start, 0.0, _rng(script, times_key))
        streams["ft"] = _wrench(script, times, _rng(script, noise_key))
    return streams


def _view(scene: SceneRenderer, name: str, script: Script, arms: tuple[Arm, ...]) -> Render:
    """The renderer of camera `name`: the further fixed cameras look at the workspace from the robot's right
    (side) and from above (top), each placed with a little jitter of its own."""
    if name == "third_person":
        return scene.third_person
    if name in ("wrist", "left_wrist"):
        return scene.wrist
    if name == "right_wrist":
        return scene.arm_wrist(arms[0])
    rng = _rng(script, rigs.VIEW_KEYS[name])
    if name == "side":
        eye = np.array([0.50 + rng.uniform(-0.03, 0.03), -1.35 + rng.uniform(-0.03, 0.03), 0.62])
        return scene.view(eye, np.array([0.45, 0.0, 0.12]))
    eye = np.array([0.70 + rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 1.45])
    return scene.view(eye, np.array([0.45, 0.0, 0.0]))


def _arrays(topic: str, render: Render, times: timing.StreamTimes) -> Iterator[Record]:
    # Float32MultiArray has no header: the log time is the only stamp.
    for i, (t, log) in enumerate(zip(times.capture_s, times.log_ns, strict=True)):
        yield Record(topic, "array", int(log), 0, i, "", render(float(t)))


def _images(topic: str, frame_id: str, render: Render, times: timing.StreamTimes,
            encoding: str) -> Iterator[Record]:
    for i, (t, hdr, log) in enumerate(zip(times.capture_s, times.header_ns, times.log_ns, strict=True)):
        yield Record(topic, "image", int(log), int(hdr), i, frame_id, render(float(t)), encoding)


def _camera(topic: str, frame_id: str, render: Render, times: timing.StreamTimes,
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


# -- other rigs' devices --------------------------------------------------------------------------------------

FT_NORMAL_N = 12.0  # normal force at full contact load [N]
FT_FRICTION = 0.45  # shear / normal force while sliding
FT_SLIDE_MS = 0.02  # sliding speed at which friction saturates [m/s]
FT_LEVER_M = 0.11  # sensor to fingertip contact along the tool axis [m]
FT_NOISE = (0.06, 0.003)  # std of force [N] and torque [Nm] readings


def _wrench(script: Script, times: timing.StreamTimes, rng: np.random.Generator) -> Iterator[Record]:
    """The wrist force/torque sensor: the object pushes back along the tool while pressed and drags against
    the hand's motion while stroked (friction opposing the hand's velocity), in the sensor frame (the hand's
    axes at contact); torques from the lever to the fingertips."""
    t = times.capture_s
    grid = np.arange(0.0, script.seconds + 0.01, 0.01)  # the hand's path at 100 Hz: cheap at any F/T rate
    pos = np.array([panda_fk(q)[:3, 3] for q in script.sample(script.q, grid)])
    vel = np.gradient(pos, grid, axis=0) if len(grid) > 1 else np.zeros_like(pos)
    v = np.stack([np.interp(t, grid, vel[:, i]) for i in range(3)], -1)
    normal = FT_NORMAL_N * script.sample(script.contact, t)
    speed = np.linalg.norm(v[:, :2], axis=1)
    drag = FT_FRICTION * normal * np.tanh(speed / FT_SLIDE_MS)
    f_world = np.zeros((len(t), 3))
    f_world[:, :2] = -v[:, :2] / np.maximum(speed, 1e-9)[:, None] * drag[:, None]
    f_world[:, 2] = normal  # the object pushes the hand up
    c_idx = min(int(script.phases[1].start_s * 1000), len(script.t) - 1)
    rot = panda_fk(script.q[c_idx])[:3, :3]  # the hand's orientation in contact
    force = f_world @ rot  # world -> sensor frame: R^T f for each row
    torque = np.cross(np.array([0.0, 0.0, FT_LEVER_M]), force)
    wrench = np.hstack([force + rng.normal(0.0, FT_NOISE[0], force.shape),
                        torque + rng.normal(0.0, FT_NOISE[1], torque.shape)])
    for i in range(len(t)):
        yield Record(rigs.TOPIC_FT, "wrench", int(times.log_ns[i]), int(times.header_ns[i]), i, rigs.FT_FRAME,
                     wrench[i].copy())


def _ee_path(script: Script, t_s: F64) -> F64:
    return np.stack([panda_fk(q) for q in script.sample(script.q, t_s)]) if len(t_s) else np.zeros((0, 4, 4))


def _arm6_streams(script: Script) -> dict[str, Iterator[Record]]:
    """The 6-axis arm's joint states (tracking the script's hand path), the commanded targets (the path a
    little ahead: the controller lags its command) and its one-joint gripper."""
    secs, start = script.seconds, script.start_ns
    times_key, noise_key, target_key, grip_key = rigs.ARM6_KEYS
    state = timing.stream_times(timing.ROBOT, secs, start, 0.0, _rng(script, times_key))
    target = timing.stream_times(timing.TARGET, secs, start, 0.0, _rng(script, target_key))
    grip = timing.stream_times(timing.GRIPPER, secs, start, 0.0, _rng(script, grip_key))
    return {"robot": _arm6_state(script, state, _rng(script, noise_key)),
            "robot_target": _arm6_target(script, target),
            "gripper": _arm6_gripper(script, grip)}


TARGET_LEAD_S = 0.03  # how far the command runs ahead of the measured joints


def _arm6_state(script: Script, times: timing.StreamTimes, rng: np.random.Generator) -> Iterator[Record]:
    t = times.capture_s
    q = rigs.arm6_q(_ee_path(script, t)) + rng.normal(0.0, 2e-5, (len(t), 6))
    dq = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
    tau = rigs.arm6_effort(q, script.sample(script.contact, t)) + rng.normal(0.0, 0.05, q.shape)
    for i in range(len(t)):
        js = Joints(rigs.ARM6_JOINTS, q[i], dq[i], tau[i])
        yield Record(rigs.TOPIC_ARM6, "joints", int(times.log_ns[i]), int(times.header_ns[i]), i, "", js)


def _arm6_target(script: Script, times: timing.StreamTimes) -> Iterator[Record]:
    t = times.capture_s + TARGET_LEAD_S
    q = rigs.arm6_q(_ee_path(script, t))
    dq = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
    for i in range(len(t)):
        js = Joints(rigs.ARM6_JOINTS, q[i], dq[i], np.zeros(0))
        yield Record(rigs.TOPIC_ARM6_TARGET, "joints", int(times.log_ns[i]), int(times.header_ns[i]), i, "", js)


def _arm6_gripper(script: Script, times: timing.StreamTimes) -> Iterator[Record]:
    width = script.sample(script.width, times.capture_s)
    vel = script.sample(np.gradient(script.width, script.t), times.capture_s)
    force = -20.0 * script.sample(script.contact, times.capture_s) * float(script.spec.grasp)
    for i in range(len(width)):
        js = Joints(rigs.ARM6_GRIPPER_JOINTS, width[i:i + 1], vel[i:i + 1], force[i:i + 1])
        yield Record(rigs.TOPIC_ARM6_GRIPPER, "joints", int(times.log_ns[i]), int(times.header_ns[i]), i, "", js)


def _bimanual_streams(script: Script, right: rigs.RightArm) -> dict[str, Iterator[Record]]:
    """Two Panda arms as JointState (7 joints and 2 fingers each) and their commanded targets: the left
    does the task (the script's motion), the right its mirror image (rigs.RightArm)."""
    secs, start = script.seconds, script.start_ns
    out: dict[str, Iterator[Record]] = {}
    for side in rigs.ARMS:
        times_key, noise_key, target_key = rigs.BIMANUAL_KEYS[side]
        state = timing.stream_times(timing.ROBOT, secs, start, 0.0, _rng(script, times_key))
        out[f"{side}_arm"] = _arm_state(script, side, right, state, _rng(script, noise_key))
    for side in rigs.ARMS:
        _, _, target_key = rigs.BIMANUAL_KEYS[side]
        target = timing.stream_times(timing.TARGET, secs, start, 0.0, _rng(script, target_key))
        out[f"{side}_arm_target"] = _arm_target(script, side, right, target)
    return out


def _arm_motion(script: Script, side: str, right: rigs.RightArm, t: F64) -> tuple[F64, F64]:
    """Joint positions (N, 7) and gripper width (N,) of one bimanual arm."""
    if side == "left":
        return script.sample(script.q, t), script.sample(script.width, t)
    return right.q_at(t), right.width_at(t)


def _arm_state(script: Script, side: str, right: rigs.RightArm, times: timing.StreamTimes,
               rng: np.random.Generator) -> Iterator[Record]:
    t = times.capture_s
    q, width = _arm_motion(script, side, right, t)
    q = q + rng.normal(0.0, 2e-6, q.shape)
    pos = np.hstack([q, np.repeat(width[:, None] / 2, 2, axis=1)])
    vel = np.gradient(pos, t, axis=0) if len(t) > 1 else np.zeros_like(pos)
    grip = -20.0 * script.sample(script.contact, t) * float(side == "left" and script.spec.grasp)
    effort = np.hstack([np.stack([_gravity(x) for x in q]) if len(q) else np.zeros((0, 7)),
                        np.repeat(grip[:, None] / 2, 2, axis=1)]) + rng.normal(0.0, 0.05, pos.shape)
    names, topic = rigs.arm_joints(side), rigs.arm_topic(side)
    for i in range(len(t)):
        yield Record(topic, "joints", int(times.log_ns[i]), int(times.header_ns[i]), i, "",
                     Joints(names, pos[i], vel[i], effort[i]))


def _arm_target(script: Script, side: str, right: rigs.RightArm, times: timing.StreamTimes) -> Iterator[Record]:
    t = times.capture_s + TARGET_LEAD_S
    q, width = _arm_motion(script, side, right, t)
    pos = np.hstack([q, np.repeat(width[:, None] / 2, 2, axis=1)])
    vel = np.gradient(pos, t, axis=0) if len(t) > 1 else np.zeros_like(pos)
    names, topic = rigs.arm_joints(side), rigs.arm_target_topic(side)
    for i in range(len(t)):
        yield Record(topic, "joints", int(times.log_ns[i]), int(times.header_ns[i]), i, "",
                     Joints(names, pos[i], vel[i], np.zeros(0)))
