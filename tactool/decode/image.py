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

from tactool.decode.check import MessageError, get, integer, show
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


def as_bytes(data: Any, what: str = "image data") -> npt.NDArray[np.uint8]:
    """A flat uint8 view of a message's `data` field, whatever container the deserialiser chose: a numpy array
    (rosbags), bytes (mcap_ros2), a memoryview or a list of byte values. Wider integer arrays are accepted when
    every value is a byte; anything else would be wrapped modulo 256 or fail inside numpy."""
    if isinstance(data, bytes | bytearray):
        return np.frombuffer(data, dtype=np.uint8)
    if isinstance(data, memoryview):
        return np.frombuffer(data if data.c_contiguous else data.tobytes(), dtype=np.uint8)
    if isinstance(data, np.ndarray):
        arr = data
    elif isinstance(data, list | tuple):
        try:
            arr = np.asarray(data)
        except (ValueError, TypeError, OverflowError) as err:  # numpy's answer to ragged or mixed lists
            raise MessageError(f"{what} is not a sequence of byte values ({err})") from None
    else:
        raise MessageError(f"{what} is {show(data)}, expected bytes")
    if arr.dtype.kind in "uib" and arr.dtype.itemsize == 1:
        return np.ascontiguousarray(arr).reshape(-1).view(np.uint8)
    if arr.dtype.kind in "ui" and (arr.size == 0 or (int(arr.min()) >= 0 and int(arr.max()) <= 255)):
        return arr.astype(np.uint8).reshape(-1)
    if arr.dtype.kind in "ui":
        raise MessageError(f"{what} holds {arr.dtype} values outside 0..255, expected bytes")
    raise MessageError(f"{what} holds {arr.dtype} values, expected bytes")


def check_side(width: int, height: int) -> None:
    if width <= 0 or height <= 0:
        raise MessageError(f"image has no pixels ({width}x{height})")
    if width > MAX_SIDE or height > MAX_SIDE:
        raise MessageError(f"image size {width}x{height} is beyond {MAX_SIDE} px a side: the header looks damaged")


def raw_meta(msg: Any) -> ImageMeta:
    width = integer(get(msg, "width", "Image"), "Image.width")
    height = integer(get(msg, "height", "Image"), "Image.height")
    encoding = get(msg, "encoding", "Image")
    if not isinstance(encoding, str):
        raise MessageError(f"Image.encoding is {show(encoding)}, expected text")
    # Refused here, not only when decoding: a conversion reads every header first and must stop before it
    # writes any frame of a log it cannot finish.
    if encoding.lower() not in _RAW:
        raise MessageError(f"unsupported image encoding {encoding!r}; supported: {', '.join(RAW_ENCODINGS)} "
                           f"and CompressedImage {'/'.join(COMPRESSED_FORMATS)}")
    check_side(width, height)
    return ImageMeta(width=width, height=height, encoding=encoding)


def decode_raw(msg: Any) -> Image:
    meta = raw_meta(msg)
    w, h = meta.width or 0, meta.height or 0
    bpp, code = _RAW[meta.encoding.lower()]
    step = integer(get(msg, "step", "Image"), "Image.step")
    if step < w * bpp:
        raise MessageError(f"row step {step} is shorter than width {w} x {bpp} bytes ({meta.encoding})")
    buf = as_bytes(get(msg, "data", "Image"), "Image.data")
    if buf.size != h * step:
        raise MessageError(f"image data has {buf.size} bytes, expected height x step = {h} x {step} = {h * step}")
    rows = buf.reshape(h, step)[:, : w * bpp]  # drop row padding
    pixels = rows.reshape(h, w, bpp) if bpp > 1 else rows.reshape(h, w)
    if code is None:
        return np.array(pixels, dtype=np.uint8, order="C")  # a copy: the message buffer may be read-only
    if bpp == 2 and w % 2:
        raise MessageError(f"{meta.encoding} needs an even width, got {w}")
    out = cv2.cvtColor(np.ascontiguousarray(pixels), code)
    return np.ascontiguousarray(out)


def _container(data: npt.NDArray[np.uint8]) -> str | None:
    head = bytes(data[:8])
    if head.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    return None


# Start-of-frame markers (all coding processes); the frame size follows their length and precision bytes.
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


