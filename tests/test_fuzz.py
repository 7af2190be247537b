"""Decoders under generated adversarial input: every call returns a valid result or raises a TactoolError.

Covered: the registry's decoders on attribute objects of every supported type (as rosbags and mcap_ros2 give
them) with wrong types, sizes and missing fields; PNG/JPEG bytes, damaged and crafted; CDR and ROS1 bytes,
mutated, through McapSource (rosbags and the mcap_ros2 fallback) and RosbagSource, then the decoders on
whatever deserialised. Any other exception fails the test with Hypothesis's falsifying example.

Profiles are in conftest.py: "ci" (default) is quick and deterministic; HYPOTHESIS_PROFILE=nightly (make fuzz)
generates more than 10,000 messages, which the last test checks.
"""

from __future__ import annotations

import itertools
import struct
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any
from unittest import mock

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactool.decode import (
    ArraySample,
    ImageMeta,
    JointSample,
    JoySample,
    PoseSample,
    RobotSample,
    TwistSample,
    WrenchSample,
    decode_image,
    decode_lowdim,
    header_stamp_ns,
    image_meta,
    is_image_type,
    lowdim_kind,
    supported_types,
)
from tactool.decode.image import MAX_SIDE, RAW_ENCODINGS
from tactool.errors import SourceError, TactoolError
from tactool.sources import open_log
from tactool.sources.folder import ImageFile, _file_meta, _load_file
from tactool.sources.mcap import McapSource, RawMessage

GENERATED: Counter[str] = Counter()  # messages generated per test, checked by the last test in the nightly run
NIGHTLY_MIN = 10_000
MISSING = object()  # a field left out of the message object


def scaled(fraction: float) -> Any:
    """Settings for a test whose examples are expensive (a file written and opened each): a fraction of the
    profile's examples."""
    profile = settings.get_profile(settings.get_current_profile_name())
    return settings(max_examples=max(10, int(profile.max_examples * fraction)))


def attempt(fn: Callable[..., Any], *args: Any) -> Any:
    """fn(*args), or None when it raised a TactoolError; anything else propagates and fails the test."""
    try:
        return fn(*args)
    except TactoolError as err:
        text = str(err)
        assert text and "\n" not in text, repr(text)
        return None


def obj(**fields: Any) -> SimpleNamespace:
    return SimpleNamespace(**{k: v for k, v in fields.items() if v is not MISSING})


# ---- values -------------------------------------------------------------------------------------------------

junk = st.one_of(
    st.none(), st.just(MISSING), st.booleans(), st.text(max_size=6), st.binary(max_size=6),
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70), st.builds(object),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2), st.lists(st.text(max_size=2), max_size=2),
    st.builds(lambda n: np.zeros(n), st.integers(0, 3)),
)
scalars = st.one_of(
    st.floats(-10, 10), st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
    st.integers(-(2**1100), 2**1100), st.floats(-10, 10).map(np.float32), st.text(max_size=4), st.none(),
    st.booleans(), st.just(MISSING),
)
sizes = st.one_of(
    st.integers(-3, 40), st.sampled_from([0, MAX_SIDE, MAX_SIDE + 1, 2**31, 2**32 + 1, 2**63, -(2**63)]),
    st.integers(0, 40).map(np.uint32), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3),
    st.none(), st.booleans(), st.just(MISSING),
)


def vectors(n: int) -> st.SearchStrategy[Any]:
    """Sequences meant to hold `n` floats: right ones (lists and numpy arrays) and wrong ones."""
    good = st.lists(st.floats(-10, 10), min_size=n, max_size=n)
    return st.one_of(
        good, good.map(np.array), good.map(lambda v: np.array(v, np.float32)),
        st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=n + 2),
        st.lists(st.integers(-(2**70), 2**70), min_size=n, max_size=n),
        st.lists(st.one_of(st.floats(), st.text(max_size=2), st.none()), max_size=n),
        st.lists(st.lists(st.floats(-1, 1), max_size=3), max_size=3),
        st.lists(st.complex_numbers(max_magnitude=2), min_size=n, max_size=n).map(np.array),
        junk,
    )


