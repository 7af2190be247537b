"""`tactool validate`: a clean dataset passes; a copy broken in one way at a time fails in the right check,
through the library and the CLI; a LeRobot dataset tactool did not write gets the checks that apply."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.errors import DatasetError
from tactool.validate import NOT_TACTOOL, validate
from tests.helpers import lerobot_dataset

runner = CliRunner()
DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"


def _copy(src: Path, tmp_path: Path, name: str = "ds") -> Path:
    return Path(shutil.copytree(src, tmp_path / name))


def _error_checks(report: dict[str, Any]) -> set[str]:
    return {p["check"] for p in report["problems"] if p["level"] == "error"}


def _cli(*args: str) -> tuple[int, dict[str, Any]]:
    res = runner.invoke(app, ["validate", *args, "--json"])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.output
    return res.exit_code, json.loads(res.stdout)


def _row(table: pa.Table, episode: int, frame: int) -> int:
    ep = table.column("episode_index").to_numpy()
    fi = table.column("frame_index").to_numpy()
    return int(np.flatnonzero((ep == episode) & (fi == frame))[0])


def _set_column(table: pa.Table, key: str, values: np.ndarray, dtype: pa.DataType | None = None) -> pa.Table:
    """`values` (N,) or (N, n) as the column `key`, keeping its layout (scalar or fixed-size list)."""
    field = table.schema.field(key)
    t = field.type
    value_type = dtype or (t.value_type if pa.types.is_fixed_size_list(t) else t)
    if pa.types.is_fixed_size_list(t):
        arr: pa.Array = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), value_type), t.list_size)
    else:
        arr = pa.array(values.reshape(-1), value_type)
    return table.set_column(table.schema.get_field_index(key), pa.field(key, arr.type), arr)


def _column(table: pa.Table, key: str) -> np.ndarray:
    col = table.column(key).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        return col.flatten().to_numpy().reshape(len(col), -1).copy()
    return col.to_numpy().copy()


def _edit_data(root: Path, edit: Callable[[pa.Table], pa.Table]) -> None:
    f = root / DATA
    pq.write_table(edit(pq.read_table(f)), f)


def _edit_json(path: Path, edit: Callable[[Any], None]) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc, indent=1))


# ---------------------------------------------------------------- the deliberate breakages, one each


def _delete_video(root: Path) -> None:
    (root / "videos/observation.tactile.right/chunk-000/file-000.mp4").unlink()


def _truncate_video(root: Path) -> None:
    """The wrist video without its last 5 frames (packets remuxed, nothing re-encoded)."""
    import av

    path = root / "videos/observation.images.wrist/chunk-000/file-000.mp4"
    tmp = path.with_name("cut.mp4")
    with av.open(str(path)) as src, av.open(str(tmp), "w", format="mp4") as dst:
        stream = src.streams.video[0]
        out = dst.add_stream_from_template(stream, opaque=True)
        packets = [p for p in src.demux(stream) if p.size]
        for p in packets[:-5]:
            p.stream = out
            dst.mux(p)
    tmp.replace(path)


def _shift_timestamp(root: Path) -> None:
    def edit(t: pa.Table) -> pa.Table:
        ts = _column(t, "timestamp")
        ts[_row(t, 1, 5)] += 0.005
        return _set_column(t, "timestamp", ts)

    _edit_data(root, edit)


def _nan_state(root: Path) -> None:
    def edit(t: pa.Table) -> pa.Table:
        x = _column(t, "observation.state")
        x[_row(t, 2, 10), 3] = np.nan
        return _set_column(t, "observation.state", x)

    _edit_data(root, edit)


def _wrong_stats(root: Path) -> None:
    _edit_json(root / "meta/stats.json", lambda s: s["action"]["max"].__setitem__(0, s["action"]["max"][0] + 0.5))
    f = root / EPISODES
    t = pq.read_table(f)
    rows = t.to_pylist()
    rows[2]["stats/observation.state/mean"][7] *= 1.01
    pq.write_table(pa.Table.from_pylist(rows, schema=t.schema), f)


def _swap_gate(root: Path) -> None:
    """Two gate values of episode 0 swapped: the stats stay the same, g(rho) no longer holds."""
    def edit(t: pa.Table) -> pa.Table:
        g = _column(t, "observation.contact.gate")
        a, b = _row(t, 0, 3), int(np.argmax(np.where(t.column("episode_index").to_numpy() == 0, g, -1)))
        assert g[a] != g[b]
        g[[a, b]] = g[[b, a]]
        return _set_column(t, "observation.contact.gate", g)

    _edit_data(root, edit)


def _swap_contact_rows(root: Path) -> None:
    """delta, rho and g of two frames of episode 1 swapped together: consistent, but not the frames' own."""
    def edit(t: pa.Table) -> pa.Table:
        rho = _column(t, "observation.contact.rho")
        ep = t.column("episode_index").to_numpy()
        a, b = _row(t, 1, 2), int(np.argmax(np.where(ep == 1, rho, -1)))
        assert rho[a] != rho[b]
        for key in ("observation.contact.delta", "observation.contact.rho", "observation.contact.gate"):
            x = _column(t, key)
            x[[a, b]] = x[[b, a]]
            t = _set_column(t, key, x)
        return t

    _edit_data(root, edit)


