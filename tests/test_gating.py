"""`tactool gate`: recompute on stored frames, codec error against the raw frames, calibration of m and s."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.contact.calibrate import RestSpec, calibrate, robust_rest
from tactool.contact.codec_error import codec_error
from tactool.contact.recompute import RegateOptions, recompute
from tactool.core.gate import GateParams, gate
from tactool.dataset import phasefile as phases_io
from tactool.dataset.reader import episodes_table, manifest, read_columns
from tactool.errors import TactoolError
from tests import rawlog
from tests.helpers import imread, lerobot_dataset, schema, video_frames

LEFT, RIGHT = "observation.tactile.left", "observation.tactile.right"
VIEWS = {"left": LEFT, "right": RIGHT}
RHO, GATE = "observation.contact.rho", "observation.contact.gate"
runner = CliRunner()


def _np_rho(left: list[np.ndarray], right: list[np.ndarray]) -> np.ndarray:
    """Independent rho: int16 differences in numpy, the max of the two views, rho_0 = 0, a repeated
    (identical) frame holding the view's last delta."""
    def d(fr: list[np.ndarray]) -> np.ndarray:
        raw = np.array([0.0] + [np.abs(b.astype(np.int16) - a.astype(np.int16)).mean() / 255
                                for a, b in itertools.pairwise(fr)])
        return rawlog.held(raw, np.array([False] + [np.array_equal(a, b) for a, b in itertools.pairwise(fr)]))
    return np.maximum(d(left), d(right))


def _decode_all(root: Path, key: str) -> list[np.ndarray]:
    """Every frame of a key's (single) video file, with PyAV alone."""
    files = sorted((root / "videos" / key).rglob("*.mp4"))
    assert len(files) == 1
    return video_frames(files[0])


