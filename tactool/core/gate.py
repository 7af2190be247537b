"""The Dream-Tac tactile event strength rho_t and contact gate g_t (paper Eqs. casa_delta/rho/gate).

Pure numpy, no I/O. `GateState` computes rho online, one frame pair at a time, so conversion can stream.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.roles import TACTILE_PREFIX


@dataclass(frozen=True)
class GateParams:
    """The paper's constants; m and s can be calibrated per sensor."""

    m: float = 0.002
    s: float = 0.001
    k: float = 4.0
    eps: float = 1e-6
    g_min: float = 0.15
    g_max: float = 1.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GateParams:
        """The inverse of to_dict; ValueError for an unknown key or a value that is not a number."""
        return cls(**number_fields(cls, d))


def number_fields(cls: type, d: Mapping[str, Any]) -> dict[str, float]:
    """`d` checked against the fields of the dataclass `cls`, every value as float."""
    names = {f.name for f in fields(cls)}
    if unknown := sorted(set(d) - names):
        raise ValueError(f"unknown key(s) {', '.join(map(repr, unknown))}")
    if bad := [k for k, v in d.items() if isinstance(v, bool) or not isinstance(v, int | float)]:
        raise ValueError(f"{', '.join(bad)} not a number")
    return {k: float(v) for k, v in d.items()}


def frame_delta(prev: npt.NDArray[np.uint8], cur: npt.NDArray[np.uint8]) -> float:
    """Mean over pixels and channels of |cur - prev| / 255 for two uint8 frames of equal shape."""
    if prev.shape != cur.shape:
        raise ValueError(f"tactile frames differ in shape: {prev.shape} vs {cur.shape}")
    if prev.dtype != np.uint8 or cur.dtype != np.uint8:
        raise ValueError("tactile frames must be uint8")
    # The L1 norm of the difference is the sum of |cur - prev| over pixels and channels, computed by OpenCV
    # in one SIMD pass without a temporary (10x faster than numpy's absdiff + widening sum); exact in float64
    # for any frame below 2^53 / 255 subpixels.
    import cv2

    return float(cv2.norm(prev, cur, cv2.NORM_L1)) / (prev.size * 255.0)


HOLD_MAX = 3
REPEAT_RULE: dict[str, Any] = {
    "rule": "hold", "max_steps": HOLD_MAX,
    "text": "a grid step whose tactile frame repeats the previous step's (the sensor delivered no new frame: "
            "slower than the grid, or a dropped frame) holds that view's last measured delta, for up to "
            f"{HOLD_MAX} steps in a row; a longer stall reads 0",
}


TAXEL_SCALE = 1.0


def array_delta(prev: npt.NDArray[Any], cur: npt.NDArray[Any], scale: float = TAXEL_SCALE) -> float:
    """delta of a non-image tactile sensor (taxel grid, magnetometer skin): mean |cur - prev| / scale, in the
    sensor's own units (scale 1): the paper's m and s, made for 8-bit images, do not carry over, so its gate
    constants come from `tactool gate calibrate` (the image formula's 255 is the same kind of scale)."""
    if prev.shape != cur.shape:
        raise ValueError(f"tactile arrays differ in shape: {prev.shape} vs {cur.shape}")
    return float(np.abs(cur.astype(np.float64) - prev.astype(np.float64)).mean()) / scale


