"""Interoperability: the Dream-Tac authors' HDF5 layout (read and written) and the folder-format export, each
checked by a round trip through the real converter."""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import numpy.typing as npt
import pandas as pd
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.convert import ConvertOptions, convert
from tactool.core.kinematics import matrix_from_rotvec
from tactool.core.roles import FEATURE_KEY
from tactool.core.sync import SyncSettings, make_grid
from tactool.dataset.frames import episode_frames
from tactool.dataset.reader import episode_meta_of, episodes_table, info, read_columns
from tactool.dataset.writer import WriterOptions
from tactool.errors import DatasetError, SourceError
from tactool.inspect_log import inspect_log
from tactool.interop.common import parse_episodes
from tactool.interop.dreamtac import export_dreamtac
from tactool.interop.folder import export_folder
from tactool.mapping import load_mapping_file, resolve
from tactool.sources import detect_format, find_logs
from tactool.sources.hdf5 import Hdf5Source, grid_times
from tests.helpers import imdecode, run_tactool

runner = CliRunner()
DOC = Path(__file__).resolve().parents[1] / "tactool" / "schemas" / "dreamtac-hdf5.md"
STATE, ACTION = "observation.state", "action"
RHO, GATE, SM = "observation.contact.rho", "observation.contact.gate", "teleop.spacemouse"
LOWDIM = [STATE, ACTION, RHO, GATE, SM]
TACTILE = ("observation.tactile.left", "observation.tactile.right")
CAMS = {"cam_high": (24, 32), "cam_front": (24, 32), "tactile_rectify_left": (35, 20),
        "tactile_rectify_right": (35, 20)}
LOSSLESS = ConvertOptions(writer=WriterOptions(tactile_storage="image"))
U8 = npt.NDArray[np.uint8]


def _decode(data: bytes | U8) -> U8:
    """What any reader does: OpenCV decodes to BGR, flipped to RGB."""
    return np.ascontiguousarray(imdecode(data)[..., ::-1])


def _frames(root: Path, key: str, index: int = 0) -> list[U8]:
    row = next(r for r in episodes_table(root) if int(r["episode_index"]) == index)
    return list(episode_frames(root, key, row))


def _convert(logs: list[Path], out: Path) -> Path:
    res = convert(logs, out, LOSSLESS)
    assert res.rejected == [], res.rejected
    assert res.out is not None
    return res.out


def _export(kind: str, dataset: Path, out: Path, *extra: str) -> dict[str, Any]:
    res = runner.invoke(app, ["export", kind, str(dataset), "--out", str(out), "--episodes", "0", "--json", *extra])
    assert res.exit_code == 0, res.output
    summary: dict[str, Any] = json.loads(res.stdout)
    return summary


@dataclass(frozen=True)
class Trip:
    folder: Path  # the folder export of episode 0
    h5: Path  # the HDF5 export of episode 0
    again: Path  # both converted in one run: episode 0 from the folder, episode 1 from the HDF5 file