@st.composite
def headers(draw: st.DrawFn) -> Any:
    part = st.one_of(st.integers(0, 2**31), st.integers(-(2**64), 2**64), st.floats(allow_nan=True),
                     st.text(max_size=3), st.none(), st.integers(0, 2**31).map(np.uint32), st.just(MISSING))
    ros2 = draw(st.booleans())
    stamp = obj(sec=draw(part), nanosec=draw(part)) if ros2 else obj(secs=draw(part), nsecs=draw(part))
    return draw(st.sampled_from([obj(stamp=stamp, frame_id="f"), MISSING, None, obj(), obj(stamp=draw(junk))]))


def drop(draw: st.DrawFn, fields: dict[str, Any]) -> dict[str, Any]:
    """Now and then, leave a field out."""
    if draw(st.integers(0, 7)) == 0:
        gone = draw(st.sampled_from(sorted(fields)))
        return {k: v for k, v in fields.items() if k != gone}
    return fields


# ---- byte containers and images ------------------------------------------------------------------------------

def containers(payload: bytes) -> st.SearchStrategy[Any]:
    """`payload` as rosbags (uint8 array, possibly read-only), mcap_ros2 (bytes) or others might hold it."""
    arr = np.frombuffer(payload, np.uint8)
    return st.sampled_from([
        arr, arr.copy(), payload, bytearray(payload), memoryview(payload), list(payload), tuple(payload),
        arr.astype(np.int16), arr.astype(np.int16) + 200, arr.astype(np.float32), arr.view(np.int8),
        arr.reshape(1, -1) if arr.size else arr, str(payload[:4]),
    ])


BPP = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3, "8uc4": 4,
       "yuv422": 2, "uyvy": 2, "yuv422_yuy2": 2, "yuyv": 2}
encodings = st.one_of(st.sampled_from([*RAW_ENCODINGS, "UYVY", "yuyv", "RGB8", "16UC1", "bayer_rggb8", "32FC1", ""]),
                      st.text(max_size=8), st.none(), st.integers(), st.just(MISSING))


@st.composite
def raw_images(draw: st.DrawFn) -> Any:
    enc = draw(encodings)
    if draw(st.booleans()):  # a consistent header, so that decoding gets past the checks often
        h, w = draw(st.integers(1, 9)), draw(st.integers(1, 9))
        bpp = BPP.get(enc.lower(), draw(st.integers(1, 4))) if isinstance(enc, str) else 3
        step = w * bpp + draw(st.sampled_from([0, 0, 1, 3]))
        size = max(0, h * step + draw(st.sampled_from([0, 0, 0, -1, 1, step])))
        data = draw(containers(draw(st.binary(min_size=size, max_size=size))))
        step_v: Any = draw(st.sampled_from([step, step, step - 1, np.uint32(step), float(step)]))
        fields = {"height": h, "width": w, "step": step_v, "data": data}
    else:
        fields = {"height": draw(sizes), "width": draw(sizes), "step": draw(sizes),
                  "data": draw(st.one_of(st.binary(max_size=64).flatmap(containers), junk))}
    fields = drop(draw, {**fields, "encoding": enc, "header": draw(headers()), "is_bigendian": 0})
    return obj(**fields)


def _encode(ext: str, img: np.ndarray, *params: int) -> bytes:
    ok, buf = cv2.imencode(ext, img, list(params))
    assert ok
    return buf.tobytes()


_RNG = np.random.default_rng(7)
SEED_IMAGES = [
    _encode(".jpg", _RNG.integers(0, 256, (8, 8, 3), dtype=np.uint8)),
    _encode(".jpg", _RNG.integers(0, 256, (5, 13, 3), dtype=np.uint8), cv2.IMWRITE_JPEG_PROGRESSIVE, 1),
    _encode(".jpg", _RNG.integers(0, 256, (16, 16), dtype=np.uint8)),
    _encode(".png", _RNG.integers(0, 256, (6, 7, 3), dtype=np.uint8)),
    _encode(".png", _RNG.integers(0, 256, (3, 9, 4), dtype=np.uint8)),
    _encode(".png", _RNG.integers(0, 2**16, (4, 4), dtype=np.uint16)),
    _encode(".png", np.zeros((1, 1, 3), np.uint8)),
]


