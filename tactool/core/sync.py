"""Multi-rate streams -> one fixed-rate grid: nearest frame for images, interpolation for proprioception,
hold for teleop; with per-frame skew and drop/duplicate/gap accounting. numpy, and scipy's Rotation for the
end-effector orientation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

NS = 1_000_000_000
StampPolicy = Literal["auto", "header", "log"]


@dataclass(frozen=True)
class SyncSettings:
    fps: int = 30
    image_tolerance_ms: float = 25.0  # a frame farther than this from its grid time counts as a gap
    stamp_policy: StampPolicy = "auto"
    max_header_offset_ms: float = 500.0  # header stamps farther than this from log time are not sane
    start_ns: int | None = None  # grid start (default: when every required stream has started)

    def to_dict(self) -> dict[str, object]:
        return {"fps": self.fps, "image_tolerance_ms": self.image_tolerance_ms,
                "stamp_policy": self.stamp_policy, "max_header_offset_ms": self.max_header_offset_ms}


@dataclass(frozen=True)
class StreamTimes:
    times_ns: npt.NDArray[np.int64]  # chosen time of each message, in log order
    source: Literal["header", "log"]
    reason: str  # why that source was chosen


def choose_times(log_ns: npt.NDArray[np.int64], header_ns: npt.NDArray[np.int64],
                 settings: SyncSettings) -> StreamTimes:
    """Header stamps when every one is set (non-zero) and within max_header_offset of log time."""
    if settings.stamp_policy == "log" or len(header_ns) == 0:
        return StreamTimes(log_ns, "log", "policy" if settings.stamp_policy == "log" else "no header")
    unset = int(np.count_nonzero(header_ns <= 0))
    offset = np.abs(header_ns - log_ns)
    insane = int(np.count_nonzero(offset > settings.max_header_offset_ms * 1e6))
    if settings.stamp_policy == "header":
        if unset:
            raise ValueError(f"{unset} header stamps are unset (0) but --stamps header was requested")
        return StreamTimes(header_ns, "header", "policy")
    if unset:
        return StreamTimes(log_ns, "log", f"{unset} header stamps unset")
    if insane:
        return StreamTimes(log_ns, "log", f"{insane} header stamps > {settings.max_header_offset_ms:g} ms "
                                          "from log time")
    return StreamTimes(header_ns, "header", "header stamps set and sane")


def make_grid(starts_ns: list[int], ends_ns: list[int], settings: SyncSettings) -> npt.NDArray[np.int64]:
    """Grid from the latest stream start to the earliest stream end, at settings.fps."""
    start = max(starts_ns) if settings.start_ns is None else settings.start_ns
    end = min(ends_ns)
    if end < start:
        return np.zeros(0, dtype=np.int64)
    n = ((end - start + 1) * settings.fps - 1) // NS + 1  # grid instants floor(i * NS / fps) <= end
    return start + (np.arange(n, dtype=np.int64) * NS) // settings.fps


@dataclass
class NearestResult:
    msg_index: npt.NDArray[np.int64]  # (N,) index into the stream's messages for each grid frame
    skew_ns: npt.NDArray[np.int64]  # (N,) chosen message time - grid time
    gaps: list[tuple[int, float]] = field(default_factory=list)  # (grid frame, |skew| ms) beyond tolerance
    duplicated: int = 0  # grid frames that repeat the previous frame's message
    unused: int = 0  # messages inside the grid span that no grid frame uses
    dropped: int = 0  # frames missing from the stream, estimated from its inter-frame gaps
    out_of_order: int = 0  # messages whose time is earlier than the previous one's
    same_time: int = 0  # messages stamped with the same time as the one before (a repeated stamp)


def nearest(times_ns: npt.NDArray[np.int64], grid_ns: npt.NDArray[np.int64],
            settings: SyncSettings) -> NearestResult:
    order = np.argsort(times_ns, kind="stable")
    st = times_ns[order]
    pos = np.searchsorted(st, grid_ns)
    lo = np.clip(pos - 1, 0, len(st) - 1)
    hi = np.clip(pos, 0, len(st) - 1)
    pick = np.where(np.abs(st[hi] - grid_ns) < np.abs(grid_ns - st[lo]), hi, lo)
    msg_index = order[pick].astype(np.int64)
    skew = (st[pick] - grid_ns).astype(np.int64)
    tol = settings.image_tolerance_ms * 1e6
    gaps = [(int(i), float(abs(skew[i])) / 1e6) for i in np.flatnonzero(np.abs(skew) > tol)]
    duplicated = int(np.count_nonzero(pick[1:] == pick[:-1])) if len(pick) > 1 else 0
    inside = (st >= grid_ns[0] - tol) & (st <= grid_ns[-1] + tol) if len(grid_ns) else np.zeros(0, bool)
    unused = int(np.count_nonzero(inside)) - len(np.unique(pick))
    period = NS / settings.fps
    d = np.diff(st)
    dropped = int(np.sum(np.maximum(np.rint(d[d > 1.5 * period] / period) - 1, 0))) if len(d) else 0
    out_of_order = int(np.count_nonzero(np.diff(times_ns) < 0))
    same_time = int(np.count_nonzero(d == 0))
    return NearestResult(msg_index, skew, gaps, duplicated, max(unused, 0), dropped, out_of_order, same_time)


def interpolate(times_ns: npt.NDArray[np.int64], values: npt.NDArray[np.float64],
                grid_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Linear interpolation of (M, D) samples onto the grid; held constant beyond the ends."""
    order = np.argsort(times_ns, kind="stable")
    t = times_ns[order].astype(np.float64)
    v = values[order]
    g = grid_ns.astype(np.float64)
    return np.stack([np.interp(g, t, v[:, j]) for j in range(v.shape[1])], axis=1)


