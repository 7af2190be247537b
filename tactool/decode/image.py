"""sensor_msgs Image / CompressedImage -> (H, W, 3) uint8 RGB.

Works on any message object with the ROS field names (rosbags and mcap_ros2 objects alike); `data` may be a
numpy array, bytes or a list. Sizes are checked before anything is allocated, so a damaged header cannot make
us reserve gigabytes.
"""

from __future__ import annotations

import re
import struct
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tactool.decode.types import ImageMeta

MAX_SIDE = 16384  # larger than any camera or tactile sensor; beyond it the header is damaged

# encoding -> (bytes per pixel, conversion); None means the bytes already are RGB.
_RAW: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
    "8uc1": (1, cv2.COLOR_GRAY2RGB),
    "8uc3": (3, cv2.COLOR_BGR2RGB),  # cv_bridge convention: 8UC3 is BGR
    "8uc4": (4, cv2.COLOR_BGRA2RGB),
    "yuv422": (2, cv2.COLOR_YUV2RGB_UYVY),  # ROS "yuv422" is UYVY
    "uyvy": (2, cv2.COLOR_YUV2RGB_UYVY),
    "yuv422_yuy2": (2, cv2.COLOR_YUV2RGB_YUY2),
    "yuyv": (2, cv2.COLOR_YUV2RGB_YUY2),
}
RAW_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3", "8UC4", "yuv422", "yuv422_yuy2")
COMPRESSED_FORMATS = ("jpeg", "png")

Image = npt.NDArray[np.uint8]


def as_bytes(data: Any) -> npt.NDArray[np.uint8]:
    """A flat uint8 view of a message's `data` field, whatever container the deserialiser chose."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 else data.astype(np.uint8).reshape(-1)
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


def _check_side(width: int, height: int) -> None:
    if width <= 0 or height <= 0:
        raise ValueError(f"image has no pixels ({width}x{height})")
    if width > MAX_SIDE or height > MAX_SIDE:
        raise ValueError(f"image size {width}x{height} is beyond {MAX_SIDE} px a side: the header looks damaged")


def raw_meta(msg: Any) -> ImageMeta:
    width, height, encoding = int(msg.width), int(msg.height), str(msg.encoding)
    _check_side(width, height)
    return ImageMeta(width=width, height=height, encoding=encoding)


def decode_raw(msg: Any) -> Image:
    meta = raw_meta(msg)
    w, h = meta.width or 0, meta.height or 0
    spec = _RAW.get(meta.encoding.lower())
    if spec is None:
        raise ValueError(f"unsupported image encoding {meta.encoding!r}; supported: {', '.join(RAW_ENCODINGS)} "
                         f"and CompressedImage {'/'.join(COMPRESSED_FORMATS)}")
    bpp, code = spec
    step = int(msg.step)
    if step < w * bpp:
        raise ValueError(f"row step {step} is shorter than width {w} x {bpp} bytes ({meta.encoding})")
    buf = as_bytes(msg.data)
    if buf.size != h * step:
        raise ValueError(f"image data has {buf.size} bytes, expected height x step = {h} x {step} = {h * step}")
    rows = buf.reshape(h, step)[:, : w * bpp]  # drop row padding
    pixels = rows.reshape(h, w, bpp) if bpp > 1 else rows.reshape(h, w)
    if code is None:
        return np.array(pixels, dtype=np.uint8, order="C")  # a copy: the message buffer may be read-only
    if bpp == 2 and w % 2:
        raise ValueError(f"{meta.encoding} needs an even width, got {w}")
    out = cv2.cvtColor(np.ascontiguousarray(pixels), code)
    return np.ascontiguousarray(out)


def _container(data: npt.NDArray[np.uint8]) -> str | None:
    head = bytes(data[:8])
    if head.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    return None


def probe_size(data: npt.NDArray[np.uint8] | bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header without decoding pixels; None when not found."""
    buf = bytes(data[:65536])
    if buf.startswith(b"\x89PNG\r\n\x1a\n") and len(buf) >= 24 and buf[12:16] == b"IHDR":
        w, h = struct.unpack(">II", buf[16:24])
        return int(w), int(h)
    if not buf.startswith(b"\xff\xd8"):
        return None
    pos = 2
    while pos + 9 < len(buf):
        if buf[pos] != 0xFF:
            return None
        marker = buf[pos + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            pos += 2
            continue
        (length,) = struct.unpack(">H", buf[pos + 2 : pos + 4])
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            h, w = struct.unpack(">HH", buf[pos + 5 : pos + 9])
            return int(w), int(h)
        pos += 2 + length
    return None


def _compressed_kind(msg: Any) -> tuple[str, npt.NDArray[np.uint8]]:
    fmt = str(getattr(msg, "format", "") or "").lower()
    data = as_bytes(msg.data)
    if "compresseddepth" in fmt:
        raise ValueError(f"unsupported CompressedImage format {fmt!r} (depth); supported: "
                         f"{', '.join(COMPRESSED_FORMATS)}")
    kind = _container(data)
    if kind is None:
        said = next((k for k in COMPRESSED_FORMATS if k in fmt or (k == "jpeg" and "jpg" in fmt)), None)
        what = f"is not a valid {said} stream" if said else f"has unsupported format {fmt or '(empty)'!r}"
        raise ValueError(f"CompressedImage {what}; supported: {', '.join(COMPRESSED_FORMATS)}")
    return kind, data


def compressed_meta(msg: Any) -> ImageMeta:
    kind, data = _compressed_kind(msg)
    size = probe_size(data)
    if size is None:
        return ImageMeta(width=None, height=None, encoding=kind)
    _check_side(*size)
    return ImageMeta(width=size[0], height=size[1], encoding=kind)


def decode_encoded(data: npt.NDArray[np.uint8] | bytes, kind: str, *, swap: bool = True) -> Image:
    """PNG/JPEG bytes -> RGB. `swap` False when the encoder was handed RGB-ordered pixels."""
    arr = data if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)
    size = probe_size(arr)
    if size is not None:
        _check_side(*size)
    img = cv2.imdecode(arr, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise ValueError(f"{kind} data could not be decoded ({arr.size} bytes): truncated or damaged")
    return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if swap else img)


def decode_compressed(msg: Any) -> Image:
    kind, data = _compressed_kind(msg)
    # image_transport writes "<enc>; jpeg compressed <target>"; its target is bgr8 unless it says rgb8.
    fmt = str(getattr(msg, "format", "") or "").lower()
    swap = re.search(r"compressed\s+rgb", fmt) is None
    return decode_encoded(data, kind, swap=swap)
