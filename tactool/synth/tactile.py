"""Xense-like tactile gel images (rectified, 700x400 BGR at scale 1): gel shading, a marker grid, a sensor
noise floor, and a contact imprint that grows, slides, shears the markers and lets go.

What matters downstream is the frame-to-frame statistics (the Dream-Tac gate), set by `Calibration`. The
noise is sub-grey-level, which a uint8 frame cannot carry directly: each frame adds one grey level to a
random fraction of its values (dithered sub-level noise), and the illumination flicker is a global level
quantised to 1/16 grey applied as floor(shading + level), so pixels whose shading has a high fractional part
step up first. Both are cheap: the frames for each flicker level are cached, and the noise comes from a bank
of uniform fields thresholded per frame. Only the contact region is rendered in float.

`TaxelRenderer` is the other kind of fingertip: a magnetometer skin (AnySkin-like) whose 4 x 4 sensing points
each report the change of the magnetic field (x, y, z) from rest, driven by the same contact signals.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tactool.synth.trajectory import Script

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

FULL_W, FULL_H = 400, 700


@dataclass(frozen=True)
class Calibration:
    """Constants of the synthetic gel's frame statistics (grey levels and px are at scale 1).

    Tuned so that peel-cucumber matches the paper's Peel Cucumber numbers (median 1.73e-3, p90 6.08e-3,
    mean 2.73e-3, std 2.32e-3, gate time average 0.48-0.61). Measured on rosbag1 logs of seed 0, episodes
    0-2, 10 s each (884 steps), rho from the raw uint8 frames read back through rosbags' AnyReader, as
    tests/test_synth.py::test_calibration_peel_cucumber does:

        scale 1.0:  median 1.75e-3, p90 6.14e-3, mean 3.06e-3, std 2.11e-3, gate average 0.58-0.61
        scale 0.5:  median 1.75e-3, p90 6.41e-3, mean 3.09e-3, std 2.25e-3, gate average 0.56-0.59
        scale 0.25: median 1.70e-3, p90 6.17e-3, mean 3.02e-3, std 2.07e-3, gate average 0.56-0.61

    The noise floor is per pixel, so it does not depend on the scale; contact deltas vary by a few percent
    with it (marker and texture rendering at coarser pixels). Other tasks use the same gel with their own
    slip gain and surface relief, so their statistics differ by design. rho on frames resized to 224x224
    (the authors' code) averages the noise down and is lower before contact.
    """

    noise: float = 0.20  # mean fraction of values lifted by one grey level in a frame
    noise_swing: float = 0.35  # relative amplitude of the slow modulation of that fraction (LED driver)
    noise_hz: float = 0.8  # its frequency: the paper's "roughly periodic" gate before contact
    flicker: float = 0.05  # std of the global illumination level per frame [grey levels]
    shading: float = 80.0  # colour gain of the imprint's slopes [grey levels per unit slope x 100 px]
    darken: float = 25.0  # brightness lost at full load at the imprint centre [grey levels]
    texture: float = 40.0  # colour gain of the object's surface relief inside the imprint [grey levels]
    slip_px: float = 5.0  # texture slip per frame at peak stroke speed [px]
    chatter_px: float = 1.2  # mean texture slip per frame from vibration while loaded
    shear_px: float = 6.0  # marker shear at peak stroke speed [px]


CAL = Calibration()
FLICKER_LEVELS = 16
NOISE_BANK = 24  # independent noise fields; consecutive frames never use the same one
TEX_PERIOD = 384  # the surface texture is periodic with this period [px at scale 1]


@dataclass(frozen=True)
class _Gel:
    """One sensor's static look."""

    shade: F32  # (H, W, 3) gel shading without markers
    levels: list[U8]  # floor(shade with markers + k / FLICKER_LEVELS), k = 0..FLICKER_LEVELS-1
    markers: F64  # (M, 2) rest positions x, y [px]
    radius: float
    ink: tuple[float, float, float]  # marker colour, BGR
    centre: tuple[float, float]  # imprint centre at rest [px]
    axes: tuple[float, float]  # imprint semi-axes at full load [px]
    load: float  # this finger's share of the grip
    mirror: float  # +1 left and thumb, -1 right: the object moves the other way across the facing gel


def noise_bank(h: int, w: int, rng: np.random.Generator) -> list[U8]:
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(NOISE_BANK)]