@pytest.fixture(scope="module")
def trip(lossless_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Trip:
    tmp = tmp_path_factory.mktemp("trip")
    n = int(episodes_table(lossless_dataset)[0]["length"])
    summary = _export("folder", lossless_dataset, tmp / "folders")
    assert summary["frames"] == n and summary["episodes"][0]["episode_index"] == 0
    summary = _export("dreamtac", lossless_dataset, tmp / "h5", "--quality", "95")
    h5 = Path(summary["episodes"][0]["path"])
    assert h5.name == "episode_000000.hdf5" and h5.is_file() and summary["frames"] == n
    folder = tmp / "folders" / "episode_000000"
    return Trip(folder=folder, h5=h5, again=_convert([folder, h5], tmp / "ds"))


def test_folder_export_holds_the_dataset_frames(lossless_dataset: Path, trip: Trip) -> None:
    folder = trip.folder
    n = int(episodes_table(lossless_dataset)[0]["length"])
    meta = episode_meta_of(lossless_dataset, 0)
    assert meta is not None
    assert json.loads((folder / "episode.json").read_text())["task"] == meta["task"]
    roles = [r for r, key in FEATURE_KEY.items() if key in info(lossless_dataset)["features"]]
    assert len(roles) == 4
    for role in roles:
        key, stream = FEATURE_KEY[role], folder / role  # streams are named by role: detection is certain
        files = sorted(stream.glob("*.png"))
        assert len(files) == n == len(pd.read_csv(stream / "timestamps.csv"))
        for i, (f, want) in enumerate(zip(files, _frames(lossless_dataset, key), strict=True)):
            got = _decode(f.read_bytes())  # PNG: exactly the decoded dataset frame
            assert np.array_equal(got, want), f"{key} frame {i}"
    robot = pd.read_csv(folder / "robot_state.csv")
    state = read_columns(lossless_dataset, [STATE], episodes=[0])[STATE]
    assert np.array_equal(robot[[f"q_{i}" for i in range(1, 8)]].to_numpy(np.float32), state[:, :7].astype(np.float32))
    ee = robot[[f"ee_{r}{c}" for r in range(4) for c in range(4)]].to_numpy().reshape(-1, 4, 4)
    assert np.allclose(ee[5, :3, :3], matrix_from_rotvec(state[5, 11:14]), atol=1e-12)
    assert (folder / "spacemouse.csv").is_file()  # the synthetic logs' gripper action comes from the buttons


def test_folder_round_trip_is_exact(lossless_dataset: Path, trip: Trip) -> None:
    again = trip.again
    assert episode_meta_of(again, 0)["source"]["format"] == "folder"  # type: ignore[index]
    a = read_columns(lossless_dataset, LOWDIM, episodes=[0])
    b = read_columns(again, LOWDIM, episodes=[0])
    assert len(b["frame_index"]) == len(a["frame_index"])
    assert info(again)["features"][ACTION]["names"] == info(lossless_dataset)["features"][ACTION]["names"]
    # State and action are float32 through CSV repr; the rotation goes vector -> matrix -> quaternion -> vector.
    assert np.abs(b[STATE] - a[STATE]).max() <= 1e-5
    assert np.abs(b[ACTION] - a[ACTION]).max() <= 1e-5
    # Exact: joints, gripper width and position (rows sit on the grid instants: nothing is interpolated),
    # the ee-next action's position, the held SpaceMouse and so the latched gripper command, and the gate,
    # recomputed from the very pixels the dataset stores losslessly.
    assert np.array_equal(b[STATE][:, :11], a[STATE][:, :11])
    assert np.array_equal(b[ACTION][:, [0, 1, 2, 6]], a[ACTION][:, [0, 1, 2, 6]])
    assert np.array_equal(b[SM], a[SM])
    assert np.array_equal(b[RHO], a[RHO]) and np.array_equal(b[GATE], a[GATE])
    for key in TACTILE:
        for want, got in zip(_frames(lossless_dataset, key), _frames(again, key), strict=True):
            assert np.array_equal(want, got)
    assert episode_meta_of(again, 0)["task"] == episode_meta_of(lossless_dataset, 0)["task"]  # type: ignore[index]


def _doc_paths() -> list[str]:
    """Every dataset path the layout doc lists (placeholders expanded to the default cameras)."""
    paths = []
    for line in DOC.read_text().splitlines():
        m = re.match(r"\| `(/[^`]+)` \|", line)
        if m:
            p = m.group(1)
            paths += [p.replace("<cam>", c) for c in CAMS] if "<cam>" in p else [p]
    return paths


def test_plain_h5py_reads_every_documented_key(lossless_dataset: Path, trip: Trip) -> None:
    """What the authors' training code does: h5py and a JPEG decoder, nothing of tactool."""
    n = int(episodes_table(lossless_dataset)[0]["length"])
    paths = _doc_paths()
    assert "/puppet/pose" in paths and "/observations/images/cam_high" in paths and len(paths) >= 12
    with h5py.File(trip.h5, "r") as f:
        for p in paths:
            assert p in f, p
            assert f[p].shape[0] == n, p
        assert f["/puppet/joint"].shape == (n, 7) and f["/puppet/pose"].shape == (n, 6)
        assert f["/puppet/gripper"].shape == (n,)
        assert f["/action"].shape == (n, 7) and list(f["/action"].attrs["names"])[-1] == "gripper_close"
        assert f.attrs["fps"] == 30 and f.attrs["task"] == f.attrs["language_instruction"]
        assert f.attrs["episode_index"] == 0
        state = read_columns(lossless_dataset, [STATE], episodes=[0])[STATE]
        assert np.array_equal(f["/puppet/joint"][()], state[:, :7].astype(np.float32))
        keys = {"cam_high": "observation.images.third_person", "cam_front": "observation.images.wrist",
                "tactile_rectify_left": TACTILE[0], "tactile_rectify_right": TACTILE[1]}
        for cam, key in keys.items():
            ds = f[f"/observations/images/{cam}"]
            assert ds.dtype == h5py.vlen_dtype(np.uint8)
            want = _frames(lossless_dataset, key)
            for i in (0, n // 2, n - 1):
                img = _decode(ds[i])
                assert img.shape == want[i].shape
                assert np.abs(img.astype(int) - want[i]).mean() < 4.0, (cam, i)  # JPEG at quality 95, noisy gel


def test_dreamtac_round_trip(lossless_dataset: Path, trip: Trip) -> None:
    again = trip.again
    a = read_columns(lossless_dataset, LOWDIM, episodes=[0])
    b = read_columns(again, LOWDIM, episodes=[1])
    assert len(b["frame_index"]) == len(a["frame_index"])
    assert np.abs(b[STATE] - a[STATE]).max() <= 1e-5
    assert np.abs(b[ACTION] - a[ACTION]).max() <= 1e-5
    assert np.array_equal(b[SM], a[SM])
    meta = episode_meta_of(again, 1)
    assert meta is not None and meta["source"]["format"] == "hdf5"
    assert meta["task"] == episode_meta_of(lossless_dataset, 0)["task"]  # type: ignore[index]
    assert meta["mapping"]["roles"]["third_person"] == "/observations/images/cam_high@third_person"
    assert meta["mapping"]["roles"]["wrist"] == "/observations/images/cam_front@wrist"
    for key in TACTILE:
        diffs = [np.abs(w.astype(int) - g).mean()
                 for w, g in zip(_frames(lossless_dataset, key), _frames(again, key, 1), strict=True)]
        assert max(diffs) < 4.0
    assert detect_format(trip.h5) == "hdf5"


def _jpeg(img: U8) -> U8:
    return np.frombuffer(cv2.imencode(".jpg", img[..., ::-1])[1].tobytes(), np.uint8)


def _scene(n: int) -> dict[str, list[U8]]:
    """Smooth frames (gradients that brighten frame by frame), which JPEG and AV1 keep closely."""
    out: dict[str, list[U8]] = {}
    for k, (cam, (h, w)) in enumerate(CAMS.items()):
        y, x = np.mgrid[0:h, 0:w]
        base = np.stack([60 + 4 * x, 80 + 3 * y, np.full_like(x, 40 + 30 * k)], axis=-1)
        out[cam] = [np.clip(base + 5 * i, 0, 255).astype(np.uint8) for i in range(n)]
    return out


def _authors_file(path: Path, n: int = 12, *, images: str = "vlen", pose_cols: int = 6,
                  drop: str | None = None, change: dict[str, Any] | None = None) -> dict[str, Any]:
    """An episode in the authors' layout, written with h5py alone (no tactool extras)."""
    t = np.linspace(0, 1, n)[:, None]
    q = np.array([0.0, -0.78, 0.0, -2.35, 0.0, 1.57, 0.78]) + 0.2 * t
    rotvec = np.hstack([3.0 - 0.3 * t, 0.1 * t, -0.2 * t])
    data: dict[str, Any] = {
        "/puppet/joint": q, "/puppet/gripper": 0.08 - 0.05 * t,
        "/puppet/pose": np.hstack([0.3 + 0.1 * t, 0.05 * t, 0.5 - 0.1 * t, rotvec]),
        "/action": np.zeros((n, 7)), "/timestamps": np.arange(n) / 30.0,
    }
    if pose_cols == 7:
        data["/puppet/pose"] = np.hstack([data["/puppet/pose"][:, :3], [_quat_xyzw(r) for r in rotvec]])
    data.update(change or {})
    frames = _scene(n)
    with h5py.File(path, "w") as f:
        f.attrs["language_instruction"] = "peel the cucumber"
        for key, value in data.items():
            if key != drop:
                f[key] = value
        for cam, imgs in frames.items():
            name = f"/observations/images/{cam}"
            if images == "raw":
                f[name] = np.stack(imgs)
                continue
            blobs = [_jpeg(img) for img in imgs]
            if images == "padded":
                rows = np.zeros((n, max(len(b) for b in blobs) + 16), np.uint8)
                for i, b in enumerate(blobs):
                    rows[i, : len(b)] = b
                f[name] = rows
            else:
                ds = f.create_dataset(name, (n,), dtype=h5py.vlen_dtype(np.uint8))
                for i, b in enumerate(blobs):
                    ds[i] = b
    return {"data": data, "frames": frames}


def _quat_xyzw(rotvec: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    angle = float(np.linalg.norm(rotvec))
    axis = rotvec / angle
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def test_authors_file_converts(tmp_path: Path) -> None:
    path = tmp_path / "demo.hdf5"
    made = _authors_file(path)
    rep = inspect_log(path)
    assert rep["format"] == "hdf5" and rep["mapping"]["roles"]["robot_state"] == "/puppet"
    assert {t["name"] for t in rep["topics"]} >= {"/observations/images/cam_high@third_person", "/puppet", "/task"}
    assert find_logs([tmp_path]) == [path]
    out = tmp_path / "ds"
    res = runner.invoke(app, ["convert", str(tmp_path), "--out", str(out), "--tactile-storage", "image", "--json",
                              "--quiet"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["frames"] == 12
    cols = read_columns(out, [STATE, ACTION])
    d = made["data"]
    assert len(cols["frame_index"]) == 12
    assert np.allclose(cols[STATE][:, :7], d["/puppet/joint"], atol=1e-6)
    assert np.allclose(cols[STATE][:, 7], d["/puppet/gripper"][:, 0], atol=1e-6)
    assert np.allclose(cols[STATE][:, 8:14], d["/puppet/pose"], atol=1e-5)  # xyz + rotation vector
    names = info(out)["features"][ACTION]["names"]
    assert names[-1] == "gripper_width_next"  # no SpaceMouse: the next frame's width
    assert np.allclose(cols[ACTION][:-1, :6], d["/puppet/pose"][1:], atol=1e-5)
    meta = episode_meta_of(out, 0)
    assert meta is not None and meta["task"] == "peel the cucumber"
    assert any("fps 30.000 from /timestamps" in note for note in meta["notes"])
    for key, cam in (("observation.tactile.left", "tactile_rectify_left"), ("observation.images.wrist", "cam_front")):
        got = _frames(out, key)
        assert len(got) == 12
        assert np.abs(got[4].astype(int) - made["frames"][cam][4]).mean() < 6.0  # JPEG, then AV1 for the camera


def test_camera_roles_are_set_by_a_mapping_file(tmp_path: Path) -> None:
    path = tmp_path / "demo.hdf5"
    _authors_file(path, n=3)
    mp = tmp_path / "rig.yaml"
    mp.write_text("roles:\n  third_person: /observations/images/cam_front@wrist\n"
                  "  wrist: /observations/images/cam_high@third_person\n")
    with Hdf5Source(path) as src:
        roles = resolve(src.topics(), path, load_mapping_file(mp)).roles
    assert roles["third_person"].startswith("/observations/images/cam_front")
    assert roles["wrist"].startswith("/observations/images/cam_high")
    with Hdf5Source(path, camera_roles={"cam_front": "third_person", "cam_high": "wrist"}) as src:
        roles = resolve(src.topics(), path, None).roles
    assert roles["third_person"] == "/observations/images/cam_front@third_person"


@pytest.mark.parametrize("images", ["raw", "padded"])
def test_other_image_storage_reads_the_same_pixels(tmp_path: Path, images: str) -> None:
    made = _authors_file(tmp_path / f"{images}.hdf5", images=images, pose_cols=7)
    _authors_file(tmp_path / "vlen.hdf5")
    with Hdf5Source(tmp_path / f"{images}.hdf5") as src, Hdf5Source(tmp_path / "vlen.hdf5") as ref:
        topic = "/observations/images/tactile_rectify_left@tactile_left"
        got = [m.msg.load() for m in src.messages([topic])]
        want = [m.msg.load() for m in ref.messages([topic])]
        if images == "raw":
            assert all(np.array_equal(g, f) for g, f in zip(got, made["frames"]["tactile_rectify_left"], strict=True))
        else:
            assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
        # the quaternion pose (7 columns) gives the transform the rotation vector (6 columns) gives
        quat = [m.msg.ee_pose for m in src.messages(["/puppet"])]
        rv = [m.msg.ee_pose for m in ref.messages(["/puppet"])]
        assert np.allclose(np.stack(quat), np.stack(rv), atol=1e-9)


@pytest.mark.parametrize(("drop", "change", "words"), [
    ("/puppet/joint", {}, ["/puppet/joint: missing"]),
    (None, {"/puppet/pose": np.zeros((12, 5))}, ["/puppet/pose: 6 or 7 columns expected"]),
    (None, {"/puppet/joint": np.zeros((12, 6))}, ["/puppet/joint: 7 columns expected"]),
    (None, {"/puppet/gripper": np.zeros(11)}, ["/puppet/gripper: 11 rows"]),
    (None, {"/puppet/joint": np.full((12, 7), np.nan)}, ["/puppet/joint frame 0", "NaN"]),
])
def test_bad_layout_is_refused_with_the_dataset_named(tmp_path: Path, drop: str | None, change: dict[str, Any],
                                                     words: list[str]) -> None:
    path = tmp_path / "bad.hdf5"
    _authors_file(path, drop=drop, change=change)
    with pytest.raises(SourceError) as err:
        Hdf5Source(path).open()
    assert str(err.value).startswith(f"{path}: ")
    for w in words:
        assert w in str(err.value)


def _damage(path: Path, cam: str, k: int, how: str) -> None:
    with h5py.File(path, "r+") as f:
        ds = f[f"/observations/images/{cam}"]
        ds[k] = np.frombuffer(b"definitely not a jpeg", np.uint8) if how == "garbage" else ds[k][: len(ds[k]) // 2]


@pytest.mark.parametrize("how", ["garbage", "truncated"])
def test_corrupt_jpeg_names_file_dataset_and_frame(tmp_path: Path, how: str) -> None:
    path = tmp_path / "ep.hdf5"
    _authors_file(path)
    _damage(path, "tactile_rectify_right", 7, how)
    out = tmp_path / "ds"
    res = convert([path], out, LOSSLESS)
    assert res.out is None and len(res.rejected) == 1 and not out.exists()  # nothing half-written
    msg = res.rejected[0]["error"]
    assert str(path) in msg and "/observations/images/tactile_rectify_right frame 7" in msg, msg


def test_export_refuses_an_existing_out_and_bad_episodes(lossless_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    proc = run_tactool("export", "dreamtac", str(lossless_dataset), "--out", str(out), "--episodes", "0")
    assert proc.returncode != 0 and "already exists" in proc.stderr and "Traceback" not in proc.stderr
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    with pytest.raises(DatasetError, match="no episode 99"):
        export_folder(lossless_dataset, tmp_path / "f", episodes=[99])
    assert not (tmp_path / "f").exists() and not list(tmp_path.glob(".*partial"))
    with pytest.raises(DatasetError, match="outside the source dataset"):
        export_dreamtac(lossless_dataset, lossless_dataset / "h5")
    res = runner.invoke(app, ["export", "dreamtac", str(lossless_dataset), "--out", str(out), "--episodes", "1",
                              "--overwrite", "--cameras", "wrist=cam_left_wrist", "--quiet"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["episode_000001.hdf5"]
    with h5py.File(out / "episode_000001.hdf5", "r") as f:
        assert f["/observations/images/cam_left_wrist"].attrs["role"] == "wrist"
    with Hdf5Source(out / "episode_000001.hdf5") as src:  # the role attribute beats the guess from the name
        assert "/observations/images/cam_left_wrist@wrist" in {t.name for t in src.topics()}


def test_frame_times_fill_the_grid() -> None:
    """Frame i at the grid's own instant, the last frame included."""
    for n in (2, 3, 4, 5, 117, 600):
        t = grid_times(n, 30.0)
        assert np.array_equal(make_grid([0], [int(t[-1])], SyncSettings()), t)


def test_episode_lists() -> None:
    assert parse_episodes("0,2,5-7") == [0, 2, 5, 6, 7]
    assert parse_episodes(None) is None
    with pytest.raises(DatasetError):
        parse_episodes("3-1")


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def test_export_folder_of_copied_dataset_without_spacemouse_buttons(lossless_dataset: Path, tmp_path: Path) -> None:
    """A dataset whose gripper action is the next width (no buttons) exports no spacemouse.csv, which would
    turn the re-imported action into a latched command of zeros."""
    ds = tmp_path / "ds"
    shutil.copytree(lossless_dataset, ds, copy_function=_link_or_copy)  # only info.json changes ...
    p = ds / "meta" / "info.json"
    inf = json.loads(p.read_text())
    inf["features"][ACTION]["names"][-1] = "gripper_width_next"
    p.unlink()  # ... and is unlinked first, so the shared fixture keeps its own
    p.write_text(json.dumps(inf))
    res = runner.invoke(app, ["export", "folder", str(ds), "--out", str(tmp_path / "f"), "--episodes", "2",
                              "--json"])
    assert res.exit_code == 0, res.output
    folder = tmp_path / "f" / "episode_000002"
    assert (folder / "robot_state.csv").is_file() and not (folder / "spacemouse.csv").exists()
    assert json.loads(res.stdout)["episodes"][0]["frames"] == len(pd.read_csv(folder / "robot_state.csv"))