def hold(times_ns: npt.NDArray[np.int64], values: npt.NDArray[np.float64], grid_ns: npt.NDArray[np.int64],
         default: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Last sample at or before each grid time (`default` before the first): for on-change teleop topics."""
    order = np.argsort(times_ns, kind="stable")
    t = times_ns[order]
    v = values[order]
    idx = np.searchsorted(t, grid_ns, side="right") - 1
    out = np.repeat(default[None, :], len(grid_ns), axis=0).astype(np.float64)
    ok = idx >= 0
    out[ok] = v[idx[ok]]
    return out


def interpolate_rotations(times_ns: npt.NDArray[np.int64], rotations: Rotation,
                          grid_ns: npt.NDArray[np.int64]) -> Rotation:
    """Slerp of M rotations onto the grid (held beyond the ends) -> N rotations.

    scipy's Slerp wants strictly increasing times, which a log's stamps need not be: the grid time's segment is
    chosen here as `interpolate` chooses it, and each segment is slerped as Slerp does, r0 * exp(u log(r0^-1 r1))
    (the shorter way round)."""
    from scipy.spatial.transform import Rotation

    order = np.argsort(times_ns, kind="stable")
    t = times_ns[order]
    r = rotations[order]
    if len(t) < 2:
        return r[np.zeros(len(grid_ns), dtype=np.intp)]
    hi = np.clip(np.searchsorted(t, grid_ns, side="right"), 1, len(t) - 1)
    lo = hi - 1
    span = (t[hi] - t[lo]).astype(np.float64)
    u = np.clip(np.where(span > 0, (grid_ns - t[lo]) / np.where(span > 0, span, 1), 0.0), 0.0, 1.0)
    r0 = r[lo]
    return r0 * Rotation.from_rotvec((r0.inv() * r[hi]).as_rotvec() * u[:, None])


def unwrapped_rotvecs(rotations: Rotation) -> npt.NDArray[np.float64]:
    """N rotations -> (N, 3) rotation vectors, unwrapped so consecutive vectors stay close (a flip between +pi
    and -pi about the same axis would look like a huge jump to a policy): each is moved by a whole turn along
    its own axis when that brings it nearer the one before."""
    out = rotations.as_rotvec()  # angles in [0, pi]
    angle = np.linalg.norm(out, axis=1)
    turns = 2 * np.pi * np.array([-1.0, 0.0, 1.0])[:, None]
    for i in range(1, len(out)):
        if angle[i] <= 2e-12:  # no axis to turn about
            continue
        cands = out[i] + turns * (out[i] / angle[i])
        out[i] = cands[int(np.argmin(np.linalg.norm(cands - out[i - 1], axis=1)))]
    return out


def window_mean(times_ns: npt.NDArray[np.int64], values: npt.NDArray[np.float64], grid_ns: npt.NDArray[np.int64],
                period_ns: int) -> npt.NDArray[np.float64]:
    """(M, D) samples -> (N, D): at each grid time t the mean of the samples in (t - period, t], for streams
    faster than the grid (a 1 kHz force/torque sensor: every sample counts, none is picked); where that window
    is empty (a slower stream), linear interpolation."""
    order = np.argsort(times_ns, kind="stable")
    t, v = times_ns[order], values[order]
    csum = np.vstack([np.zeros((1, v.shape[1])), np.cumsum(v, axis=0)])
    hi = np.searchsorted(t, grid_ns, side="right")
    lo = np.searchsorted(t, grid_ns - period_ns, side="right")
    n = (hi - lo)[:, None]
    mean = (csum[hi] - csum[lo]) / np.maximum(n, 1)
    return np.where(n > 0, mean, interpolate(times_ns, values, grid_ns))