def frame_size(scale: float) -> tuple[int, int]:
    """(width, height) of the tactile frames at `scale`."""
    return max(16, round(FULL_W * scale)), max(16, round(FULL_H * scale))


CUE_OFFSET = 0.25  # a cued object's ridge presses this fraction of the gel height above or below its centre


class TactileRenderer:
    """Renders one finger's gel at any time of a script; `frame` must be called in increasing time."""

    def __init__(self, script: Script, side: str, scale: float, rng: np.random.Generator,
                 bank: list[U8]) -> None:
        self.script = script
        self.s = scale
        self.w, self.h = frame_size(scale)
        self.rng = rng
        self.bank = bank
        self.gel = _make_gel(self.w, self.h, scale, side, script.task, rng)
        self.tex_gx, self.tex_gy, self.period = _make_texture(scale, script.task, rng)
        self.phase = float(rng.uniform(0.0, 2 * np.pi))
        self._last = -1
        self.xs = np.arange(self.w, dtype=np.float32)
        self.ys = np.arange(self.h, dtype=np.float32)
        self.unit = 100.0 * scale / 8.0  # Sobel (ksize 3) gives 8x the slope per px; slopes are per 100 px
        t, spec = script.t, script.spec
        loaded = np.clip(script.contact / 0.2, 0.0, 1.0)
        # Slip of the object's surface across the gel [px]: follows the stroke (with stick-slip), plus a
        # chatter of incommensurate tones whose frame-to-frame step averages about chatter_px.
        drift = np.cumsum(script.stroke_v * script.stick) * (CAL.slip_px * scale * spec.slide * 30.0 / 1000.0)
        amp = CAL.chatter_px * scale / (1.16 * np.sqrt(3.0))
        ch = sum(amp * np.sin(2 * np.pi * f * t + self.phase * (i + 1))
                 for i, f in enumerate((7.3, 11.1, 13.7)))
        ch2 = sum(amp * np.cos(2 * np.pi * f * t + self.phase * (i + 2)) for i, f in enumerate((8.9, 12.3)))
        self.slip = np.stack([0.35 * drift * self.gel.mirror + 0.6 * ch2 * loaded, drift + ch * loaded], -1)

    def frame(self, t_s: float) -> U8:
        sc = self.script
        level = int(np.clip(round(8 + self.rng.normal(0.0, CAL.flicker) * FLICKER_LEVELS), 0,
                            FLICKER_LEVELS - 1))
        img = self.gel.levels[level].copy()
        load = float(np.interp(t_s, sc.t, sc.contact)) * self.gel.load
        if load > 0.005:
            self._imprint(img, t_s, load, level / FLICKER_LEVELS)
        frac = CAL.noise * (1.0 + CAL.noise_swing * np.sin(2 * np.pi * CAL.noise_hz * t_s + self.phase))
        k = int(self.rng.integers(len(self.bank) - 1))
        k = k + 1 if self._last >= 0 and k >= self._last else k
        self._last = k
        _, noise = cv2.threshold(self.bank[k], round(frac * 256) - 1, 1, cv2.THRESH_BINARY_INV)
        cv2.add(img, noise, dst=img)
        return img

    def _imprint(self, img: U8, t_s: float, load: float, flick: float) -> None:
        g, s, sc = self.gel, self.s, self.script
        v = float(np.interp(t_s, sc.t, sc.stroke_v))
        slip = (float(np.interp(t_s, sc.t, self.slip[:, 0])), float(np.interp(t_s, sc.t, self.slip[:, 1])))
        shear = (0.35 * g.mirror * CAL.shear_px * s * sc.spec.slide * v, CAL.shear_px * s * sc.spec.slide * v)
        cx, cy = g.centre[0] + 0.3 * shear[0], g.centre[1] + 0.3 * shear[1] + sc.cue * CUE_OFFSET * self.h
        ax, ay = g.axes[0] * load ** 0.5, g.axes[1] * load ** 0.5
        # The region holds the footprint, which is also where markers move, plus a marker's reach.
        mx, my = ax + abs(shear[0]) + 2 * g.radius + 2, ay + abs(shear[1]) + 2 * g.radius + 2
        x0, x1 = max(0, int(cx - mx)), min(self.w, int(cx + mx) + 1)
        y0, y1 = max(0, int(cy - my)), min(self.h, int(cy + my) + 1)
        if x1 - x0 < 4 or y1 - y0 < 4:
            return
        pw, ph = x1 - x0, y1 - y0
        dx = (self.xs[x0:x1] - cx) * (1.0 / ax)
        dy = (self.ys[y0:y1] - cy) * (1.0 / ay)
        c = np.maximum(1.0 - dy[:, None] ** 2 - dx[None, :] ** 2, 0.0, dtype=np.float32)
        height = c * c * np.float32(load)  # smooth rim, flat-ish centre
        gx = cv2.Sobel(height, cv2.CV_32F, 1, 0, ksize=3, scale=self.unit)
        gy = cv2.Sobel(height, cv2.CV_32F, 0, 1, ksize=3, scale=self.unit)
        centre = ((x0 + x1 - 1) / 2 + slip[0]) % self.period + self.period, \
                 ((y0 + y1 - 1) / 2 + slip[1]) % self.period + self.period
        tgx = cv2.multiply(cv2.getRectSubPix(self.tex_gx, (pw, ph), centre), height)
        tgy = cv2.multiply(cv2.getRectSubPix(self.tex_gy, (pw, ph), centre), height)
        # Photometric-stereo-like colouring: each LED colour brightens the slopes facing it.
        sx = cv2.addWeighted(gx, CAL.shading, tgx, CAL.texture, 0.0)
        sy = cv2.addWeighted(gy, CAL.shading, tgy, CAL.texture, 0.0)
        dark = height * np.float32(-CAL.darken)
        delta = cv2.merge([sx + dark, sy + dark, cv2.addWeighted(sx, -0.7, sy, -0.7, 0.0) + dark])
        patch = cv2.add(g.shade[y0:y1, x0:x1], delta)
        roi: U8 = np.asarray(cv2.convertScaleAbs(patch, alpha=1.0, beta=flick - 0.5))  # floor(patch + flick)
        px, py = _displaced(g.markers, x0, y0, x1, y1, g.radius, cx, cy, ax, ay, shear, load)
        _draw_dots(roi, px - x0, py - y0, g.radius, g.ink)
        img[y0:y1, x0:x1] = roi


