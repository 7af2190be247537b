"""`tactool gate calibrate`: m and s of the gate from a sensor's quiescent frames.

The paper fixes (m, s) = (0.002, 0.001) for its Xense sensors. Another sensor, camera or codec has another
noise floor, and the same constants then read noise as contact. At rest rho is the noise floor, so:

    m = median(rho_rest) + n_sigma * sigma_rest,   s = sigma_rest,   sigma = 1.4826 * MAD(rho_rest)

With the paper's k = 4 a frame at the noise median gets g ~ g_min and one n_sigma = 2 sigmas above it the
sigmoid's midpoint, so about 2% of Gaussian rest frames open the gate. Rest frames are the user's (marked
frame ranges) or found by a robust rule: starting from the quietest quarter of the frames, keep every frame
up to median + 3 sigma of the kept ones until that set stops changing; it grows over the noise floor (small,
dense) and stops at the contact events (large).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.gate import GateParams, gate

F64 = npt.NDArray[np.float64]
MAD_TO_SIGMA = 1.4826
MIN_SIGMA = 1e-6  # identical frames (a frozen stream) have MAD 0; keep s positive


@dataclass(frozen=True)
class RestSpec:
    """Frames [first, last] of an episode that the user marks as at rest."""

    episode_index: int
    first: int
    last: int

    @classmethod
    def parse(cls, text: str) -> RestSpec:
        """'EP:FIRST-LAST', e.g. '3:0-45'."""
        try:
            ep, span = text.split(":")
            first, last = span.split("-")
            spec = cls(int(ep), int(first), int(last))
        except ValueError as err:
            raise ValueError(f"--rest {text!r}: expected EPISODE:FIRST-LAST, e.g. 3:0-45") from err
        if spec.first > spec.last or spec.first < 0:
            raise ValueError(f"--rest {text!r}: FIRST must be >= 0 and <= LAST")
        return spec


def robust_rest(rho: F64, clip_sigmas: float = 3.0, seed_quantile: float = 25.0,
                max_iter: int = 100) -> npt.NDArray[np.bool_]:
    """Mask of the frames the clipping rule keeps as the noise floor.

    The iteration starts from the quietest quarter of the frames, not from all of them: in a recording that
    is mostly contact (GelSight's press/slide demos) the median is a contact value, and clipping down from
    it would call contact rest. From below it grows over the noise floor and stops at the gap to contact."""
    r = np.asarray(rho, dtype=np.float64)
    keep = r <= np.percentile(r, seed_quantile)
    for _ in range(max_iter):
        sub = r[keep]
        med = np.median(sub)
        sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(sub - med))), MIN_SIGMA)
        new = r <= med + clip_sigmas * sigma
        if np.array_equal(new, keep) or new.sum() < 3:
            break
        keep = new
    return keep


PAPER = GateParams()


def estimate(rest_rho: F64, base: GateParams = PAPER, n_sigma: float = 2.0) -> GateParams:
    r = np.asarray(rest_rho, dtype=np.float64)
    if r.size < 3:
        raise ValueError(f"{r.size} rest frames: at least 3 are needed to estimate m and s")
    med = float(np.median(r))
    sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(r - med))), MIN_SIGMA)
    return GateParams(m=med + n_sigma * sigma, s=sigma, k=base.k, eps=base.eps, g_min=base.g_min, g_max=base.g_max)


def calibrate(episodes: dict[int, F64], rest: list[RestSpec] | None = None, base: GateParams = PAPER,
              n_sigma: float = 2.0) -> dict[str, Any]:
    """episode_index -> rho (T,) of every frame. Returns the calibration report (params beside the paper's,
    the share of frames with g > 0.5 under both, over all frames t >= 1 and over the rest frames)."""
    idx = sorted(episodes)
    if not idx:
        raise ValueError("no episodes to calibrate on")
    rho = np.concatenate([episodes[i][1:] for i in idx])
    if rest:
        mask_parts = []
        for i in idx:
            m = np.zeros(len(episodes[i]), dtype=bool)
            for spec in rest:
                if spec.episode_index == i:
                    if spec.last >= len(m):
                        raise ValueError(f"--rest {i}:{spec.first}-{spec.last}: episode {i} has {len(m)} frames")
                    m[max(spec.first, 1):spec.last + 1] = True  # t >= 1: rho_0 = 0 is not a measurement
            mask_parts.append(m[1:])
        unknown = {s.episode_index for s in rest} - set(idx)
        if unknown:
            raise ValueError(f"--rest names episodes {sorted(unknown)} that the dataset does not have")
        mask = np.concatenate(mask_parts)
        method = "marked rest frames"
    else:
        mask = robust_rest(rho)
        method = "robust rule: clipping at median + 3 sigma (sigma = 1.4826 MAD), grown from the quietest quarter"
    params = estimate(rho[mask], base, n_sigma)

    def share(p: GateParams, sel: npt.NDArray[np.bool_] | None = None) -> float:
        r = rho if sel is None else rho[sel]
        return float(np.mean(gate(r, p) > 0.5)) if r.size else float("nan")

    rest_r = rho[mask]
    return {
        "params": params.to_dict(),
        "paper": base.to_dict(),
        "calibration": {"method": method, "n_sigma": n_sigma, "rest_frames": int(mask.sum()),
                        "frames": int(rho.size), "episodes": len(idx),
                        "rest_rho_median": float(np.median(rest_r)),
                        "rest_rho_sigma": float(MAD_TO_SIGMA * np.median(np.abs(rest_r - np.median(rest_r))))},
        "above_half": {"paper": {"all": share(base), "rest": share(base, mask), "active": share(base, ~mask)},
                       "calibrated": {"all": share(params), "rest": share(params, mask),
                                      "active": share(params, ~mask)}},
        "rho": {"median": float(np.median(rho)), "p90": float(np.percentile(rho, 90))},
    }
