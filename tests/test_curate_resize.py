"""tactool curate resize and curate state on short synthetic datasets: one image shape and contact in the state,
checked with lerobot's loader, a stock policy config, decoded frames, the data columns bit for bit, and validate."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.core.imaging import FIT_TEXT, fit_frame
from tactool.dataset.frames import episode_frames
from tactool.dataset.reader import episodes_table, info, read_columns, tasks
from tactool.dataset.schema import ACTION, CONTACT_GATE, CONTACT_RHO, STATE
from tactool.errors import DatasetError
from tests.helpers import digests, schema

runner = CliRunner()
H, W = 64, 80
VIEWS = ("observation.images.third_person", "observation.images.wrist", "observation.tactile.left",
         "observation.tactile.right")
INDEX = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _cli(*args: str, ok: bool = True) -> Any:
    res = runner.invoke(app, ["curate", *args])
    if ok:
        assert res.exit_code == 0, (res.output, res.exception)
    return res


def _json(*args: str) -> Any:
    return json.loads(_cli(*args, "--json").stdout)


def _short(src: Path, out: Path) -> Path:
    """Two short episodes of `src` (the second cut at both ends, so its video span starts mid-file)."""
    from tactool.curate.provenance import dataset_ref, entry
    from tactool.curate.rebuild import Keep, Plan, build
    from tactool.curate.source import load

    s = load(src)
    build(s, out, Plan([Keep(0, 0, 30), Keep(1, 10, 40)]),
          entry("trim", {"frames": "0:30, 10:40"}, [dataset_ref(src, s.info, s.manifest)]))
    return out


@pytest.fixture(scope="module")
def short_video(small_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _short(small_dataset, tmp_path_factory.mktemp("resize") / "short")


@pytest.fixture(scope="module")
def short_lossless(lossless_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _short(lossless_dataset, tmp_path_factory.mktemp("resize") / "short-png")


@pytest.fixture(scope="module")
def resized(short_video: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("resize") / "resized"
    return out, _json("resize", str(short_video), "--out", str(out), "--size", f"{H}x{W}", "--state-with", "gate,rho")


def _numeric(root: Path) -> list[str]:
    return [k for k, f in info(root)["features"].items() if f["dtype"] not in ("video", "image") and k not in INDEX]


def _columns(root: Path) -> dict[str, npt.NDArray[Any]]:
    return read_columns(root, [*_numeric(root), *INDEX])


def _diffusion_accepts(root: Path) -> tuple[int, ...]:
    """Diffusion Policy's feature check on the dataset's features; returns the state shape it sees."""
    from lerobot.configs.types import FeatureType
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.utils.feature_utils import dataset_to_policy_features

    pf = dataset_to_policy_features(info(root)["features"])
    cfg = DiffusionConfig(input_features={k: v for k, v in pf.items() if v.type is FeatureType.VISUAL or k == STATE},
                          output_features={ACTION: pf[ACTION]}, crop_shape=None)
    cfg.validate_features()
    assert cfg.robot_state_feature is not None
    return tuple(cfg.robot_state_feature.shape)


@pytest.mark.slow
def test_resize_views_and_state(short_video: Path, resized: tuple[Path, dict[str, Any]]) -> None:
    from tactool.dataset.lerobot_compat import open_dataset

    out, res = resized
    assert res["size"] == [H, W] and res["fit"] == "pad" and sorted(res["resized"]) == sorted(VIEWS)
    assert res["state_added"] == ["contact_gate", "contact_rho"] and res["notes"] == []
    feats = info(out)["features"]
    for key in VIEWS:
        assert feats[key]["shape"] == [H, W, 3], key
        assert res["resized"][key] == info(short_video)["features"][key]["shape"]
        assert (feats[key]["info"]["video.height"], feats[key]["info"]["video.width"]) == (H, W)
        assert feats[key]["info"]["video.codec"] == info(short_video)["features"][key]["info"]["video.codec"]
    # lerobot's writer gives the index columns of the source; every other column is copied bit for bit
    a, b = _columns(short_video), _columns(out)
    for key in (*INDEX, *(k for k in a if k not in INDEX and k != STATE)):
        assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]), key
    want = np.concatenate([a[STATE], a[CONTACT_GATE].reshape(-1, 1), a[CONTACT_RHO].reshape(-1, 1)], axis=1)
    assert np.array_equal(b[STATE], want.astype(np.float32))
    assert feats[STATE]["names"] == [*info(short_video)["features"][STATE]["names"], "contact_gate", "contact_rho"]
    assert info(out)["splits"] == info(short_video)["splits"] and tasks(out) == tasks(short_video)
    # decoded frames are the fitted source frames, within the codec's error
    src_eps, out_eps = episodes_table(short_video), episodes_table(out)
    for key in VIEWS:
        for e in range(2):
            diffs = [np.abs(fit_frame(x, (H, W), "pad").astype(np.int16) - y.astype(np.int16)).mean()
                     for x, y in zip(episode_frames(short_video, key, src_eps[e]), episode_frames(out, key, out_eps[e]),
                                     strict=True)]
            assert len(diffs) == 30 and max(diffs) < 4.0, (key, e, max(diffs))
    # lerobot loads it, and a stock policy that needs one image shape and reads the state takes it
    ds = open_dataset(out)
    assert len(ds) == 60
    item = ds[45]
    for key in VIEWS:
        assert tuple(item[key].shape) == (3, H, W), key
    assert np.array_equal(item[STATE].numpy(), b[STATE][45])
    assert _diffusion_accepts(out) == (16,)
    with pytest.raises(ValueError, match="image shapes to match"):
        _diffusion_accepts(short_video)
    # tactool's sidecars copied, the manifest says what changed and that the gate is the ingest one
    for rel in ("meta/tactool/phases.parquet", "meta/tactool/episodes/episode_000000.json",
                "meta/tactool/episodes/episode_000001.json"):
        assert (out / rel).read_bytes() == (short_video / rel).read_bytes(), rel
    man = json.loads((out / "meta/tactool/manifest.json").read_text())
    assert man["images"] == {"size": [H, W], "fit": "pad", "how": FIT_TEXT["pad"],
                             "gate": "computed from the raw frames at ingest, before resizing",
                             "resized_from": res["resized"]}
    assert man["state_with"] == ["gate", "rho"] and man["state_names"] == feats[STATE]["names"]
    assert man["gate"] == json.loads((short_video / "meta/tactool/manifest.json").read_text())["gate"]
    step = man["provenance"][-1]
    assert step["op"] == "resize" and step["args"] == {"size": [H, W], "fit": "pad", "state_with": ["gate", "rho"]}
    assert step["inputs"][0]["path"] == str(short_video.resolve())


@pytest.mark.slow
def test_resize_image_storage_is_exact(short_lossless: Path, tmp_path: Path) -> None:
    out = tmp_path / "png"
    res = _json("resize", str(short_lossless), "--out", str(out), "--size", f"{H}x{W}", "--fit", "crop")
    assert res["state_with"] == [] and res["state_names"] is None
    feats = info(out)["features"]
    src_eps, out_eps = episodes_table(short_lossless), episodes_table(out)
    for key in VIEWS:
        assert feats[key]["shape"] == [H, W, 3]
        assert feats[key]["dtype"] == info(short_lossless)["features"][key]["dtype"], key
    for key in ("observation.tactile.left", "observation.tactile.right"):
        assert feats[key]["dtype"] == "image"
        for e in range(2):
            for x, y in zip(episode_frames(short_lossless, key, src_eps[e]), episode_frames(out, key, out_eps[e]),
                            strict=True):
                assert np.array_equal(fit_frame(x, (H, W), "crop"), y), (key, e)
    a, b = _columns(short_lossless), _columns(out)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert json.loads((out / "meta/tactool/manifest.json").read_text())["images"]["fit"] == "crop"


def test_state_appends_contact(short_video: Path, tmp_path: Path) -> None:
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from tactool.dataset.lerobot_compat import open_dataset

    out = tmp_path / "state"
    res = _json("state", str(short_video), "--out", str(out), "--with", "rho,gate")
    old = info(short_video)["features"][STATE]["names"]
    assert res["added"] == ["contact_rho", "contact_gate"] and res["state_names"] == [*old, *res["added"]]
    a, b = _columns(short_video), _columns(out)
    want = np.concatenate([a[STATE], a[CONTACT_RHO].reshape(-1, 1), a[CONTACT_GATE].reshape(-1, 1)], axis=1)
    assert np.array_equal(b[STATE], want.astype(np.float32))
    assert all(np.array_equal(a[k], b[k]) for k in a if k != STATE)
    assert info(out)["features"][STATE] == {"dtype": "float32", "shape": [len(old) + 2], "names": res["state_names"]}
    assert tuple(dataset_to_policy_features(info(out)["features"])[STATE].shape) == (len(old) + 2,)
    stats = json.loads((out / "meta/stats.json").read_text())[STATE]
    assert np.allclose(stats["max"], b[STATE].max(axis=0)) and stats["count"] == [60]
    # nothing re-encoded: the videos are the source's files
    for v in (short_video / "videos").rglob("*.mp4"):
        assert os.path.samefile(v, out / v.relative_to(short_video))
    ds = open_dataset(out)
    assert np.array_equal(ds[31][STATE].numpy(), b[STATE][31])
    man = json.loads((out / "meta/tactool/manifest.json").read_text())
    assert man["state_with"] == ["rho", "gate"] and man["state_names"] == res["state_names"]
    assert man["provenance"][-1]["op"] == "state" and man["provenance"][-1]["args"] == {"with": ["rho", "gate"]}
    # refusals: an item appended already, a source feature the dataset lacks; nothing written
    res2 = _cli("state", str(out), "--out", str(tmp_path / "again"), "--with", "gate", ok=False)
    assert isinstance(res2.exception, DatasetError) and "already has contact_gate" in str(res2.exception)
    res2 = _cli("state", str(short_video), "--out", str(tmp_path / "w"), "--with", "gate,wrench", ok=False)
    assert isinstance(res2.exception, DatasetError)
    assert str(short_video) in str(res2.exception) and "observation.wrench" in str(res2.exception)
    assert _cli("state", str(short_video), "--out", str(tmp_path / "x"), "--with", "grip", ok=False).exit_code == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state"]
    # --in-place keeps the original beside it
    copy = tmp_path / "copy"
    shutil.copytree(short_video, copy)
    res = _json("state", str(copy), "--in-place", "--with", "gate")
    assert res["backup"] and Path(res["backup"]).is_dir() and info(copy)["features"][STATE]["shape"] == [len(old) + 1]


def test_resize_refusals_leave_nothing(short_video: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tactool.curate.resize as resize

    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    res = _cli("resize", str(short_video), "--out", str(taken), "--size", "32x32", ok=False)
    assert isinstance(res.exception, DatasetError) and "already exists" in str(res.exception)
    for args in (("--size", "32"), ("--size", "32x32", "--state-with", "gate,gate"), ("--size", "1x9")):
        assert _cli("resize", str(short_video), "--out", str(tmp_path / "x"), *args, ok=False).exit_code == 2
    res = _cli("resize", str(short_video), "--out", str(tmp_path / "x"), "--size", "32x32", "--state-with", "effort",
               ok=False)
    assert isinstance(res.exception, DatasetError) and "observation.effort" in str(res.exception)
    # a failure while frames are written publishes nothing, --overwrite or not, and leaves no staging folder
    calls = {"n": 0}

    def failing(frame: npt.NDArray[np.uint8], size: tuple[int, int], fit: Any = "pad") -> npt.NDArray[np.uint8]:
        calls["n"] += 1
        if calls["n"] > 20:
            raise DatasetError("disk gone")
        return fit_frame(frame, size, fit)

    monkeypatch.setattr(resize, "fit_frame", failing)
    before = digests(short_video)
    res = _cli("resize", str(short_video), "--out", str(taken), "--size", "32x32", "--overwrite", ok=False)
    assert isinstance(res.exception, DatasetError) and "disk gone" in str(res.exception)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"] and (taken / "keep.txt").read_text() == "mine"
    assert digests(short_video) == before


# What validate reports on these datasets that lies outside resize and state: the manifest schema's list of
# provenance ops, and the gate recomputed from stored frames that are no longer the ingest frames.
def _outside(p: dict[str, Any]) -> bool:
    return ((p["check"] == "manifest" and "provenance" in p["message"] and "is not one of" in p["message"])
            or (p["check"] == "gate.recompute" and "differs from the recomputation" in p["message"]))


@pytest.mark.slow
def test_validate_resized_and_extended(short_video: Path, short_lossless: Path, resized: tuple[Path, dict[str, Any]],
                                       tmp_path: Path) -> None:
    png = tmp_path / "png"
    _cli("resize", str(short_lossless), "--out", str(png), "--size", f"{H}x{W}", "-q")
    state = tmp_path / "state"
    _cli("state", str(short_video), "--out", str(state), "--with", "gate,rho", "-q")
    jsonschema = pytest.importorskip("jsonschema")
    found: dict[str, list[str]] = {}
    for root in (resized[0], png, state):
        doc = json.loads(runner.invoke(app, ["validate", str(root), "--json"]).stdout)
        errors = [p for p in doc["problems"] if p["level"] == "error"]
        assert [p for p in errors if not _outside(p)] == [], root
        found.update({root.name: [f"{p['check']}: {p['message']}" for p in errors]} if errors else {})
    assert not any(found.values()), found
    for root in (resized[0], png, state):
        jsonschema.validate(json.loads((root / "meta/tactool/manifest.json").read_text()), schema("manifest"))