def _displaced(m: F64, x0: int, y0: int, x1: int, y1: int, radius: float, cx: float, cy: float, ax: float,
               ay: float, shear: tuple[float, float], load: float) -> tuple[F64, F64]:
    """The markers reaching into a region, displaced with the gel surface: sheared with the object and
    pushed outward by the load, both fading to zero at the rim of the footprint."""
    reach = 2 * radius
    p = m[(m[:, 0] > x0 - reach) & (m[:, 0] < x1 + reach) & (m[:, 1] > y0 - reach) & (m[:, 1] < y1 + reach)]
    dx, dy = (p[:, 0] - cx) / ax, (p[:, 1] - cy) / ay
    w = np.clip(1.0 - dx * dx - dy * dy, 0.0, 1.0) ** 2
    push = 0.03 * load * w
    return p[:, 0] + w * shear[0] + push * dx * ax, p[:, 1] + w * shear[1] + push * dy * ay


def _draw_dots(img: U8, xs: F64, ys: F64, radius: float, ink: tuple[float, float, float]) -> None:
    # cv2 draws with 4 fractional bits (shift=4): markers move smoothly by sub-pixel steps.
    r = max(1, round(radius * 16))
    for x, y in zip(np.rint(xs * 16).astype(int).tolist(), np.rint(ys * 16).astype(int).tolist(), strict=True):
        cv2.circle(img, (x, y), r, ink, -1, cv2.LINE_AA, 4)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> F32:
    out = cv2.GaussianBlur(rng.normal(0.0, 1.0, shape).astype(np.float32), (0, 0), sigma)
    return np.asarray(out / max(float(out.std()), 1e-6), dtype=np.float32)