def test_recompute_lossless_equals_ingest(lossless_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "regated"
    res = recompute(lossless_dataset, out, RegateOptions())
    assert not res.codec_noise and set(res.storage.values()) == {"image"}
    before = read_columns(lossless_dataset, [RHO, GATE])
    after = read_columns(out, [RHO, GATE])
    # the same raw frames, losslessly stored: rho is bit-for-bit what conversion computed at ingest
    assert np.array_equal(before[RHO], after[RHO]) and np.array_equal(before[GATE], after[GATE])
    man = manifest(out)
    assert man is not None and man["gate"]["computed_from"] == "stored image frames (lossless)"
    ingest = manifest(lossless_dataset)
    assert ingest is not None and man["history"][-1]["command"] == "gate" and man["sources"] == ingest["sources"]
    jsonschema.validate(man, schema("manifest"))
    assert phases_io.read(out) is not None


def test_recompute_video_matches_decoded_frames(small_dataset: Path, tmp_path: Path) -> None:
    p = GateParams(m=0.003, s=0.002)
    res = recompute(small_dataset, tmp_path / "g", RegateOptions(params=p))
    assert res.codec_noise
    cols = read_columns(tmp_path / "g", [RHO, GATE])
    left, right = _decode_all(small_dataset, LEFT), _decode_all(small_dataset, RIGHT)
    eps = episodes_table(small_dataset)
    for ep in eps:
        s, e = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        want = _np_rho(left[s:e], right[s:e])
        got = cols[RHO][cols["episode_index"] == ep["episode_index"]]
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(cols[GATE][s:e], gate(want, p), rtol=1e-5, atol=1e-6)
    man = manifest(tmp_path / "g")
    assert man is not None and "codec" in man["gate"]["computed_from"] and man["gate"]["params"]["m"] == 0.003
    assert man["history"][-1]["replaced"]["computed_from"] == "raw tactile frames at ingest"


def test_recompute_resize(lossless_dataset: Path, tmp_path: Path) -> None:
    recompute(lossless_dataset, tmp_path / "r", RegateOptions(resize=32))
    from tactool.dataset.frames import episode_frames

    ep = episodes_table(lossless_dataset)[1]
    small = {k: [cv2.resize(f, (32, 32), interpolation=cv2.INTER_AREA)
                 for f in episode_frames(lossless_dataset, k, ep)] for k in (LEFT, RIGHT)}
    cols = read_columns(tmp_path / "r", [RHO])
    np.testing.assert_allclose(cols[RHO][cols["episode_index"] == 1], _np_rho(small[LEFT], small[RIGHT]),
                               rtol=1e-6, atol=1e-9)
    assert manifest(tmp_path / "r")["gate"]["resolution"] == "32x32"  # type: ignore[index]


def test_recompute_errors(small_dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(TactoolError, match=r"observation\.tactile\.nope"):
        recompute(small_dataset, tmp_path / "x", RegateOptions(views={"left": "observation.tactile.nope"}))
    with pytest.raises(TactoolError, match=r"observation\.state.*not an image"):
        recompute(small_dataset, tmp_path / "x", RegateOptions(views={"left": "observation.state"}))
    assert not (tmp_path / "x").exists()


def test_codec_error_lossless_is_zero(lossless_dataset: Path) -> None:
    rep = codec_error(lossless_dataset, VIEWS, GateParams())
    assert rep["frames"] > 400 and rep["abs_error"]["max"] == 0.0 and rep["gate_moved_share"] == 0.0
    assert rep["reference"].startswith("source logs")


def test_codec_error_video(small_dataset: Path, lossless_dataset: Path) -> None:
    rep = codec_error(small_dataset, VIEWS, GateParams())
    ref = codec_error(small_dataset, VIEWS, GateParams(), reference=lossless_dataset)
    # the lossless copy holds the same raw frames as the logs: the same answer either way
    assert rep["abs_error"] == ref["abs_error"] and rep["gate_moved_share"] == ref["gate_moved_share"]
    raw = read_columns(small_dataset, [RHO])
    assert rep["rho_raw"]["median"] == pytest.approx(np.median(raw[RHO][raw["frame_index"] >= 1]), rel=1e-6)
    # AV1 noise is of the order of rho itself and moves the steep gate on many frames
    assert rep["abs_error"]["median"] > 2e-4 and rep["gate_moved_share"] > 0.2
    assert rep["codec"]["codec"] == "av1"
    with pytest.raises(TactoolError, match="stored as video, not lossless"):
        codec_error(lossless_dataset, VIEWS, GateParams(), reference=small_dataset)


def test_calibrate_recovers_noise_floor() -> None:
    rng = np.random.default_rng(0)
    eps = {}
    for i in range(4):
        r = rng.normal(1e-3, 1e-4, 300).clip(0)
        r[100:160] = rng.uniform(4e-3, 2e-2, 60)  # contact events, far above the floor
        r[0] = 0.0
        eps[i] = r
    rep = calibrate(eps)
    assert rep["calibration"]["rest_frames"] == pytest.approx(4 * 239, abs=8)
    assert rep["params"]["m"] == pytest.approx(1e-3 + 2e-4, rel=0.05)
    assert rep["params"]["s"] == pytest.approx(1e-4, rel=0.1)
    assert rep["above_half"]["calibrated"]["rest"] < 0.05 and rep["above_half"]["calibrated"]["active"] == 1.0
    marked = calibrate(eps, [RestSpec.parse("0:1-99"), RestSpec.parse("2:200-299")])
    assert marked["calibration"]["rest_frames"] == 199 and marked["calibration"]["method"] == "marked rest frames"
    with pytest.raises(ValueError, match="EPISODE:FIRST-LAST"):
        RestSpec.parse("3-4")
    with pytest.raises(ValueError, match="episode 0 has 300 frames"):
        calibrate(eps, [RestSpec(0, 0, 400)])
    with pytest.raises(ValueError, match=r"\[9\]"):
        calibrate(eps, [RestSpec(9, 0, 4)])


def test_calibrate_gelsight_recordings(refdata: Path) -> None:
    """Real GelSight Mini press/slide recordings: the paper's constants open the gate on most frames; the
    quiet frames the robust rule finds sit far below the Xense noise floor the constants were made for."""
    from tactool.core.gate import frame_delta

    eps = {}
    for i, name in enumerate(("mini_example", "video_2")):
        files = sorted((refdata / "tactile_gsrobotics" / "decoded_png" / name).glob("frame_*.png"))
        frames = [imread(f)[..., ::-1].copy() for f in files]
        eps[i] = np.array([0.0] + [frame_delta(a, b) for a, b in itertools.pairwise(frames)])
    rep = calibrate(eps)
    assert 0.6 < rep["above_half"]["paper"]["all"] < 0.8  # ~70% of frames above 0.5 with (0.002, 0.001)
    rest = robust_rest(np.concatenate([r[1:] for r in eps.values()]))
    assert 30 < rest.sum() < 130  # the quiet stretch before the press and after the release
    assert rep["calibration"]["rest_rho_median"] < 5e-4 and rep["params"]["m"] < GateParams().m


def test_cli_gate_calibrate_convert(small_dataset: Path, small_logs: list[Path], tmp_path: Path) -> None:
    calib = tmp_path / "calib.json"
    r = runner.invoke(app, ["gate", "calibrate", str(small_dataset), "--write", str(calib), "--plot",
                            str(tmp_path / "curve.png"), "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert rep["written"] == str(calib) and (tmp_path / "curve.png").stat().st_size > 5000
    jsonschema.validate(json.loads(calib.read_text()), schema("gate-params"))
    # the default command: `tactool gate DATASET --out NEW` with the calibrated parameters
    r = runner.invoke(app, ["gate", str(small_dataset), "--out", str(tmp_path / "g"), "--params", str(calib),
                            "--json"])
    assert r.exit_code == 0, r.output
    man = manifest(tmp_path / "g")
    assert man is not None and man["gate"]["params"]["m"] == pytest.approx(rep["params"]["m"])
    assert man["gate"]["calibration"]["file"] == str(calib)
    r = runner.invoke(app, ["convert", str(small_logs[0]), "--out", str(tmp_path / "c"), "--gate-params",
                            str(calib), "--quiet"])
    assert r.exit_code == 0, r.output
    man = manifest(tmp_path / "c")
    assert man is not None and man["gate"]["params"]["s"] == pytest.approx(rep["params"]["s"])
    assert man["gate"]["calibration"]["method"].startswith("robust rule")
    cols = read_columns(tmp_path / "c", [RHO, GATE])
    np.testing.assert_allclose(cols[GATE], gate(cols[RHO], GateParams(**rep["params"])), rtol=1e-5, atol=1e-6)


def test_cli_gate_errors_and_in_place(lossless_dataset: Path, tmp_path: Path) -> None:
    import shutil

    r = runner.invoke(app, ["gate", str(lossless_dataset)])
    assert r.exit_code != 0
    ds = tmp_path / "ds"
    shutil.copytree(lossless_dataset, ds)
    r = runner.invoke(app, ["gate", "apply", str(ds), "--in-place", "--m", "0.01", "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    backup = Path(res["backup"])
    assert backup.is_dir() and backup.parent == tmp_path
    assert manifest(backup)["gate"]["params"]["m"] == 0.002  # type: ignore[index]
    assert manifest(ds)["gate"]["params"]["m"] == 0.01  # type: ignore[index]
    r = runner.invoke(app, ["gate", "codec-error", str(ds), "--json", "--episodes", "0"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["abs_error"]["max"] == 0.0
    r = runner.invoke(app, ["gate", "codec-error", str(ds), "--episodes", "x"])
    assert r.exit_code != 0


def _foreign(root: Path) -> Path:
    """A dataset lerobot writes by itself: two gel cameras as video under other names, no contact features."""
    img = {"dtype": "video", "shape": (48, 32, 3), "names": ["height", "width", "channels"]}
    features = {"observation.images.gel_l": img, "observation.images.gel_r": img,
                "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]}}
    rng = np.random.default_rng(0)
    base = rng.integers(60, 200, (48, 32, 3)).astype(np.int16)

    def frame(i: int) -> dict[str, Any]:
        press = 40 if 8 <= i < 14 else 0  # a press in the middle of each episode
        gel = np.clip(base + press + rng.integers(-2, 3, base.shape), 0, 255).astype(np.uint8)
        return {"observation.images.gel_l": gel, "observation.images.gel_r": gel[::-1].copy(),
                "observation.state": np.array([i, -i], dtype=np.float32), "task": "poke"}

    return lerobot_dataset(root, features, (20, 25), frame, repo_id="local/foreign", fps=30, use_videos=True)


def test_foreign_dataset_stats_then_gate(tmp_path: Path) -> None:
    from tactool.stats.run import StatsOptions, write_stats

    src = _foreign(tmp_path / "foreign")
    st = write_stats(src, tmp_path / "st0", StatsOptions())
    assert "gate" not in st and not (tmp_path / "st0" / "gate_stats.json").exists()
    assert (tmp_path / "st0" / "report.html").is_file()
    assert "missing_stream" not in st["warning_kinds"]  # gel_l, gel_r: recognised as tactile views
    r = runner.invoke(app, ["gate", "calibrate", str(src)])
    assert r.exit_code == 1 and "tactool gate" in str(r.exception)
    r = runner.invoke(app, ["gate", str(src), "--out", str(tmp_path / "g"), "--quiet", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["views"] == {"gel_l": "observation.images.gel_l", "gel_r": "observation.images.gel_r"}
    man = manifest(tmp_path / "g")
    assert man is not None and man["origin"] == "gate" and "codec" in man["gate"]["computed_from"]
    jsonschema.validate(man, schema("manifest"))
    st = write_stats(tmp_path / "g", tmp_path / "st1", StatsOptions())
    assert st["gate"]["rho"]["count"] == 43
    assert st["tactile"]["onsets_total"] >= 2  # the presses open the gate
    # codec-error needs raw frames: a foreign dataset has no source logs
    r = runner.invoke(app, ["gate", "codec-error", str(tmp_path / "g"), "--left", "observation.images.gel_l",
                            "--right", "observation.images.gel_r"])
    assert r.exit_code == 1 and "--reference" in str(r.exception)


def test_xense_recorder_keys_and_a_rho_far_below_the_operating_point(tmp_path: Path) -> None:
    """A dataset as a tactile lerobot fork records it (the tactile sensors as cameras named sensor_<serial>,
    next to a real camera): its tactile views are recognised without options, and a rho far below the
    gate's midpoint (here a nearly still gel, as long-GOP video gives) is a warning with the numbers that
    points to `tactool gate calibrate`."""
    img = {"dtype": "image", "shape": (24, 32, 3), "names": ["height", "width", "channels"]}
    features = {"observation.images.wrist_cam": img, "observation.images.sensor_OG000344": img,
                "observation.images.sensor_OG000345": img,
                "observation.state": {"dtype": "float32", "shape": (1,), "names": ["gripper.pos"]}}
    rng = np.random.default_rng(1)
    base = rng.integers(60, 200, (24, 32, 3)).astype(np.uint8)

    def frame(i: int) -> dict[str, Any]:
        gel = base.copy()
        gel[i % 24, i % 32, 0] ^= 1  # one subpixel off by a grey level: two differ between frames
        return {"observation.images.wrist_cam": rng.integers(0, 255, (24, 32, 3), dtype=np.uint8),
                "observation.images.sensor_OG000344": gel, "observation.images.sensor_OG000345": gel.copy(),
                "observation.state": np.array([0.5], dtype=np.float32), "task": "grasp"}

    src = lerobot_dataset(tmp_path / "xense", features, (20, 25), frame, repo_id="local/xense", fps=30,
                          use_videos=False)
    r = runner.invoke(app, ["gate", str(src), "--out", str(tmp_path / "g"), "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["views"] == {"sensor_OG000344": "observation.images.sensor_OG000344",
                            "sensor_OG000345": "observation.images.sensor_OG000345"}
    assert len(res["warnings"]) == 1 and "below the gate's midpoint m = 0.002" in res["warnings"][0]
    assert f"tactool gate calibrate {src}" in res["warnings"][0]
    cols = read_columns(tmp_path / "g", [RHO, "observation.contact.delta"])
    assert cols["observation.contact.delta"].shape[1] == 2
    np.testing.assert_allclose(cols[RHO][cols["frame_index"] >= 1], 2 / (24 * 32 * 3 * 255), rtol=1e-5)  # 590x < m
    # the gated dataset validates, and its tactile latents are the recognised views
    r = runner.invoke(app, ["validate", str(tmp_path / "g"), "--json"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["tsne", str(tmp_path / "g"), "--out", str(tmp_path / "ts"), "--encoder", "pixels",
                            "--json"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "ts" / "embedding.parquet").is_file()