def _frame_offset(buf: bytes) -> int | None:
    """Where the frame size lies: after the JPEG SOF marker's length and precision, or in PNG's IHDR."""
    if buf.startswith(b"\x89PNG"):
        return 16
    for marker in (b"\xff\xc0", b"\xff\xc2"):
        at = buf.find(marker)
        if at >= 0:
            return at + 5
    return None


@st.composite
def mutated(draw: st.DrawFn, seed: bytes, head: int = 64) -> bytes:
    """`seed` damaged a few ways at once: bit flips, bytes set, cut, inserted or removed, and 32-bit fields
    (CDR lengths, sizes) overwritten; positions favour the first `head` bytes, where the headers are. Changes in
    place are twice as likely as length changes, which rosbags mostly refuses outright, so that more damaged
    messages get as far as the decoders."""
    b = bytearray(seed)
    for op in draw(st.lists(st.sampled_from(["flip", "set", "u32"] * 2 + ["cut", "insert", "delete"]), min_size=1,
                            max_size=4)):
        if not b and op != "insert":
            continue
        i = draw(st.integers(0, min(len(b), head)) | st.integers(0, len(b)))
        if op == "flip" and i < len(b):
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and i < len(b):
            b[i] = draw(st.integers(0, 255))
        elif op == "cut":
            del b[i:]
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del b[i : i + draw(st.integers(1, 16))]
        elif op == "u32":
            i -= i % 4
            value = draw(st.sampled_from([0, 1, 3, 255, MAX_SIDE + 1, 2**31 - 1, 2**31, 2**32 - 1]) |
                         st.integers(0, 2**32 - 1))
            b[i : i + 4] = struct.pack("<I", value)
    return bytes(b)


@st.composite
def encoded_images(draw: st.DrawFn) -> bytes:
    seed = draw(st.sampled_from(SEED_IMAGES))
    how = draw(st.sampled_from(["intact", "cut", "mutated", "size", "junk-before-frame", "header+junk", "junk"]))
    if how == "intact":
        return seed
    if how == "cut":
        return seed[: draw(st.integers(0, len(seed)))]
    if how == "mutated":
        return draw(mutated(seed, head=len(seed)))
    at = _frame_offset(seed)
    if how in ("size", "junk-before-frame") and at is not None:
        b = bytearray(seed)
        # One side large at a time: decoding 16384 x 16384 would cost a gigabyte per example.
        sides = [draw(st.sampled_from([0, 1, 3, MAX_SIDE + 1, 30000, 65535])), draw(st.integers(1, 12))]
        if b.startswith(b"\x89PNG"):
            sides[0] = draw(st.sampled_from([sides[0], 2**31, 2**32 - 1]))
            b[at : at + 8] = struct.pack(">II", *sides)
        else:
            b[at : at + 4] = struct.pack(">HH", *sides)
            if how == "junk-before-frame":  # libjpeg skips stray bytes before a marker; so must the size check
                b[at - 5 : at - 5] = draw(st.sampled_from([b"\x00", b"\xff", b"\x12\x34", b"\xff\x00"]))
        return bytes(b)
    if how == "header+junk":
        return seed[: draw(st.integers(2, 24))] + draw(st.binary(max_size=64))
    return draw(st.binary(max_size=64))


@st.composite
def compressed_images(draw: st.DrawFn) -> Any:
    fmt = draw(st.one_of(st.sampled_from(["jpeg", "png", "bgr8; jpeg compressed bgr8", "rgb8; jpeg compressed rgb8",
                                          "16UC1; compressedDepth png", "webp", ""]),
                         st.text(max_size=8), st.none(), st.just(MISSING), st.integers()))
    data = draw(st.one_of(encoded_images().flatmap(containers), junk))
    return obj(**drop(draw, {"format": fmt, "data": data, "header": draw(headers())}))


# ---- low-dimensional messages --------------------------------------------------------------------------------

