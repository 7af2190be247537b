"""The RealSense views of a tabletop scene that follows the end effector.

Third person: a fixed pinhole camera in front of the table; the background (wall, table, floor) is ray-cast
once per episode and the arm, hand and task object are drawn on a copy per frame. Further fixed cameras
(`view`) are the same renderer at another pose. Wrist: a camera on the hand looking down along the gripper;
the table is a plane, so its view is a homography of a cached top-down table map (with the object baked in
while it lies on the table), and the fingers are drawn on top. A second arm (`Arm`) is drawn in the fixed
views and has its own wrist view (`arm_wrist`). Frames are RGB.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tactool.core.kinematics import panda_fk
from tactool.synth.trajectory import Script

U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]

FULL_W, FULL_H = 640, 480
FX_FULL = 615.0  # D435i colour focal length at 640x480 [px]
TABLE_X, TABLE_Y = (-0.30, 1.05), (-0.75, 0.75)  # table top extent, z = 0, robot base at the origin
MAP_X, MAP_Y = (-0.30, 1.05), (-0.75, 0.75)  # extent of the top-down table map
MAP_RES_FULL = 0.0015  # its resolution at scale 1 [m/px]


def frame_size(scale: float) -> tuple[int, int]:
    return max(16, round(FULL_W * scale)), max(12, round(FULL_H * scale))


def _intrinsics(w: int, h: int) -> F64:
    f = FX_FULL * w / FULL_W
    return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])


def _look_at(eye: F64, target: F64) -> F64:
    """World -> camera rotation (rows: right, down, forward)."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(fwd, right), fwd])


def _wood(x: F64, y: F64, rng_phase: float) -> F64:
    """Table colour (BGR) at table coordinates: light wood with grain along x."""
    grain = 0.5 + 0.5 * np.sin(90.0 * y + 4.0 * np.sin(7.0 * x + rng_phase) + 2.0 * np.sin(23.0 * y))
    base = np.array([118.0, 158.0, 196.0])
    return base[None] * (0.9 + 0.1 * grain)[..., None]


def _object_corners(length: float, width: float, xy: F64, yaw: float, z: float) -> F64:
    c, s = np.cos(yaw), np.sin(yaw)
    pts = np.array([[-length / 2, -width / 2], [length / 2, -width / 2], [length / 2, width / 2],
                    [-length / 2, width / 2]])
    rot = pts @ np.array([[c, s], [-s, c]])
    return np.column_stack([rot + xy, np.full(4, z)])


@dataclass(frozen=True)
class Arm:
    """A further Panda in the scene: its base pose in the world, joint positions and gripper width over time
    [s since the episode start]."""

    base: F64  # (4, 4) base -> world
    q: Callable[[float], F64]
    width: Callable[[float], float]

    def ee(self, t_s: float) -> F64:
        return self.base @ panda_fk(self.q(t_s))


@dataclass(frozen=True)
class _View:
    """A fixed camera: its position, world -> camera rotation and the ray-cast static background."""

    eye: F64
    rot: F64
    background: U8