def _break_manifest(root: Path) -> None:
    _edit_json(root / "meta/tactool/manifest.json", lambda m: m["sources"][1].pop("sha256"))


def _delete_episode_meta(root: Path) -> None:
    (root / "meta/tactool/episodes/episode_000002.json").unlink()


def _state_float64(root: Path) -> None:
    """A consistent LeRobot dataset (info.json and parquet agree), but not tactool's float32 state."""
    _edit_json(root / "meta/info.json", lambda i: i["features"]["observation.state"].__setitem__("dtype", "float64"))
    _edit_data(root, lambda t: _set_column(t, "observation.state", _column(t, "observation.state"), pa.float64()))


# (name, breakage, the check that must catch it, words of its message, on the lossless dataset)
BROKEN = [
    ("video-missing", _delete_video, "videos", "video file missing", False),  # load says so too
    ("video-truncated", _truncate_video, "videos", "frames in [", False),
    ("timestamp", _shift_timestamp, "rows", "off the grid", False),
    ("nan-state", _nan_state, "finite", "is nan", False),
    ("stats", _wrong_stats, "stats", "the data give", False),
    ("gate", _swap_gate, "gate", "not g(rho)", False),
    ("gate-recompute", _swap_contact_rows, "gate.recompute", "recomputation", True),
    ("manifest", _break_manifest, "manifest", "'sha256' is a required property", False),
    ("episode-meta", _delete_episode_meta, "episode_meta", "missing", False),
    ("dtype", _state_float64, "profile", "dtype is float64", False),
]


@pytest.fixture
def datasets(small_dataset: Path, lossless_dataset: Path) -> dict[bool, Path]:
    return {False: small_dataset, True: lossless_dataset}


def test_clean_dataset_has_no_problems(small_dataset: Path) -> None:
    seen: list[str] = []
    report = validate(small_dataset, progress=lambda check, done, total: seen.append(check))
    assert report.problems == [], [p.message for p in report.problems]
    assert report.tactool and report.episodes == [0, 1, 2, 3] and report.frames > 400
    assert {"load", "features", "profile", "rows", "videos", "finite", "stats", "gate", "phases", "manifest",
            "episode_meta"} <= set(report.checked)
    skipped = {s.check: s.reason for s in report.skipped}
    assert "lossy video" in skipped["gate.recompute"] and "images" in skipped
    assert "videos" in seen  # progress reached the caller


def test_lossless_dataset_recomputes_the_gate(lossless_dataset: Path) -> None:
    report = validate(lossless_dataset)
    assert report.problems == [], [p.message for p in report.problems]
    assert {"images", "gate.recompute"} <= set(report.checked)