def _column_major(q: tuple[float, float, float, float], p: list[float]) -> list[float]:
    x, y, z, w = q
    n = x * x + y * y + z * z + w * w or 1.0
    s = 2.0 / n
    t = np.eye(4)
    t[:3, :3] = [[1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
                 [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
                 [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)]]
    t[:3, 3] = p
    return list(t.T.reshape(-1))


unit = st.floats(-1, 1)
transforms = st.one_of(
    st.builds(_column_major, st.tuples(unit, unit, unit, unit), st.lists(unit, min_size=3, max_size=3)),
    st.just([0.0] * 16), vectors(16),
)


@st.composite
def franka_states(draw: st.DrawFn) -> Any:
    ros1 = draw(st.booleans())
    fields = {"q": draw(vectors(7)), "dq": draw(vectors(7)), "O_T_EE" if ros1 else "o_t_ee": draw(transforms),
              "tau_J" if ros1 else "tau_j": draw(vectors(7)), "header": draw(headers())}
    return obj(**drop(draw, fields))


def xyz(names: str = "xyz") -> st.SearchStrategy[Any]:
    return st.one_of(st.fixed_dictionaries({k: scalars for k in names}).map(lambda d: obj(**d)), junk)


@st.composite
def franka_robot_states(draw: st.DrawFn) -> Any:
    joints = draw(st.one_of(st.builds(obj, position=vectors(7), velocity=vectors(7), name=st.just([])), junk))
    pose = draw(st.one_of(st.builds(obj, position=xyz(), orientation=xyz("xyzw")), junk))
    wrapped = draw(st.sampled_from([obj(pose=pose, header=draw(headers())), pose, None, MISSING]))
    return obj(**drop(draw, {"measured_joint_state": joints, "o_t_ee": wrapped, "header": draw(headers())}))


@st.composite
def joint_states(draw: st.DrawFn) -> Any:
    n = draw(st.integers(0, 9))
    names = draw(st.one_of(st.lists(st.text(max_size=6), min_size=n, max_size=n), junk,
                           st.lists(st.one_of(st.text(max_size=2), st.integers()), max_size=3)))
    fields = {"name": names, "position": draw(st.one_of(vectors(n), vectors(n + 1))),
              "velocity": draw(st.one_of(vectors(n), st.just([]), st.none())), "effort": draw(vectors(n)),
              "header": draw(headers())}
    return obj(**drop(draw, fields))


@st.composite
def twists(draw: st.DrawFn) -> Any:
    return obj(**drop(draw, {"linear": draw(xyz()), "angular": draw(xyz())}))


@st.composite
def twists_stamped(draw: st.DrawFn) -> Any:
    return obj(**drop(draw, {"header": draw(headers()), "twist": draw(st.one_of(twists(), junk))}))


buttons = st.one_of(
    st.lists(st.integers(0, 1), max_size=12),
    st.lists(st.integers(0, 1), max_size=12).map(lambda v: np.array(v, np.int32)),
    st.lists(st.integers(-(2**40), 2**40), max_size=3), st.lists(st.floats(allow_nan=True), max_size=3),
    st.lists(st.sampled_from([0.0, 1.0, 1.5]), max_size=3), st.lists(st.booleans(), max_size=3), junk,
)


@st.composite
def joys(draw: st.DrawFn) -> Any:
    fields = {"axes": draw(vectors(draw(st.integers(0, 8)))), "buttons": draw(buttons), "header": draw(headers())}
    return obj(**drop(draw, fields))


@st.composite
def poses(draw: st.DrawFn) -> Any:
    return obj(**drop(draw, {"position": draw(xyz()), "orientation": draw(xyz("xyzw"))}))


@st.composite
def poses_stamped(draw: st.DrawFn) -> Any:
    return obj(**drop(draw, {"header": draw(headers()), "pose": draw(st.one_of(poses(), junk))}))


@st.composite
def wrenches(draw: st.DrawFn) -> Any:
    return obj(**drop(draw, {"force": draw(xyz()), "torque": draw(xyz())}))


@st.composite
def wrenches_stamped(draw: st.DrawFn) -> Any:
    return obj(**drop(draw, {"header": draw(headers()), "wrench": draw(st.one_of(wrenches(), junk))}))


@st.composite
def multi_arrays(draw: st.DrawFn) -> Any:
    n = draw(st.integers(0, 12))
    dims = draw(st.one_of(st.lists(st.builds(obj, label=st.text(max_size=3), size=st.integers(-2, 6),
                                             stride=st.integers(0, 40)), max_size=3), junk))
    layout = draw(st.one_of(st.builds(obj, dim=st.just(dims), data_offset=st.integers(-1, 14)), junk))
    return obj(**drop(draw, {"layout": layout, "data": draw(vectors(n))}))


# ---- tactool's own records -----------------------------------------------------------------------------------

_TMP = tempfile.TemporaryDirectory(prefix="tactool-fuzz-")
_FILES = itertools.count()


@st.composite
def image_files(draw: st.DrawFn) -> Any:
    """The folder source's lazy frame records, over a file of (damaged) image bytes, or look-alikes."""
    if draw(st.booleans()):
        path = Path(_TMP.name) / f"{next(_FILES)}.{draw(st.sampled_from(['png', 'jpg', 'jpeg']))}"
        path.write_bytes(draw(encoded_images()))
        return ImageFile(header_ns=draw(st.one_of(st.none(), st.integers(-5, 2**64))),
                         _meta=lambda: _file_meta(path), _load=lambda: _load_file(path))
    meta = st.one_of(st.builds(ImageMeta, width=st.integers(1, 9), height=st.integers(1, 9), encoding=st.just("png")),
                     junk)
    load = st.one_of(st.just(lambda: np.zeros((2, 3, 3), np.uint8)), st.just(lambda: np.zeros((2, 3), np.uint8)),
                     st.just(lambda: "pixels"), junk)
    return obj(**drop(draw, {"meta": draw(meta), "load": draw(load), "header_ns": draw(st.one_of(junk, scalars))}))


arrays = st.one_of(st.none(), st.lists(st.floats(allow_nan=True), max_size=8).map(np.array))
OWN: dict[str, st.SearchStrategy[Any]] = {
    "tactool/RobotSample": st.builds(RobotSample, q=arrays, dq=arrays, ee_pose=arrays),
    "tactool/JointSample": st.builds(JointSample, names=st.tuples(st.text(max_size=3)), position=arrays),
    "tactool/TwistSample": st.builds(TwistSample, axes=arrays),
    "tactool/JoySample": st.builds(JoySample, axes=arrays, buttons=st.just(np.zeros(2, np.int32))),
    "tactool/WrenchSample": st.builds(WrenchSample, wrench=arrays),
    "tactool/ArraySample": st.builds(ArraySample, data=arrays, shape=st.tuples(st.integers(0, 4))),
    "tactool/PoseSample": st.builds(PoseSample, pose=arrays),
}

MESSAGES: dict[str, st.SearchStrategy[Any]] = {
    "sensor_msgs/msg/Image": raw_images(),
    "sensor_msgs/msg/CompressedImage": compressed_images(),
    "tactool/ImageFile": image_files(),
    "franka_msgs/msg/FrankaState": franka_states(),
    "franka_msgs/msg/FrankaRobotState": franka_robot_states(),
    "sensor_msgs/msg/JointState": joint_states(),
    "geometry_msgs/msg/Twist": twists(),
    "geometry_msgs/msg/TwistStamped": twists_stamped(),
    "sensor_msgs/msg/Joy": joys(),
    "geometry_msgs/msg/Pose": poses(),
    "geometry_msgs/msg/PoseStamped": poses_stamped(),
    "geometry_msgs/msg/Wrench": wrenches(),
    "geometry_msgs/msg/WrenchStamped": wrenches_stamped(),
    **{f"std_msgs/msg/{t}MultiArray": multi_arrays() for t in ("Float32", "Float64", "Int16", "Int32")},
    **{k: st.one_of(v, v.map(lambda s: SimpleNamespace(**vars(s))), junk) for k, v in OWN.items()},
}


# ---- what a valid result is ----------------------------------------------------------------------------------

def check_meta(meta: Any) -> None:
    assert isinstance(meta, ImageMeta), meta
    if meta.width is not None or meta.height is not None:
        assert isinstance(meta.width, int) and isinstance(meta.height, int), meta
        assert 1 <= meta.width <= MAX_SIDE and 1 <= meta.height <= MAX_SIDE, meta


def check_lowdim(kind: str | None, out: Any) -> None:
    def vec(a: Any, n: int | None = None) -> None:
        assert isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1, a
        assert n is None or a.shape == (n,), a

    if kind == "robot":
        assert isinstance(out, RobotSample)
        for a in (out.q, out.dq):
            if a is not None:
                vec(a, 7)
        if out.ee_pose is not None:
            assert out.ee_pose.shape == (4, 4) and np.all(np.isfinite(out.ee_pose)), out.ee_pose
            assert np.allclose(out.ee_pose[3], [0, 0, 0, 1], atol=1e-6)
    elif kind == "joint":
        assert isinstance(out, JointSample) and all(isinstance(n, str) for n in out.names)
        vec(out.position)
        assert not out.names or len(out.names) == out.position.size
        if out.velocity is not None:
            vec(out.velocity, out.position.size)
    elif kind == "twist":
        assert isinstance(out, TwistSample)
        vec(out.axes, 6)
        assert np.all(np.isfinite(out.axes))
    elif kind == "wrench":
        assert isinstance(out, WrenchSample)
        vec(out.wrench, 6)
        assert np.all(np.isfinite(out.wrench))
    elif kind == "pose":
        assert isinstance(out, PoseSample) and out.pose.shape == (4, 4) and np.all(np.isfinite(out.pose))
    elif kind == "array":
        assert isinstance(out, ArraySample)
        vec(out.data)
        assert all(isinstance(d, int) and d >= 0 for d in out.shape) and int(np.prod(out.shape)) == out.data.size
    else:
        assert kind == "joy" and isinstance(out, JoySample)
        vec(out.axes)
        assert np.all(np.isfinite(out.axes)) and out.buttons.dtype == np.int32 and out.buttons.ndim == 1


def run_decoders(msgtype: str, msg: Any) -> None:
    """Everything tactool does with one message object; each step valid or a TactoolError."""
    stamp = attempt(header_stamp_ns, msg)
    assert stamp is None or (isinstance(stamp, int) and 0 < stamp < 2**63), stamp
    if is_image_type(msgtype):
        meta = attempt(image_meta, msgtype, msg)
        if meta is not None:
            check_meta(meta)
        img = attempt(decode_image, msgtype, msg)
        if img is None:
            return
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.flags.c_contiguous, img.shape
        if msgtype.startswith("sensor_msgs/"):
            assert meta is not None, "decoded an image whose header was refused"
            if meta.width is not None:
                assert img.shape[:2] == (meta.height, meta.width), (img.shape, meta)
    elif kind := lowdim_kind(msgtype):
        out = attempt(decode_lowdim, msgtype, msg)
        if out is None:
            return
        if msgtype.startswith("tactool/"):
            assert out is msg
        else:
            check_lowdim(kind, out)


# ---- (a) message objects, (b) encoded images -----------------------------------------------------------------

def test_every_supported_type_is_generated() -> None:
    assert sorted(MESSAGES) == supported_types()


@pytest.mark.parametrize("msgtype", sorted(MESSAGES))
def test_decoders_on_generated_messages(msgtype: str) -> None:
    @given(MESSAGES[msgtype])
    def run(msg: Any) -> None:
        GENERATED[f"objects {msgtype}"] += 1
        run_decoders(msgtype, msg)

    run()


@given(encoded_images(), st.booleans())
def test_encoded_image_bytes(data: bytes, swap: bool) -> None:
    """The PNG/JPEG decoder alone, as the folder source and the viewer call it."""
    from tactool.decode.image import decode_encoded, probe_size

    GENERATED["encoded images"] += 1
    size = probe_size(data)
    img = attempt(lambda: decode_encoded(data, "png", swap=swap))  # the kind only names the data in messages
    if img is not None:
        assert img.dtype == np.uint8 and img.shape[2] == 3 and size == (img.shape[1], img.shape[0]), (size, img.shape)


# ---- (c) serialised bytes through the sources ----------------------------------------------------------------

@pytest.fixture(scope="module")
def synth_logs() -> Iterator[dict[str, Path]]:
    """A tiny synthetic log of each type tactool decodes (raw and compressed images, Franka, joints, SpaceMouse)
    as plain MCAP and as a ROS1 bag."""
    from tactool.synth import SynthConfig, write_logs

    with tempfile.TemporaryDirectory(prefix="tactool-fuzz-logs-") as tmp:
        yield {fmt: write_logs(Path(tmp) / fmt, SynthConfig(format=fmt, seconds=0.5, scale=0.05, compressed=True))[0]
               for fmt in ("mcap", "rosbag1")}


def _seeds(src: McapSource) -> list[RawMessage]:
    """One stored message per message type, each decoded once (which also builds its decoder)."""
    seen: dict[str | None, RawMessage] = {}
    for raw in src.raw_messages():
        seen.setdefault(raw.schema_name, raw)
    for raw in seen.values():
        src.decode(raw)
    return list(seen.values())


def _fuzz_mcap(src: McapSource, seeds: list[RawMessage], label: str) -> None:
    payloads = st.sampled_from(seeds).flatmap(
        lambda r: st.tuples(st.just(r), st.one_of(mutated(r.data), mutated(r.data), st.binary(max_size=96))))

    @given(payloads)
    def run(case: tuple[RawMessage, bytes]) -> None:
        raw, data = case
        GENERATED[label] += 1
        try:
            m = src.decode(replace(raw, data=data))
        except SourceError as err:
            assert raw.topic in str(err) and src.path.name in str(err), err
            return
        run_decoders(m.msgtype, m.msg)

    run()


def test_mcap_cdr_bytes(synth_logs: dict[str, Path]) -> None:
    """Mutated CDR through McapSource.decode (rosbags, from the file's ros2msg schemas), then the decoders."""
    with McapSource(synth_logs["mcap"]) as src:
        _fuzz_mcap(src, _seeds(src), "mcap cdr (rosbags)")


def test_mcap_cdr_bytes_mcap_ros2(synth_logs: dict[str, Path]) -> None:
    """The same through the mcap_ros2 decoder, which tactool uses for schemas rosbags cannot parse: its objects
    hold bytes and lists rather than numpy arrays."""
    def refuse(*_: Any) -> Any:
        raise ValueError("refused here, so that mcap_ros2 decodes")

    with McapSource(synth_logs["mcap"]) as src:
        with mock.patch("tactool.sources.mcap.store_from_schema", refuse):
            seeds = _seeds(src)
        _fuzz_mcap(src, seeds, "mcap cdr (mcap_ros2)")


@pytest.fixture(scope="module")
def ros1_seeds(synth_logs: dict[str, Path]) -> dict[str, tuple[str, bytes]]:
    """{msgtype: (topic, serialised bytes)} of one message per type of the ROS1 bag."""
    from rosbags.highlevel import AnyReader

    seeds: dict[str, tuple[str, bytes]] = {}
    with AnyReader([synth_logs["rosbag1"]]) as reader:
        for conn, _, raw in reader.messages():
            seeds.setdefault(conn.msgtype, (conn.topic, bytes(raw)))
    return seeds


def test_rosbag1_bytes(ros1_seeds: dict[str, tuple[str, bytes]]) -> None:
    """Mutated ROS1 message bytes in a bag, read back by RosbagSource (rosbags' deserialiser), then decoded."""
    from rosbags.rosbag1 import Writer

    from tactool.messages.ros import typestore

    @scaled(0.25)
    @given(st.sampled_from(sorted(ros1_seeds)).flatmap(lambda t: st.tuples(st.just(t), mutated(ros1_seeds[t][1]))))
    def run(case: tuple[str, bytes]) -> None:
        msgtype, payload = case
        GENERATED["rosbag1 bytes"] += 1
        path = Path(_TMP.name) / f"{next(_FILES)}.bag"
        with Writer(path) as w:
            w.write(w.add_connection(ros1_seeds[msgtype][0], msgtype, typestore=typestore("ros1")), 1_000, payload)
        try:
            with open_log(path) as src:
                for m in src.messages():
                    run_decoders(m.msgtype, m.msg)
        except SourceError as err:
            assert path.name in str(err), err
        finally:
            path.unlink()

    run()


def test_nightly_generated_enough() -> None:
    """Last in the file: in the nightly profile the tests above must have generated >= 10,000 messages."""
    if settings.get_current_profile_name() != "nightly":
        pytest.skip("counted in the nightly profile only (make fuzz)")
    total = sum(GENERATED.values())
    print(f"{total} generated messages: {dict(GENERATED)}")  # shown with -rA
    assert total >= NIGHTLY_MIN, f"{total} generated messages: {dict(GENERATED)}"