def deltas(frames: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    """(T,H,W,C) uint8 -> (T,) delta_t with delta_0 = 0 and the repeat rule (REPEAT_RULE)."""
    state = GateState()
    return np.array([state.delta("view", f) for f in frames], dtype=np.float64)


def gate(rho: npt.ArrayLike, params: GateParams = GateParams()) -> npt.NDArray[np.float64]:
    """g = g_min + (g_max - g_min) * sigmoid(clip(k (rho - m) / (s + eps), -30, 30))."""
    r = np.asarray(rho, dtype=np.float64)
    z = np.clip(params.k * (r - params.m) / (params.s + params.eps), -30.0, 30.0)
    return params.g_min + (params.g_max - params.g_min) / (1.0 + np.exp(-z))


def rho_from_deltas(delta_left: npt.ArrayLike, delta_right: npt.ArrayLike) -> npt.NDArray[np.float64]:
    return np.maximum(np.asarray(delta_left, dtype=np.float64), np.asarray(delta_right, dtype=np.float64))


class GateState:
    """Online rho/gate over an episode: feed the left and right frame of each grid step in order.

    `resize` (e.g. 224) computes delta on frames resized to resize x resize, as the authors' code does;
    None computes on the raw frames.

    A frame identical to the view's previous one is a repeat, not a measurement: a sensor slower than the
    grid (a 25 Hz GelSight Mini on a 30 Hz grid repeats one frame in six) or a dropped frame. Its delta of 0
    would close the gate in the middle of a contact, so the view's last measured delta is held instead
    (REPEAT_RULE). A real sensor's noise makes two of its frames never bit-identical; lossy video, whose
    repeats differ by codec noise, falls outside the rule.
    """

    def __init__(self, params: GateParams = GateParams(), resize: int | None = None) -> None:
        self.params = params
        self.resize = resize
        self._prev: dict[str, npt.NDArray[np.uint8]] = {}
        self._last: dict[str, float] = {}  # per view: the last measured delta
        self._repeats: dict[str, int] = {}  # per view: repeated frames in a row

    def _prep(self, frame: npt.NDArray[Any]) -> npt.NDArray[Any]:
        if self.resize is None or frame.dtype != np.uint8:
            return frame
        import cv2

        return np.asarray(cv2.resize(frame, (self.resize, self.resize), interpolation=cv2.INTER_AREA))

    def delta(self, side: str, frame: npt.NDArray[Any] | None) -> float:
        """delta of `side` against its previous frame; 0 for the first frame (or when the side is absent)."""
        if frame is None:
            return 0.0
        cur = self._prep(frame)
        prev = self._prev.get(side)
        self._prev[side] = cur
        if prev is None:
            return 0.0
        d = frame_delta(prev, cur) if cur.dtype == np.uint8 else array_delta(prev, cur)
        if d == 0.0:  # the same frame again (the L1 norm is 0 only for identical frames)
            n = self._repeats[side] = self._repeats.get(side, 0) + 1
            return self._last.get(side, 0.0) if n <= HOLD_MAX else 0.0
        self._repeats[side] = 0
        self._last[side] = d
        return d

    def step(self, left: npt.NDArray[np.uint8] | None,
             right: npt.NDArray[np.uint8] | None) -> tuple[float, float, float, float]:
        """-> (delta_left, delta_right, rho, g) for this step of a two-sensor rig."""
        (dl, dr), rho, g = self.step_views({"left": left, "right": right})
        return dl, dr, rho, g

    def step_views(self, frames: Mapping[str, npt.NDArray[Any] | None]
                   ) -> tuple[tuple[float, ...], float, float]:
        """-> (delta per view in the order of `frames`, rho = their max, g) for this step; rho = 0 without
        a view."""
        ds = tuple(self.delta(name, f) for name, f in frames.items())
        rho = max(ds, default=0.0)
        return ds, rho, float(gate(rho, self.params))


@dataclass
class Gated:
    """One grid frame with its contact gate: delta per tactile view, rho (their max) and g."""

    images: dict[str, npt.NDArray[Any]]  # feature key -> (H, W, 3) uint8 RGB; a taxel view's float32 values
    delta: tuple[float, ...]  # one per tactile view, in the frame's order
    rho: float
    gate: float


@dataclass
class GateStage:
    """The gate as a stage of a frame stream: rho online from the raw frames (GateState), the CPU time it
    took counted apart (CPU time of the consuming thread: wall time would count the waits for the GIL that
    video encoder threads hold in turn)."""

    params: GateParams = field(default_factory=GateParams)
    resize: int | None = None
    seconds: float = 0.0

    def __call__(self, frames: Iterable[dict[str, npt.NDArray[np.uint8]]],
                 arrays: Mapping[str, tuple[npt.NDArray[np.float32], Any]] | None = None) -> Iterator[Gated]:
        """`arrays`: the non-image tactile views, feature key -> ((N, *shape) values on the grid, ...); their
        values join each frame (after the image views) and the gate."""
        state = GateState(self.params, self.resize)
        for k, fr in enumerate(frames):
            if arrays:
                fr = {**fr, **{key: v[0][k] for key, v in arrays.items()}}
            t0 = time.thread_time()
            ds, r, g = state.step_views({key: v for key, v in fr.items() if key.startswith(TACTILE_PREFIX)})
            self.seconds += time.thread_time() - t0
            yield Gated(fr, ds, r, g)