class SceneRenderer:
    """The camera views of one episode; `third_person(t)`, `wrist(t)` and the renderers `view` and
    `arm_wrist` make return (H, W, 3) RGB uint8."""

    def __init__(self, script: Script, scale: float, rng: np.random.Generator, arms: tuple[Arm, ...] = ()) -> None:
        self.script = script
        self.arms = arms
        self.w, self.h = frame_size(scale)
        self.k = _intrinsics(self.w, self.h)
        self.scale = scale
        self.res = MAP_RES_FULL / scale
        self.phase = float(rng.uniform(0.0, 6.0))
        self.eye = np.array([1.55, 0.62 + rng.uniform(-0.02, 0.02), 0.85])
        self.rot = _look_at(self.eye, np.array([0.35, 0.0, 0.18]))
        self.background = self._cast_background(self.eye, self.rot)
        self.main = _View(self.eye, self.rot, self.background)
        spec = script.spec
        self.colour = tuple(float(c) for c in spec.colour)
        c_idx = min(int(script.phases[1].start_s * 1000), len(script.t) - 1)
        r_idx = min(int(script.phases[4].start_s * 1000), len(script.t) - 1)
        self.ee_grasp = panda_fk(script.q[c_idx])[:3, 3]
        self.release_xy = script.obj_xy + panda_fk(script.q[r_idx])[:2, 3] - self.ee_grasp[:2]
        self.wood = self._wood_map()
        self.maps = {"before": self._table_map(script.obj_xy), "held": self._table_map(None),
                     "after": self._table_map(self.release_xy if spec.grasp else script.obj_xy)}
        # Camera on the hand: 6 cm off the gripper axis, looking down along it, tilted toward the fingers.
        self.hand_cam = np.eye(4)
        self.hand_cam[:3, 3] = [0.06, 0.0, -0.11]
        tilt = np.deg2rad(20.0)
        fwd = np.array([-np.sin(tilt), 0.0, np.cos(tilt)])  # tilted toward the fingers
        right = np.array([0.0, 1.0, 0.0])
        self.hand_cam[:3, :3] = np.column_stack([right, np.cross(fwd, right), fwd])
        res = self.res
        self.map_px = np.array([[res, 0.0, MAP_X[0]], [0.0, res, MAP_Y[0]], [0.0, 0.0, 1.0]])

    # -- geometry -------------------------------------------------------------------------------------------
    def _project(self, pts: F64, view: _View | None = None) -> tuple[F64, F64]:
        eye, rot = (self.eye, self.rot) if view is None else (view.eye, view.rot)
        pc = (pts - eye) @ rot.T
        z = np.maximum(pc[:, 2], 1e-3)
        return np.column_stack([self.k[0, 0] * pc[:, 0] / z + self.k[0, 2],
                                self.k[1, 1] * pc[:, 1] / z + self.k[1, 2]]), z

    def _cast_background(self, eye: F64, rot: F64) -> U8:
        v, u = np.mgrid[0:self.h, 0:self.w].astype(np.float64)
        rays = np.stack([(u - self.k[0, 2]) / self.k[0, 0], (v - self.k[1, 2]) / self.k[1, 1],
                         np.ones_like(u)], -1) @ rot
        out = np.empty((self.h, self.w, 3))
        # Wall behind the robot (x = -0.6), lit from above.
        out[:] = np.array([205.0, 210.0, 214.0]) * (0.85 + 0.15 * np.clip(1.0 - v / self.h, 0, 1))[..., None]
        with np.errstate(divide="ignore", invalid="ignore"):
            s_floor = (-0.75 - eye[2]) / rays[..., 2]
            fx = eye[0] + s_floor * rays[..., 0]
            floor = (s_floor > 0) & (fx > -0.6)
            out[floor] = [92.0, 96.0, 100.0]
            s_tab = -eye[2] / rays[..., 2]
            tx, ty = eye[0] + s_tab * rays[..., 0], eye[1] + s_tab * rays[..., 1]
        table = ((s_tab > 0) & (tx > TABLE_X[0]) & (tx < TABLE_X[1]) & (ty > TABLE_Y[0]) & (ty < TABLE_Y[1]))
        out[table] = _wood(tx[table], ty[table], self.phase)
        img = np.clip(out, 0, 255).astype(np.uint8)
        view = _View(eye, rot, img)
        # Robot base: a dark pedestal at the origin (and one under each further arm).
        pedestal = np.array([[0.0, -0.1, 0.0], [0.0, 0.1, 0.0], [0.0, 0.1, 0.3], [0.0, -0.1, 0.3]])
        for offset in [None, *(arm.base[:3, 3] for arm in self.arms)]:
            base, _ = self._project(pedestal if offset is None else pedestal + offset, view)
            cv2.fillConvexPoly(img, np.round(base).astype(np.int32), (215, 215, 210), cv2.LINE_AA)
        return img

    def _wood_map(self) -> U8:
        res = self.res
        nx, ny = round((MAP_X[1] - MAP_X[0]) / res), round((MAP_Y[1] - MAP_Y[0]) / res)
        y, x = np.mgrid[0:ny, 0:nx].astype(np.float32)
        return np.clip(_wood(MAP_X[0] + x * res, MAP_Y[0] + y * res, self.phase), 0, 255).astype(np.uint8)

    def _table_map(self, obj_xy: F64 | None) -> U8:
        res = self.res
        img = self.wood.copy()
        if obj_xy is not None:
            spec = self.script.spec
            c = _object_corners(*spec.size, obj_xy, self.script.obj_yaw, 0.0)[:, :2]
            px = np.round(((c - [MAP_X[0], MAP_Y[0]]) / res) * 16).astype(np.int32)
            cv2.fillConvexPoly(img, px, self.script.spec.colour, cv2.LINE_AA, 4)
            centre = tuple(int(v) for v in px.mean(axis=0))
            axes = (round(spec.size[0] / res * 8), round(spec.size[1] / res * 8))
            deg = float(np.rad2deg(self.script.obj_yaw))
            shade = tuple(min(255, int(ch * 1.25) + 10) for ch in spec.colour)
            cv2.ellipse(img, centre, (axes[0] // 2, axes[1] // 3), deg, 0, 360, shade, -1, cv2.LINE_AA, 4)
        return img

    def _ee(self, t_s: float) -> F64:
        return panda_fk(self.script.sample(self.script.q, t_s))

    def _object_state(self, t_s: float, ee: F64) -> tuple[str, F64, float]:
        """Where the object is: ("before" | "held" | "after", xy, height above the table)."""
        sc = self.script
        held = sc.spec.grasp and sc.phases[2].start_s <= t_s < sc.phases[4].start_s
        if held:
            return "held", sc.obj_xy + ee[:2, 3] - self.ee_grasp[:2], max(0.0, ee[2, 3] - self.ee_grasp[2])
        if t_s >= sc.phases[4].start_s:
            return "after", self.release_xy if sc.spec.grasp else sc.obj_xy, 0.0
        return "before", sc.obj_xy, 0.0

    # -- views ----------------------------------------------------------------------------------------------
    def third_person(self, t_s: float) -> U8:
        return self._fixed(self.main, t_s)

    def view(self, eye: F64, target: F64) -> Callable[[float], U8]:
        """A renderer for a further fixed camera at `eye` looking at `target` (world, m)."""
        rot = _look_at(eye, target)
        v = _View(eye, rot, self._cast_background(eye, rot))
        return lambda t_s: self._fixed(v, t_s)

    def arm_wrist(self, arm: Arm) -> Callable[[float], U8]:
        """A renderer for the camera on a further arm's hand (it holds nothing)."""
        def render(t_s: float) -> U8:
            state, _, _ = self._object_state(t_s, self._ee(t_s))
            return self._hand_view(arm.ee(t_s), arm.width(t_s), state, holding=False)

        return render

    def _fixed(self, view: _View, t_s: float) -> U8:
        ee = self._ee(t_s)
        width = float(np.interp(t_s, self.script.t, self.script.width))
        img = view.background.copy()
        _, xy, lift = self._object_state(t_s, ee)
        spec = self.script.spec
        corners = _object_corners(*spec.size, xy, self.script.obj_yaw, lift + 0.5 * spec.height)
        poly, _ = self._project(corners, view)
        cv2.fillConvexPoly(img, np.round(poly * 16).astype(np.int32), spec.colour, cv2.LINE_AA, 4)
        self._draw_arm(img, view, ee, width, None)
        for arm in self.arms:
            self._draw_arm(img, view, arm.ee(t_s), arm.width(t_s), arm.base[:3, 3])
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)

    def _draw_arm(self, img: U8, view: _View, ee: F64, width: float, base: F64 | None) -> None:
        # The arm as three links (shoulder, elbow above the midpoint, wrist above the hand) and the hand.
        p = ee[:3, 3]
        z_axis = ee[:3, 2]
        wrist = p - 0.21 * z_axis
        root = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.333]]) + (0.0 if base is None else base)
        elbow = 0.5 * (root[1] + wrist) + np.array([-0.05, 0.0, 0.28])
        pts = np.array([root[0], root[1], elbow, wrist, p - 0.1 * z_axis])
        px, depth = self._project(pts, view)
        thick = [max(1, round(self.k[0, 0] * r / d)) for r, d in zip((0.07, 0.06, 0.055, 0.045), depth[1:],
                                                                         strict=True)]
        q = np.round(px * 16).astype(np.int32)
        for i in range(4):
            cv2.line(img, tuple(q[i]), tuple(q[i + 1]), (238, 238, 235), thick[i], cv2.LINE_AA, 4)
        y_axis = ee[:3, 1]
        fingers = np.array([p - 0.1 * z_axis + s * (width / 2 + 0.01) * y_axis for s in (-1, 1)]
                           + [p + s * (width / 2 + 0.01) * y_axis for s in (-1, 1)])
        fq, fd = self._project(fingers, view)
        fq16 = np.round(fq * 16).astype(np.int32)
        fw = max(1, round(self.k[0, 0] * 0.018 / float(fd.mean())))
        for i in range(2):
            cv2.line(img, tuple(fq16[i]), tuple(fq16[i + 2]), (60, 60, 64), fw, cv2.LINE_AA, 4)

    def wrist(self, t_s: float) -> U8:
        ee = self._ee(t_s)
        width = float(np.interp(t_s, self.script.t, self.script.width))
        state, _, _ = self._object_state(t_s, ee)
        return self._hand_view(ee, width, state, holding=state == "held")

    def _hand_view(self, ee: F64, width: float, state: str, holding: bool) -> U8:
        cam = ee @ self.hand_cam  # camera -> world
        world_to_cam = np.linalg.inv(cam)
        # Homography of the plane z = 0: map px -> world (x, y, 0, 1) -> camera -> image.
        plane = world_to_cam[:3][:, [0, 1, 3]]
        h = self.k @ plane @ self.map_px
        img = cv2.warpPerspective(self.maps[state], h, (self.w, self.h), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=(92, 96, 100))
        depth = float(max(cam[2, 3], 0.05))
        img = cv2.convertScaleAbs(img, alpha=float(np.clip(0.75 + 0.6 * depth, 0.8, 1.05)))
        # Fingers at the bottom of the view, their gap following the gripper width.
        w, hgt = self.w, self.h
        gap = width / 0.08 * 0.32 * w
        fw = 0.12 * w
        if holding:
            ow = int(0.5 * gap + 0.06 * w)
            cv2.rectangle(img, (int(w / 2 - ow), int(0.62 * hgt)), (int(w / 2 + ow), hgt), self.colour, -1)
        for sgn in (-1, 1):
            x_in = w / 2 + sgn * gap / 2
            x_out = x_in + sgn * fw
            poly = np.array([[x_in, 0.66 * hgt], [x_out, 0.62 * hgt], [x_out, hgt], [x_in, hgt]])
            cv2.fillConvexPoly(img, np.round(poly * 16).astype(np.int32), (48, 48, 52), cv2.LINE_AA, 4)
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)
