"""The Dream-Tac authors' HDF5 episode layout (tactool/schemas/dreamtac-hdf5.md): one file is one episode on a grid.

Frames are yielded as the folder format's lazy `ImageFile` records, so pass 1 of a conversion reads the JPEG
headers only and pass 2 decodes one JPEG per used frame; the robot state is yielded as `RobotSample`s (joints,
gripper width, end-effector transform) so ingest syncs, gates and derives the action as for any other log.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.kinematics import matrix_from_rotvec
from tactool.decode.image import decode_encoded, probe_size
from tactool.decode.types import ImageMeta, JoySample, RobotSample, TwistSample
from tactool.errors import SourceError
from tactool.sources.base import Message, TopicInfo
from tactool.sources.folder import ImageFile
from tactool.sources.util import describe

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
IMAGES = "/observations/images"
JOINT = "/puppet/joint"
GRIPPER = "/puppet/gripper"
POSE = "/puppet/pose"
ACTION = "/action"
TIMESTAMPS = "/timestamps"
SPACEMOUSE = "/teleop/spacemouse"  # tactool's extra: raw SpaceMouse axes (6) + buttons (2) on the grid
CONTACT = "/observations/contact"  # tactool's extras: rho, gate, delta (ignored on import: recomputed)
TASK_ATTRS = ("task", "language_instruction")
EPISODE_ATTRS = ("operator", "success", "notes")
DEFAULT_FPS = 30.0
NS = 1_000_000_000

# Which camera plays which role. A guess from the names: the authors' files say nothing about it.
DEFAULT_CAMERA_ROLES: dict[str, str] = {
    "cam_high": "third_person",
    "cam_front": "wrist",
    "tactile_rectify_left": "tactile_left",
    "tactile_rectify_right": "tactile_right",
}
ROLE_SEP = "@"  # image topics are "<dataset path>@<role>", a name tactool's role detection reads as that role


def image_topic(cam: str, role: str | None) -> str:
    return f"{IMAGES}/{cam}{ROLE_SEP}{role}" if role else f"{IMAGES}/{cam}"


def pose_to_matrix(pose: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(6,) xyz + rotation vector or (7,) xyz + quaternion xyzw -> 4x4 base->end-effector transform.

    Exact formulas rather than scipy's, as tactool.core.kinematics explains: the matrix goes on to
    kinematics.rotation_from_matrix, which magnifies a difference in its last bits."""
    t = np.eye(4)
    t[:3, 3] = pose[:3]
    if pose.shape[0] == 6:
        t[:3, :3] = matrix_from_rotvec(pose[3:6])
    else:
        x, y, z, w = pose[3:7] / np.linalg.norm(pose[3:7])
        t[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    return t


def grid_times(n: int, fps: float) -> npt.NDArray[np.int64]:
    """Frame i at floor(i * 1e9 / fps) ns, the instants of tactool's own grid."""
    if float(fps).is_integer():  # integer arithmetic, as the grid's own
        return (np.arange(n, dtype=np.int64) * NS) // int(fps)
    return np.floor(np.arange(n, dtype=np.float64) * NS / fps).astype(np.int64)


@dataclass
class _Stream:
    name: str
    msgtype: str
    times: npt.NDArray[np.int64]
    make: Callable[[int], Any]


class Hdf5Source:
    """One episode file. The role of a camera is `camera_roles[cam]` if given, else the image dataset's `role`
    attribute (tactool's exports write it), else DEFAULT_CAMERA_ROLES[cam]; the image topic carries it."""

    format = "hdf5"

    def __init__(self, path: Path, camera_roles: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.camera_roles = dict(camera_roles or {})  # camera -> role; over a dataset's role attribute
        self.notes: list[str] = []
        self.episode: dict[str, Any] = {}  # operator / success / notes attributes, as the folder's episode.json
        self.fps = DEFAULT_FPS
        self.length = 0
        self.task: str | None = None  # attribute task / language_instruction
        self._file: Any = None
        self._streams: dict[str, _Stream] = {}

    def __enter__(self) -> Hdf5Source:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def _err(self, where: str, reason: str, index: int | None = None) -> SourceError:
        frame = f" frame {index}" if index is not None else ""
        return SourceError(self.path, f"{where}{frame}: {reason}")

    def open(self) -> None:
        if self._file is not None:
            return
        import h5py

        try:
            self._file = h5py.File(self.path, "r")
        except (OSError, ValueError) as err:
            raise SourceError(self.path, f"cannot open HDF5 file: {describe(err)}") from err
        try:
            self._read_layout()
        except (OSError, KeyError, RuntimeError) as err:  # h5py's answers to damaged metadata
            self.__exit__()
            raise SourceError(self.path, f"cannot read the HDF5 layout: {describe(err)}") from err
        except BaseException:
            self.__exit__()
            raise

    def _dataset(self, name: str, *, required: bool = False) -> Any:
        import h5py

        obj = self._file.get(name)
        if obj is None:
            if required:
                raise self._err(name, "missing (the layout needs it; see tactool/schemas/dreamtac-hdf5.md)")
            return None
        if not isinstance(obj, h5py.Dataset):
            raise self._err(name, f"is a {type(obj).__name__}, expected a dataset")
        return obj

    def _rows(self, name: str, ds: Any, n: int) -> None:
        if not ds.shape or ds.shape[0] != n:
            got = ds.shape[0] if ds.shape else "no"
            raise self._err(name, f"{got} rows, but {JOINT} has {n} (one row per frame)")

    def _floats(self, name: str, ds: Any, cols: tuple[int, ...], n: int) -> npt.NDArray[np.float64]:
        self._rows(name, ds, n)
        if ds.dtype.kind not in "fiu":
            raise self._err(name, f"{ds.dtype} values, expected numbers")
        arr = np.asarray(ds[()], dtype=np.float64)
        if arr.ndim == 1 and 1 in cols:
            arr = arr[:, None]
        width = arr.shape[1] if arr.ndim == 2 else None
        if width not in cols:
            want = " or ".join(map(str, cols))
            raise self._err(name, f"{want} column{'s' if cols != (1,) else ''} expected, got shape {tuple(ds.shape)}")
        if (bad := np.flatnonzero(~np.isfinite(arr).all(axis=1))).size:
            raise self._err(name, "NaN/inf value", int(bad[0]))
        return arr

    def _read_layout(self) -> None:
        f = self._file
        jds = self._dataset(JOINT, required=True)
        n = int(jds.shape[0]) if jds.shape else 0
        if n < 2:
            raise self._err(JOINT, f"{n} rows: an episode needs at least 2 frames")
        q = self._floats(JOINT, jds, (7,), n)
        gds, pds = self._dataset(GRIPPER), self._dataset(POSE)
        grip = None if gds is None else self._floats(GRIPPER, gds, (1,), n)[:, 0]
        pose = None if pds is None else self._floats(POSE, pds, (6, 7), n)
        if (ads := self._dataset(ACTION)) is not None:
            self._rows(ACTION, ads, n)
            if len(ads.shape) != 2:
                raise self._err(ACTION, f"shape {tuple(ads.shape)}, expected (N, columns)")
        self.length = n
        self.fps = self._fps(n)
        self.task = next((_text(f.attrs[k]) for k in TASK_ATTRS if k in f.attrs and _text(f.attrs[k])), None)
        for key in EPISODE_ATTRS:
            if key in f.attrs:
                value = f.attrs[key]
                self.episode[key] = _flag(value) if key == "success" else _text(value)

        times = grid_times(n, self.fps)
        eep = None if pose is None else np.stack([pose_to_matrix(p) for p in pose])

        def robot(i: int) -> RobotSample:
            return RobotSample(q=q[i].copy(), dq=None, ee_pose=None if eep is None else eep[i].copy(),
                               gripper_width=None if grip is None else float(grip[i]))

        self._add(_Stream("/puppet", "tactool/RobotSample", times, robot))
        images = f.get(IMAGES)
        if images is not None:
            for cam in sorted(images):
                self._add(self._image(f"{IMAGES}/{cam}", cam, n, times))
        if (sds := self._dataset(SPACEMOUSE)) is not None:
            sm = self._floats(SPACEMOUSE, sds, (8,), n)
            self._add(_Stream(f"{SPACEMOUSE}/twist", "tactool/TwistSample", times,
                              lambda i: TwistSample(axes=sm[i, :6].copy())))
            self._add(_Stream(f"{SPACEMOUSE}/joy", "tactool/JoySample", times,
                              lambda i: JoySample(axes=sm[i, :6].copy(), buttons=sm[i, 6:].astype(np.int32))))
        if self.task:
            # convert reads a log's task from a std_msgs/String topic named /task: the attribute becomes one
            task = SimpleNamespace(data=self.task)
            self._add(_Stream("/task", "std_msgs/msg/String", np.zeros(1, dtype=np.int64), lambda i: task))

    def _fps(self, n: int) -> float:
        f = self._file
        if "fps" in f.attrs:
            try:
                fps = float(f.attrs["fps"])
            except (TypeError, ValueError) as err:
                raise self._err("attribute fps", f"{f.attrs['fps']!r} is not a number") from err
            if not (np.isfinite(fps) and fps > 0):
                raise self._err("attribute fps", f"{fps} is not a positive rate")
            return fps
        tds = self._dataset(TIMESTAMPS)
        if tds is None:
            self.notes.append(f"no fps attribute and no {TIMESTAMPS}: {DEFAULT_FPS:g} Hz assumed")
            return DEFAULT_FPS
        self._rows(TIMESTAMPS, tds, n)
        ts = np.asarray(tds[()], dtype=np.float64).reshape(n, -1)[:, 0]
        if tds.dtype.kind in "iu":  # integer stamps are nanoseconds, float ones seconds
            ts = ts / NS
        if (bad := np.flatnonzero(~np.isfinite(ts))).size:
            raise self._err(TIMESTAMPS, "NaN/inf time", int(bad[0]))
        if (bad := np.flatnonzero(np.diff(ts) <= 0)).size:
            raise self._err(TIMESTAMPS, "times must increase frame by frame", int(bad[0]) + 1)
        fps = 1.0 / float(np.median(np.diff(ts)))
        self.notes.append(f"fps {fps:.3f} from {TIMESTAMPS} (no fps attribute)")
        return fps

    def _image(self, name: str, cam: str, n: int, times: npt.NDArray[np.int64]) -> _Stream:
        ds = self._dataset(name)
        self._rows(name, ds, n)
        order = _text(ds.attrs.get("channel_order", "rgb")).lower()
        if order not in ("rgb", "bgr"):
            raise self._err(name, f"attribute channel_order {order!r}: expected rgb or bgr")
        swap = order == "rgb"  # OpenCV decodes to BGR: a standard JPEG of RGB pixels needs the swap
        role = self.camera_roles.get(cam) or _text(ds.attrs.get("role", "")) or DEFAULT_CAMERA_ROLES.get(cam)
        topic = image_topic(cam, role)
        shape = tuple(ds.shape)
        if len(shape) == 4 and shape[3] == 3 and ds.dtype == np.uint8:
            meta = ImageMeta(width=int(shape[2]), height=int(shape[1]), encoding="rgb8")

            def load_raw(i: int) -> npt.NDArray[np.uint8]:
                frame = np.ascontiguousarray(self._read(name, ds, i), dtype=np.uint8)
                return np.ascontiguousarray(frame[..., ::-1]) if order == "bgr" else frame

            return _Stream(topic, "tactool/ImageFile", times,
                           lambda i: ImageFile(header_ns=None, _meta=lambda: meta, _load=lambda: load_raw(i)))
        vlen = len(shape) == 1 and ds.dtype.kind == "O"
        padded = len(shape) == 2 and ds.dtype == np.uint8  # ACT's fixed-width rows of JPEG bytes + zeros
        if not (vlen or padded):
            raise self._err(name, f"{ds.dtype} {shape}: expected (N,) variable-length uint8 JPEG bytes or "
                            "(N, H, W, 3) uint8 pixels")

        def data(i: int) -> npt.NDArray[np.uint8]:
            raw = self._read(name, ds, i)
            try:
                return np.ascontiguousarray(np.asarray(raw, dtype=np.uint8).reshape(-1))
            except (TypeError, ValueError) as err:
                raise self._err(name, f"not uint8 bytes ({describe(err)})", i) from err

        def meta_of(i: int) -> ImageMeta:
            size = probe_size(data(i))
            if size is None:
                raise self._err(name, "not a JPEG or PNG image (no readable header)", i)
            return ImageMeta(width=size[0], height=size[1], encoding="jpeg")

        def load(i: int) -> npt.NDArray[np.uint8]:
            try:
                return decode_encoded(data(i), "jpeg", swap=swap)
            except ValueError as err:
                raise self._err(name, str(err), i) from err

        return _Stream(topic, "tactool/ImageFile", times,
                       lambda i: ImageFile(header_ns=None, _meta=lambda: meta_of(i), _load=lambda: load(i)))

    def _read(self, name: str, ds: Any, i: int) -> Any:
        try:
            return ds[i]
        except (OSError, ValueError, KeyError) as err:  # h5py's answer to damaged chunks
            raise self._err(name, f"cannot read: {describe(err)}", i) from err

    def _add(self, s: _Stream) -> None:
        if s.name in self._streams:
            raise self._err(s.name, "two image datasets map to the same topic")
        self._streams[s.name] = s

    def topics(self) -> list[TopicInfo]:
        self.open()
        return [TopicInfo(name=s.name, msgtype=s.msgtype, count=len(s.times), start_ns=int(s.times[0]),
                          end_ns=int(s.times[-1])) for s in sorted(self._streams.values(), key=lambda s: s.name)]

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Message]:
        self.open()
        wanted = sorted(self._streams) if topics is None else sorted(set(topics))
        if unknown := [t for t in wanted if t not in self._streams]:
            raise SourceError(self.path, f"no such stream(s) {', '.join(unknown)}; the file has "
                              f"{', '.join(sorted(self._streams))}")

        def rows(order: int, s: _Stream) -> Iterator[tuple[int, int, int, _Stream]]:
            for i, t in enumerate(s.times.tolist()):
                yield t, order, i, s

        for t, _, i, s in heapq.merge(*(rows(k, self._streams[n]) for k, n in enumerate(wanted))):
            yield Message(topic=s.name, msgtype=s.msgtype, index=i, log_time_ns=t, msg=s.make(i))


def _flag(value: Any) -> bool:
    if isinstance(value, bytes | str):
        return _text(value).strip().lower() in ("true", "1", "yes")
    return bool(np.asarray(value).reshape(-1)[0])


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray) and value.size == 1:
        return _text(value.reshape(-1)[0])
    return str(value)