def _jpeg_size(buf: bytes) -> tuple[int, int] | None:
    """(width, height) of the frame header as libjpeg finds it, so that the size checked is the size decoded:
    bytes between segments are skipped (libjpeg warns of "extraneous bytes" and goes on), and so are 0xFF fill
    bytes and FF00 pairs. None when no frame header comes before the first scan or the end of `buf`."""
    pos, n = 2, len(buf)
    while True:
        ff = buf.find(b"\xff", pos)
        if ff < 0:
            return None
        pos = ff + 1
        while pos < n and buf[pos] == 0xFF:
            pos += 1
        if pos >= n:
            return None
        marker = buf[pos]
        pos += 1
        if marker == 0x00 or marker == 0x01 or 0xD0 <= marker <= 0xD7:  # not a marker / markers without a length
            continue
        if marker in (0xD8, 0xD9, 0xDA):  # SOI again, EOI, or a scan before any frame: libjpeg gives up
            return None
        if pos + 7 > n:
            return None
        if marker in _SOF:
            return int.from_bytes(buf[pos + 5 : pos + 7], "big"), int.from_bytes(buf[pos + 3 : pos + 5], "big")
        length = int.from_bytes(buf[pos : pos + 2], "big")
        if length < 2:
            return None
        pos += length


def probe_size(data: npt.NDArray[np.uint8] | bytes, limit: int | None = 65536) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header without decoding pixels, looking at the first `limit` bytes
    (all when None); None when not found."""
    buf = bytes(data if limit is None else data[:limit])
    if buf.startswith(b"\x89PNG\r\n\x1a\n"):
        if len(buf) >= 24 and buf[12:16] == b"IHDR":  # libpng refuses a stream whose first chunk is not IHDR
            w, h = struct.unpack(">II", buf[16:24])
            return int(w), int(h)
        return None
    if buf.startswith(b"\xff\xd8"):
        return _jpeg_size(buf)
    return None


def _format(msg: Any) -> str:
    """CompressedImage.format, lower case; it is only a hint (the bytes say what they are), so it may be empty."""
    fmt = getattr(msg, "format", None)
    if fmt is None:
        return ""
    if not isinstance(fmt, str):
        raise MessageError(f"CompressedImage.format is {show(fmt)}, expected text")
    return fmt.lower()


def _compressed_kind(msg: Any) -> tuple[str, npt.NDArray[np.uint8]]:
    fmt = _format(msg)
    data = as_bytes(get(msg, "data", "CompressedImage"), "CompressedImage.data")
    if "compresseddepth" in fmt:
        raise MessageError(f"unsupported CompressedImage format {fmt!r} (depth); supported: "
                           f"{', '.join(COMPRESSED_FORMATS)}")
    kind = _container(data)
    if kind is None:
        said = next((k for k in COMPRESSED_FORMATS if k in fmt or (k == "jpeg" and "jpg" in fmt)), None)
        what = f"is not a valid {said} stream" if said else f"has unsupported format {fmt or '(empty)'!r}"
        raise MessageError(f"CompressedImage {what}; supported: {', '.join(COMPRESSED_FORMATS)}")
    return kind, data


def compressed_meta(msg: Any) -> ImageMeta:
    kind, data = _compressed_kind(msg)
    size = probe_size(data)
    if size is None:
        return ImageMeta(width=None, height=None, encoding=kind)
    check_side(*size)
    return ImageMeta(width=size[0], height=size[1], encoding=kind)


def decode_encoded(data: npt.NDArray[np.uint8] | bytes, kind: str, *, swap: bool = True) -> Image:
    """PNG/JPEG bytes -> RGB. `swap` False when the encoder was handed RGB-ordered pixels.

    The frame size is read from the whole header before decoding: OpenCV allocates whatever a header declares
    (up to 2**30 pixels), so a few damaged bytes could otherwise cost gigabytes."""
    arr = data if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)
    container = _container(arr)
    if container is None:
        raise MessageError(f"{kind} data is not a JPEG or PNG stream ({arr.size} bytes)")
    size = probe_size(arr, limit=None)
    if size is None:
        where = "frame header (SOF)" if container == "jpeg" else "IHDR chunk"
        raise MessageError(f"{kind} data has no readable {container} {where} ({arr.size} bytes): truncated or "
                           "damaged")
    check_side(*size)
    img = cv2.imdecode(arr, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise MessageError(f"{kind} data could not be decoded ({arr.size} bytes): truncated or damaged")
    return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if swap else img)


def decode_compressed(msg: Any) -> Image:
    kind, data = _compressed_kind(msg)
    # image_transport writes "<enc>; jpeg compressed <target>"; its target is bgr8 unless it says rgb8.
    fmt = _format(msg)
    swap = re.search(r"compressed\s+rgb", fmt) is None
    return decode_encoded(data, kind, swap=swap)