def _make_gel(w: int, h: int, s: float, side: str, task: str, rng: np.random.Generator) -> _Gel:
    left = side == "left"
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    u, v = xx / w - 0.5, yy / h - 0.5
    base = np.array([178.0, 184.0, 192.0] if left else [184.0, 181.0, 187.0]) + rng.uniform(-4, 4, 3)
    vignette = 1.0 - 0.35 * (u * u + 0.6 * v * v)
    shade: F32 = np.empty((h, w, 3), np.float32)
    # Side-lit gel: blue from one edge, red from the other, green from the top.
    shade[..., 0] = (base[0] + 22.0 * u) * vignette
    shade[..., 1] = (base[1] - 14.0 * v) * vignette
    shade[..., 2] = (base[2] - 20.0 * u) * vignette
    shade += 3.0 * _smooth_noise(rng, (h, w), 40.0 * s)[..., None]
    shade += 0.8 * rng.normal(0.0, 1.0, (h, w, 3)).astype(np.float32)  # static gel grain
    spacing = 36.0 * s
    gx, gy = np.meshgrid(np.arange(spacing * rng.uniform(0.4, 0.6), w, spacing),
                         np.arange(spacing * rng.uniform(0.4, 0.6), h, spacing))
    markers = np.stack([gx.ravel(), gy.ravel()], -1) + rng.normal(0.0, 0.6 * s, (gx.size, 2))
    radius = 4.2 * s
    ink = (52.0 + rng.uniform(-4, 4), 50.0 + rng.uniform(-4, 4), 58.0 + rng.uniform(-4, 4))
    shade = np.clip(shade, 0.0, 250.0)
    levels: list[U8] = []
    for k in range(FLICKER_LEVELS):
        lv: U8 = np.asarray(cv2.convertScaleAbs(shade, alpha=1.0, beta=k / FLICKER_LEVELS - 0.5))
        _draw_dots(lv, markers[:, 0], markers[:, 1], radius, ink)
        levels.append(lv)
    centre = (w * rng.uniform(0.42, 0.58), h * rng.uniform(0.42, 0.58))
    _, _, fx, fy = _SURFACE[task]
    axes = (w * fx * rng.uniform(0.26, 0.32), h * fy * rng.uniform(0.24, 0.30))
    thumb = side == "thumb"  # a third finger: it presses less than the two that grip
    load = 1.0 if left else float(rng.uniform(0.7, 0.85) if thumb else rng.uniform(0.85, 0.95))
    return _Gel(shade=shade, levels=levels, markers=markers, radius=radius, ink=ink, centre=centre, axes=axes,
                load=load, mirror=1.0 if left or thumb else -1.0)


# Per object: correlation length [px at scale 1] and x stretch of the surface relief, and the footprint's
# size relative to the cucumber's (x, y): a USB plug is small, a tile or an eraser flat and wide.
_SURFACE: dict[str, tuple[float, float, float, float]] = {
    "peel-cucumber": (8.0, 1.0, 1.0, 1.0), "cut-banana": (6.0, 3.0, 0.8, 1.1),
    "insert-usb": (2.0, 6.0, 0.45, 0.35), "play-mahjong": (8.0, 1.0, 0.9, 0.6),
    "pick-baguette": (4.0, 1.5, 1.15, 1.1), "clean-whiteboard": (1.5, 1.0, 1.2, 1.25),
}


