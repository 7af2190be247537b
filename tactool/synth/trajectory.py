"""The scripted demonstration behind a synthetic episode: phases, joint trajectory, gripper and contact.

Everything is a function of time since the episode start, sampled on a dense 1 kHz grid (libfranka's rate)
and interpolated by the streams, so every sensor sees one consistent motion whatever its own clock.
Randomised per episode by `np.random.default_rng(seed + episode)`: start pose, object position and yaw,
phase durations, stroke count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tactool.core.kinematics import Q_HOME, matrix_from_rotvec, panda_fk
from tactool.synth.config import TASK_SPECS, SynthConfig, TaskSpec

F64 = npt.NDArray[np.float64]

DENSE_HZ = 1000
ROBOT_HZ = 50
GRIPPER_OPEN = 0.08  # Franka hand maximum width [m]
EPOCH_NS = 1_700_000_000_000_000_000  # Nov 2023; episodes follow each other with a pause between them
EPISODE_GAP_S = 30
STICK_HZ, STICK_SIGMA = 6.0, 0.6  # rate and log-spread of the stick-slip events in sustained contact
PHASES: tuple[str, ...] = ("approach", "contact", "sustained", "release", "retreat")


@dataclass(frozen=True)
class Phase:
    name: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class EpisodeTruth:
    """Ground truth of one episode at the robot state rate (ROBOT_HZ), times relative to `start_ns`."""

    episode: int
    task: str
    text: str
    start_ns: int
    seconds: float
    phases: tuple[Phase, ...]
    t_s: F64  # (N,)
    q: F64  # (N, 7)
    dq: F64  # (N, 7)
    ee: F64  # (N, 4, 4) panda_fk(q)
    gripper_width: F64  # (N,)
    contact: F64  # (N,) normal load on the fingertips, 0..1

    def phase_at(self, t_s: npt.ArrayLike) -> npt.NDArray[np.str_]:
        """Phase name at each time [s since start]; times past the end belong to the last phase."""
        t = np.asarray(t_s, dtype=np.float64)
        starts = np.array([p.start_s for p in self.phases])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.phases) - 1)
        return np.array([p.name for p in self.phases])[idx]


def _smooth(u: F64) -> F64:
    """Minimum-jerk profile 0 -> 1 on u in [0, 1] with zero velocity and acceleration at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def _rotvec(r: F64) -> F64:
    """Axis-angle vector of a 3x3 rotation (angle in [0, pi]). Not scipy's: the damped IK's joint trajectory,
    and so every synthetic log, moves by ~1e-10 rad with any other rounding of this formula."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:
        # Near pi the skew part vanishes: take the axis from the diagonal.
        axis = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        i = int(np.argmax(axis))
        for j in range(3):
            if j != i and r[i, j] + r[j, i] < 0:
                axis[j] = -axis[j]
        return axis / np.linalg.norm(axis) * angle
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2.0 * np.sin(angle))
    return w * angle


def _jacobian(q: F64) -> F64:
    """6x7 numerical Jacobian of (position, rotation vector) of the hand TCP."""
    t0 = panda_fk(q)
    jac = np.zeros((6, 7))
    h = 1e-6
    for i in range(7):
        dq = q.copy()
        dq[i] += h
        t1 = panda_fk(dq)
        jac[:3, i] = (t1[:3, 3] - t0[:3, 3]) / h
        jac[3:, i] = _rotvec(t1[:3, :3] @ t0[:3, :3].T) / h
    return jac


def _ik(seed: F64, target: F64, iters: int = 40) -> F64:
    """Damped least squares IK toward a 4x4 target, pulled gently to the seed (the arm is redundant)."""
    q = seed.copy()
    for _ in range(iters):
        t = panda_fk(q)
        err = np.concatenate([target[:3, 3] - t[:3, 3], _rotvec(target[:3, :3] @ t[:3, :3].T)])
        if np.linalg.norm(err) < 1e-6:
            break
        jac = _jacobian(q)
        step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
        null = np.eye(7) - np.linalg.pinv(jac) @ jac
        q = q + step + 0.05 * null @ (seed - q)
    return q


def _pose(pos: F64, yaw: float) -> F64:
    """Gripper pointing down (as at Q_HOME) rotated by `yaw` about the world z axis."""
    t = panda_fk(Q_HOME)
    t[:3, :3] = matrix_from_rotvec(np.array([0.0, 0.0, yaw])) @ t[:3, :3]
    t[:3, 3] = pos
    return t


CUE_STROKE_M = 0.08  # sideways travel of a cued object in sustained contact


@dataclass(frozen=True)
class Script:
    """The dense 1 kHz truth that all streams sample."""

    episode: int
    task: str
    spec: TaskSpec
    start_ns: int
    seconds: float
    phases: tuple[Phase, ...]
    t: F64  # (M,) seconds
    q: F64  # (M, 7)
    width: F64  # (M,)
    contact: F64  # (M,) normal load 0..1
    stroke_v: F64  # (M,) signed stroke velocity in sustained contact, peak 1 (drives tactile slip/shear)
    stick: F64  # (M,) stick-slip factor on the tactile slip (the object catches and lets go), median 1
    obj_xy: F64  # (2,) object position on the table [m]
    obj_yaw: float
    grasp_ns: int  # button 0 press
    release_ns: int  # button 1 press
    rng_seed: int
    cue: int = 0  # SynthConfig.cue: the hidden side (+1 / -1) that sets the tactile imprint and the motion

    def sample(self, arr: F64, t_s: npt.ArrayLike) -> F64:
        """Linear interpolation of a dense column (or each column of a 2-D array) at times [s]."""
        ts = np.asarray(t_s, dtype=np.float64)
        if arr.ndim == 1:
            return np.interp(ts, self.t, arr)
        return np.stack([np.interp(ts, self.t, arr[:, i]) for i in range(arr.shape[1])], axis=-1)


def build_script(cfg: SynthConfig, episode: int) -> Script:
    task = cfg.task_of(episode)
    spec = TASK_SPECS[task]
    rng = np.random.default_rng(cfg.seed + episode)
    secs = float(cfg.seconds)

    # Phase boundaries: the paper's peel episodes spend about half their time before contact.
    approach = secs * spec.approach * rng.uniform(0.85, 1.15)
    onset = min(0.45, 0.05 * secs) * rng.uniform(0.8, 1.2)
    hold = secs * spec.hold * rng.uniform(0.9, 1.1)
    release = min(0.4, 0.04 * secs) * rng.uniform(0.8, 1.2)
    cuts = np.cumsum([0.0, approach, onset, hold, release])
    cuts = np.minimum(cuts, secs * np.array([0.0, 0.6, 0.65, 0.93, 0.97]))
    bounds = [*cuts.tolist(), secs]
    phases = tuple(Phase(n, bounds[i], bounds[i + 1]) for i, n in enumerate(PHASES))

    t = np.arange(round(secs * DENSE_HZ) + 1, dtype=np.float64) / DENSE_HZ
    q_start = Q_HOME + rng.normal(0.0, 0.04, 7)
    obj_xy = np.array([0.52 + rng.uniform(-0.04, 0.04), rng.uniform(-0.08, 0.08)])
    yaw = float(rng.uniform(-0.35, 0.35))
    z_grasp = spec.height
    grasp = _pose(np.array([*obj_xy, z_grasp]), yaw)
    pre = _pose(np.array([*obj_xy, z_grasp + 0.09]), yaw)
    q_pre = _ik(q_start, pre)
    q_grasp = _ik(q_pre, grasp)
    jac_pinv = np.linalg.pinv(_jacobian(q_grasp)[:3])

    # Stroke cycles in multiples of one half, so the stroke ends at rest.
    cycles = max(0.5, round(2 * spec.strokes * rng.uniform(0.8, 1.2)) / 2)
    # The cue comes from its own generator, so the rest of the episode is the same with and without it.
    cue = int(np.random.default_rng([cfg.seed, episode, 7]).choice([-1, 1])) if cfg.cue else 0
    t_c, t_s0, t_s1, t_r1 = bounds[1], bounds[2], bounds[3], bounds[4]
    u = np.clip((t - t_s0) / max(t_s1 - t_s0, 1e-6), 0.0, 1.0)
    amp = np.array(spec.stroke) * rng.uniform(0.8, 1.2)
    if cue:  # half a cycle: one move sideways, to the cue's side, held to the end of contact
        cycles, amp = 0.5, np.array([0.0, CUE_STROKE_M * cue, 0.0])
    ang = 2 * np.pi * cycles * u
    rot = matrix_from_rotvec(np.array([0.0, 0.0, yaw]))
    offset = (amp @ rot.T)[None, :] * (0.5 * (1 - np.cos(ang)))[:, None]
    offset[:, 2] += spec.lift * _smooth(u)
    q_hold_end = q_grasp + jac_pinv @ offset[-1]
    q_retreat = _ik(q_hold_end, _pose(np.array([*obj_xy, z_grasp + 0.12]) + offset[-1], yaw))

    q = np.empty((len(t), 7))
    a_split = t_c * rng.uniform(0.55, 0.7)  # reach above the object, then descend slowly
    seg = [(0.0, a_split, q_start, q_pre), (a_split, t_c, q_pre, q_grasp)]
    for t0, t1, qa, qb in seg:
        m = (t >= t0) & (t <= t1)
        q[m] = qa + (qb - qa) * _smooth((t[m] - t0) / max(t1 - t0, 1e-6))[:, None]
    m = (t > t_c) & (t <= t_r1)
    q[m] = q_grasp + offset[m] @ jac_pinv.T
    m = t > t_r1
    q[m] = q_hold_end + (q_retreat - q_hold_end) * _smooth((t[m] - t_r1) / max(secs - t_r1, 1e-6))[:, None]
    # Teleoperation is never perfectly smooth: a slow hand tremor of a few tenths of a milliradian.
    tremor = np.cumsum(rng.normal(0.0, 1.0, (len(t) // 50 + 2, 7)), axis=0) * 2e-5
    q += np.stack([np.interp(t, np.arange(len(tremor)) / 50.0, tremor[:, i]) for i in range(7)],
                  axis=-1)

    stroke_v = np.sin(ang) * ((t > t_s0) & (t < t_s1))
    knots = rng.normal(0.0, 1.0, int(secs * STICK_HZ) + 2)
    stick = np.exp(STICK_SIGMA * np.interp(t * STICK_HZ, np.arange(len(knots)), knots))
    contact = np.interp(t, [t_c, t_s0], [0.0, 1.0]) * (t < t_s0) + (t >= t_s0)
    contact = _smooth(contact) * np.interp(t, [t_s1, t_r1], [1.0, 0.0])
    # Grip force is not constant while the operator pushes and pulls.
    contact *= 1.0 + 0.06 * np.sin(2 * np.pi * 0.7 * t + rng.uniform(0, 6.3)) * (contact > 0)
    if spec.grasp:
        closing = _smooth((t - t_c) / max(onset, 1e-3))
        opening = _smooth((t - t_s1) / max(release, 1e-3))
        width = GRIPPER_OPEN - (GRIPPER_OPEN - spec.object_width) * (closing - opening)
    else:
        width = np.full(len(t), spec.object_width)
    # Under load the fingers yield slightly.
    width = width - 0.0008 * contact
    start_ns = EPOCH_NS + episode * int((secs + EPISODE_GAP_S) * 1e9)
    return Script(episode=episode, task=task, spec=spec, start_ns=start_ns, seconds=secs, phases=phases, t=t,
                  q=q, width=width, contact=contact, stroke_v=stroke_v, stick=stick, obj_xy=obj_xy, obj_yaw=yaw,
                  grasp_ns=start_ns + int((t_c - 0.15) * 1e9), release_ns=start_ns + int((t_s1 - 0.1) * 1e9),
                  rng_seed=cfg.seed + episode, cue=cue)


def truth_from_script(s: Script) -> EpisodeTruth:
    t = np.arange(int(np.floor(s.seconds * ROBOT_HZ)) + 1, dtype=np.float64) / ROBOT_HZ
    q = s.sample(s.q, t)
    dq = np.gradient(s.q, s.t, axis=0)
    return EpisodeTruth(
        episode=s.episode, task=s.task, text=s.spec.text, start_ns=s.start_ns, seconds=s.seconds,
        phases=s.phases, t_s=t, q=q, dq=s.sample(dq, t), ee=np.stack([panda_fk(x) for x in q]),
        gripper_width=s.sample(s.width, t), contact=s.sample(s.contact, t),
    )