@pytest.mark.parametrize(("name", "breakage", "check", "words", "lossless"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_copy_is_caught_by_its_check(tmp_path: Path, datasets: dict[bool, Path], name: str,
                                            breakage: Callable[[Path], None], check: str, words: str,
                                            lossless: bool) -> None:
    root = _copy(datasets[lossless], tmp_path)
    breakage(root)
    code, report = _cli(str(root))
    assert code == 1
    assert report["ok"] is False and report["errors"] >= 1
    also = {"load"} if name == "video-missing" else set()  # lerobot itself would not load it locally
    assert _error_checks(report) == {check, *also}, report["problems"]
    messages = [p["message"] for p in report["problems"] if p["check"] == check]
    assert any(words in m for m in messages), messages


def test_problems_name_file_episode_frame_key(tmp_path: Path, small_dataset: Path) -> None:
    root = _copy(small_dataset, tmp_path)
    _nan_state(root)
    _wrong_stats(root)
    report = validate(root, videos=False)
    nan = next(p for p in report.errors if p.check == "finite")
    assert (nan.file, nan.episode, nan.frame, nan.key) == (DATA, 2, 10, "observation.state")
    assert nan.message.startswith(f"{DATA}, episode 2, frame 10, observation.state: [joint_4] is nan")
    # the NaN episode's state stats are not compared (finite reports it); the edited ones are
    assert any("observation.state: holds non-finite" in s.reason for s in report.skipped)
    stats = {(p.file, p.key) for p in report.errors if p.check == "stats"}
    assert stats == {("meta/stats.json", "action")}
    assert {s.check: s.reason for s in report.skipped}["videos"] == "disabled (--no-videos)"


def test_every_problem_at_once(tmp_path: Path, small_dataset: Path) -> None:
    root = _copy(small_dataset, tmp_path)
    for breakage in (_delete_video, _shift_timestamp, _break_manifest, _delete_episode_meta):
        breakage(root)
    assert {p.check for p in validate(root).errors} == {"load", "videos", "rows", "manifest", "episode_meta"}


def test_episodes_selection(tmp_path: Path, small_dataset: Path) -> None:
    root = _copy(small_dataset, tmp_path)
    _shift_timestamp(root)  # episode 1
    report = validate(root, episodes=[0, 2], videos=False, gate=False)
    assert report.problems == [] and report.episodes == [0, 2]
    assert any(s.check == "stats" and "meta/stats.json" in s.reason for s in report.skipped)
    assert [p.episode for p in validate(root, episodes=[1], videos=False).errors] == [1]
    with pytest.raises(DatasetError, match="no episode 9"):
        validate(root, episodes=[9])


def test_warnings_fail_only_with_strict(tmp_path: Path, small_dataset: Path) -> None:
    root = _copy(small_dataset, tmp_path)
    _edit_json(root / "meta/tactool/manifest.json",
               lambda m: m["sources"][0].__setitem__("size_bytes", m["sources"][0]["size_bytes"] + 1))
    code, report = _cli(str(root), "--no-videos")
    assert code == 0 and report["errors"] == 0 and report["warnings"] == 1
    assert "bytes now, the manifest records" in report["problems"][0]["message"]
    code, report = _cli(str(root), "--no-videos", "--strict")
    assert code == 1 and report["ok"] is False


def test_human_output(tmp_path: Path, small_dataset: Path) -> None:
    root = _copy(small_dataset, tmp_path)
    _delete_episode_meta(root)
    res = runner.invoke(app, ["validate", str(root), "--no-videos", "--no-gate"])
    assert res.exit_code == 1
    out = " ".join(res.stdout.split())
    assert "episode_meta" in out and "episode_000002.json" in out and "FAILED: 1 error(s)" in out
    assert "videos: disabled (--no-videos)" in out


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not a LeRobot dataset"):
        validate(tmp_path)
    res = runner.invoke(app, ["validate", str(tmp_path / "nowhere")])
    assert res.exit_code == 1 and isinstance(res.exception, DatasetError)
    res = runner.invoke(app, ["validate", str(tmp_path), "--episodes", "a,b"])
    assert res.exit_code == 2


def test_unreadable_info_is_one_problem_and_the_rest_skipped(tmp_path: Path) -> None:
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta/info.json").write_text("{ not json")
    report = validate(tmp_path)
    assert [(p.check, p.file) for p in report.errors] == [("load", "meta/info.json")]
    assert report.checked == [] and {s.check for s in report.skipped} >= {"rows", "stats", "manifest"}


def _plain_lerobot_dataset(root: Path) -> Path:
    """Two episodes written by lerobot itself: no tactool sidecars, no images, no contact features."""
    features = {"observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
                "action": {"dtype": "float32", "shape": (2,), "names": ["vx", "vy"]}}
    rng = np.random.default_rng(0)

    def frame(_: int) -> dict[str, Any]:
        return {"observation.state": rng.normal(size=3).astype(np.float32),
                "action": rng.normal(size=2).astype(np.float32), "task": "reach"}

    return lerobot_dataset(root, features, (12, 7), frame, repo_id="local/plain", fps=10, use_videos=False)


def test_lerobot_dataset_not_written_by_tactool(tmp_path: Path) -> None:
    root = _plain_lerobot_dataset(tmp_path / "plain")
    report = validate(root)
    assert report.problems == [], [p.message for p in report.problems]
    assert not report.tactool and report.frames == 19
    assert {"load", "features", "rows", "finite", "stats"} <= set(report.checked)
    skipped = {s.check: s.reason for s in report.skipped}
    for check in ("profile", "phases", "manifest", "episode_meta"):
        assert skipped[check] == NOT_TACTOOL
    assert "no observation.contact.gate" in skipped["gate"] and skipped["videos"] == "no video features"
    res = runner.invoke(app, ["validate", str(root)])
    assert res.exit_code == 0 and "not written by tactool" in res.stdout
    # the LeRobot checks still bite on such a dataset
    _edit_json(root / "meta/info.json", lambda i: i.__setitem__("total_frames", 20))
    code, out = _cli(str(root))
    assert code == 1 and _error_checks(out) == {"rows"}