def _make_texture(s: float, task: str, rng: np.random.Generator) -> tuple[F32, F32, int]:
    """Slopes (x, y) of a periodic surface relief, tiled twice so any window inside wraps seamlessly."""
    n = max(32, round(TEX_PERIOD * s))
    corr, stretch, _, _ = _SURFACE[task]
    f = np.fft.fftfreq(n)
    fy, fx = np.meshgrid(f, f, indexing="ij")
    sig = max(corr * s, 0.7)
    spectrum = np.exp(-2 * (np.pi * sig) ** 2 * ((fx * stretch) ** 2 + fy ** 2))
    relief = np.fft.ifft2(np.fft.fft2(rng.normal(0.0, 1.0, (n, n))) * spectrum).real
    relief = (relief / max(float(relief.std()), 1e-9)).astype(np.float32)
    gx = (np.roll(relief, -1, 1) - np.roll(relief, 1, 1)) * 0.5
    gy = (np.roll(relief, -1, 0) - np.roll(relief, 1, 0)) * 0.5
    norm = max(float(np.hypot(gx, gy).mean()), 1e-9)
    tiled = [np.tile(a / norm, (3, 3)).astype(np.float32) for a in (gx, gy)]
    return tiled[0], tiled[1], n


TAXEL_SHAPE = (4, 4, 3)  # sensing points (rows, columns) x field axes (x, y, z)


@dataclass(frozen=True)
class TaxelCalibration:
    """Constants of the synthetic magnetometer skin, in mT of field change from the rest reading."""

    noise: float = 0.004  # per reading and axis (the magnetometers' noise floor)
    drift: float = 0.002  # std of the slow baseline wander over an episode (temperature)
    press: float = 0.9  # |z| change under the contact's centre at full load
    spread: float = 0.25  # x / y change of the elastomer pushed outward by the load, at one pitch away
    shear: float = 0.35  # x / y change at peak stroke speed and full load (the skin dragged by the object)
    sigma: float = 1.1  # the contact's extent [sensing-point pitches]


TAXEL = TaxelCalibration()


class TaxelRenderer:
    """One finger's magnetometer skin; `frame(t)` returns a (4, 4, 3) float32 array and must be called in
    increasing time. Out of contact it reads its noise and a slow drift; in contact the z field under the
    imprint grows with the load (as the image renderer's imprint) and x / y follow the stroke's slip."""

    def __init__(self, script: Script, side: str, rng: np.random.Generator) -> None:
        self.script = script
        self.rng = rng
        self.load = 1.0 if side == "left" else float(rng.uniform(0.7, 0.85) if side == "thumb"
                                                     else rng.uniform(0.85, 0.95))
        self.mirror = -1.0 if side == "right" else 1.0
        rows, cols, _ = TAXEL_SHAPE
        # The contact's centre on the grid; a cued object's ridge presses toward one end, as on the gel.
        cy = rng.uniform(1.2, 1.8) + script.cue * CUE_OFFSET * rows
        cx = rng.uniform(1.2, 1.8)
        yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float64)
        self.dx, self.dy = xx - cx, yy - cy
        self.weight = np.exp(-(self.dx ** 2 + self.dy ** 2) / (2 * TAXEL.sigma ** 2))
        self.gain = rng.uniform(0.85, 1.15, TAXEL_SHAPE)  # each magnet and chip differs a little
        self.baseline = rng.normal(0.0, TAXEL.drift, TAXEL_SHAPE)
        self.drift_phase = rng.uniform(0.0, 2 * np.pi, TAXEL_SHAPE)
        # The same slip signal as the gel's surface texture (stroke with stick-slip), normalised to peak 1.
        self.slip = script.stroke_v * script.stick

    def frame(self, t_s: float) -> F32:
        sc = self.script
        load = float(np.interp(t_s, sc.t, sc.contact)) * self.load
        slip = float(np.interp(t_s, sc.t, self.slip)) * sc.spec.slide
        w = self.weight * load
        field = np.empty(TAXEL_SHAPE)
        field[..., 0] = TAXEL.spread * w * self.dx + 0.35 * self.mirror * TAXEL.shear * slip * w
        field[..., 1] = TAXEL.spread * w * self.dy + TAXEL.shear * slip * w
        field[..., 2] = -TAXEL.press * w
        wander = self.baseline * np.sin(2 * np.pi * 0.05 * t_s + self.drift_phase)
        out = field * self.gain + wander + self.rng.normal(0.0, TAXEL.noise, TAXEL_SHAPE)
        return out.astype(np.float32)
