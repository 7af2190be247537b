"""One stored size for every camera and tactile view (`convert --image-size`, `tactool curate resize`): stock
lerobot policies such as Diffusion Policy refuse datasets whose image features differ in shape."""

from __future__ import annotations

import re
from typing import Literal

import numpy as np
import numpy.typing as npt

Fit = Literal["pad", "crop"]
FITS: tuple[Fit, ...] = ("pad", "crop")
FIT_TEXT = {
    "pad": "scaled to fit inside HxW with the aspect ratio kept, centred, black borders",
    "crop": "scaled to cover HxW with the aspect ratio kept, centre crop",
}
_SIZE = re.compile(r"^\s*(\d+)\s*[xX×]\s*(\d+)\s*$")


def parse_size(text: str, option: str = "--image-size") -> tuple[int, int]:
    """'HxW' -> (H, W); ValueError with the expected form otherwise."""
    m = _SIZE.match(text)
    if m is None or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise ValueError(f"{option} {text!r}: expected HEIGHTxWIDTH with both at least 2, e.g. 240x320")
    return int(m.group(1)), int(m.group(2))


def fit_frame(frame: npt.NDArray[np.uint8], size: tuple[int, int], fit: Fit = "pad") -> npt.NDArray[np.uint8]:
    """An (h, w, C) frame at (H, W, C) as FIT_TEXT[fit] says; a frame already at (H, W) is returned as is."""
    import cv2

    th, tw = size
    h, w = frame.shape[:2]
    if (h, w) == (th, tw):
        return frame
    scale = min(th / h, tw / w) if fit == "pad" else max(th / h, tw / w)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    if fit == "pad":
        nh, nw = min(nh, th), min(nw, tw)
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR  # area averaging does not alias when shrinking
    small = np.asarray(cv2.resize(frame, (nw, nh), interpolation=interp)).reshape(nh, nw, *frame.shape[2:])
    if fit == "crop":
        y, x = (nh - th) // 2, (nw - tw) // 2
        return np.ascontiguousarray(small[y:y + th, x:x + tw])
    out = np.zeros((th, tw, *frame.shape[2:]), dtype=frame.dtype)
    y, x = (th - nh) // 2, (tw - nw) // 2
    out[y:y + nh, x:x + nw] = small
    return out
