"""write_columns: replace/add float columns in LeRobot v3.0 datasets, checked with lerobot's own loader."""

from __future__ import annotations

import json
import runpy
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow.parquet as pq
import pytest

from tactool.core.gate import gate
from tactool.dataset import edit
from tactool.dataset.edit import NewColumn, write_columns
from tactool.dataset.lerobot_compat import open_dataset
from tactool.dataset.schema import CONTACT_DELTA, CONTACT_GATE, CONTACT_RHO
from tactool.errors import DatasetError
from tests.helpers import SHARED, digests, lerobot_dataset

KEYS = (CONTACT_DELTA, CONTACT_RHO, CONTACT_GATE)
FEATURES = {
    CONTACT_DELTA: {"dtype": "float32", "shape": [2], "names": ["left", "right"]},
    CONTACT_RHO: {"dtype": "float32", "shape": [1], "names": ["rho"]},
    CONTACT_GATE: {"dtype": "float32", "shape": [1], "names": ["gate"]},
}


def _lengths(root: Path) -> dict[int, int]:
    t = pq.read_table(sorted((root / "meta/episodes").rglob("*.parquet"))[0], columns=["episode_index", "length"])
    return dict(zip(t["episode_index"].to_pylist(), t["length"].to_pylist(), strict=True))


def _gate_columns(lengths: dict[int, int], seed: int = 0) -> tuple[list[NewColumn], dict[str, dict[int, Any]]]:
    """Known delta/rho/gate arrays that satisfy the contract: rho_0 = 0, gate = the paper's mapping of rho."""
    rng = np.random.default_rng(seed)
    vals: dict[str, dict[int, npt.NDArray[np.float32]]] = {k: {} for k in KEYS}
    for e, n in lengths.items():
        d = rng.uniform(0.0, 0.006, (n, 2)).astype(np.float32)
        d[0] = 0.0
        rho = d.max(axis=1, keepdims=True)
        vals[CONTACT_DELTA][e] = d
        vals[CONTACT_RHO][e] = rho
        vals[CONTACT_GATE][e] = gate(rho).astype(np.float32)
    return [NewColumn(k, FEATURES[k], vals[k]) for k in KEYS], vals


def _loaded(root: Path) -> dict[str, npt.NDArray[Any]]:
    hf = open_dataset(root).hf_dataset.with_format("numpy")
    return {k: np.asarray(hf[k]) for k in ("episode_index", "frame_index", *KEYS)}


def _check_values(root: Path, vals: dict[str, dict[int, Any]]) -> None:
    got = _loaded(root)
    for k in KEYS:
        want = np.stack([vals[k][int(e)][int(f)] for e, f in zip(got["episode_index"], got["frame_index"],
                                                                    strict=True)])
        assert np.array_equal(got[k].reshape(want.shape), want), k


def _check_stats_entry(entry: dict[str, Any], pooled: npt.NDArray[np.float32]) -> None:
    assert entry["count"] == [len(pooled)]
    for name, fn in (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std)):
        assert np.allclose(entry[name], fn(pooled.astype(np.float64), axis=0), rtol=1e-5, atol=1e-9), name


def test_replace_gate_columns(small_dataset: Path, tmp_path: Path) -> None:
    before = digests(small_dataset)
    lengths = _lengths(small_dataset)
    cols, vals = _gate_columns(lengths)
    side = {"meta/tactool/manifest.json": b'{"edited": true}\n', "meta/tactool/notes/new.txt": b"fresh"}
    res = write_columns(small_dataset, tmp_path / "out", cols, sidecars=side)
    out = tmp_path / "out"
    assert res.out == out and res.backup is None
    assert digests(small_dataset) == before, "the source changed"
    assert not list(tmp_path.glob(".*tactool-partial"))
    assert {"meta/info.json", "meta/stats.json"} <= set(res.rewritten) and set(side) <= set(res.rewritten)
    for name, blob in side.items():
        assert (out / name).read_bytes() == blob

    _check_values(out, vals)
    # every other column of every parquet file is identical, in the same order and row groups
    for f in sorted(small_dataset.rglob("*")):
        rel = f.relative_to(small_dataset)
        if not f.is_file() or rel.as_posix() in side or rel.as_posix() in ("meta/info.json", "meta/stats.json"):
            continue
        if f.suffix != ".parquet":
            assert f.read_bytes() == (out / rel).read_bytes(), rel
            continue
        a, b = pq.read_table(f), pq.read_table(out / rel)
        assert a.column_names == b.column_names, rel
        if rel.parts[0] == "data":
            assert rel.as_posix() in res.rewritten
            assert a.drop_columns(list(KEYS)).equals(b.drop_columns(list(KEYS)))
            assert pq.ParquetFile(f).metadata.num_row_groups == pq.ParquetFile(out / rel).metadata.num_row_groups
        elif rel.parts[:2] == ("meta", "episodes"):
            mine = [c for c in a.column_names if c.split("/")[:2] in (["stats", k] for k in KEYS)]
            assert a.drop_columns(mine).equals(b.drop_columns(mine))
            for e, row in zip(b["episode_index"].to_pylist(), b.to_pylist(), strict=True):
                assert row[f"stats/{CONTACT_RHO}/count"] == [lengths[e]]
                assert row[f"stats/{CONTACT_DELTA}/max"] == pytest.approx(vals[CONTACT_DELTA][e].max(axis=0))
        else:
            assert f.read_bytes() == (out / rel).read_bytes(), rel
    # videos: the same bytes, hardlinked
    videos = sorted((small_dataset / "videos").rglob("*.mp4"))
    assert videos and res.linked >= len(videos)
    for v in videos:
        w = out / v.relative_to(small_dataset)
        assert w.stat().st_ino == v.stat().st_ino and w.read_bytes() == v.read_bytes()
    # info.json: only the touched features differ
    old_info, new_info = (json.loads((r / "meta/info.json").read_text()) for r in (small_dataset, out))
    assert list(old_info["features"]) == list(new_info["features"])
    assert {k: v for k, v in old_info.items() if k != "features"} == {k: v for k, v in new_info.items()
                                                                       if k != "features"}
    for k, v in new_info["features"].items():
        assert v == (FEATURES[k] if k in KEYS else old_info["features"][k])
    old_stats, new_stats = (json.loads((r / "meta/stats.json").read_text()) for r in (small_dataset, out))
    assert {k: v for k, v in old_stats.items() if k not in KEYS} == {k: v for k, v in new_stats.items()
                                                                      if k not in KEYS}
    for k in KEYS:
        _check_stats_entry(new_stats[k], np.concatenate([vals[k][e] for e in sorted(lengths)]))
    # items decode, videos included
    ds = open_dataset(out)
    last = ds[len(ds) - 1]
    assert all(key in last for key in ds.meta.video_keys)
    e_last = int(last["episode_index"])
    assert float(last[CONTACT_RHO]) == pytest.approx(float(vals[CONTACT_RHO][e_last][-1, 0]))


def test_result_passes_the_contract_checker(small_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    tool = SHARED / "tools" / "check_dataset.py"
    if not tool.is_file():
        pytest.skip("../shared/tools/check_dataset.py is not present")
    lengths = _lengths(small_dataset)
    out = write_columns(small_dataset, tmp_path / "out", _gate_columns(lengths, seed=4)[0]).out
    # in this process: a fresh interpreter would spend most of the time importing torch again
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setattr(sys, "argv", [str(tool), str(out), "--episodes", str(len(lengths))])
    rc = runpy.run_path(str(tool), run_name="check_dataset")["main"]()
    assert rc == 0, capsys.readouterr().out


def test_rewriting_the_stored_values_reproduces_lerobots_files(small_dataset: Path, tmp_path: Path) -> None:
    """The source was written by lerobot's recorder: writing its own values back must give its stats exactly."""
    t = pq.read_table(sorted((small_dataset / "data").rglob("*.parquet"))[0])
    ep = t["episode_index"].to_numpy()
    cols = []
    for k in KEYS:
        arr = np.asarray(t[k].to_pylist(), dtype=np.float32).reshape(len(ep), -1)
        cols.append(NewColumn(k, FEATURES[k], {int(e): arr[ep == e] for e in np.unique(ep)}))
    out = tmp_path / "same"
    write_columns(small_dataset, out, cols)
    for name in ("meta/stats.json", "meta/info.json"):
        assert json.loads((out / name).read_text()) == json.loads((small_dataset / name).read_text()), name
    for f in sorted(small_dataset.rglob("*.parquet")):
        a, b = pq.read_table(f), pq.read_table(out / f.relative_to(small_dataset))
        assert a.equals(b), f
        hf_a, hf_b = (json.loads((x.schema.metadata or {}).get(b"huggingface", b"{}")) for x in (a, b))
        assert hf_a.get("info") == hf_b.get("info")


def _foreign_dataset(root: Path) -> Path:
    """A dataset lerobot writes by itself: no contact features, a video, an image and a state."""
    features = {
        "observation.images.cam": {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
        "observation.tactile.left": {"dtype": "image", "shape": (16, 16, 3),
                                     "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
    }
    rng = np.random.default_rng(3)

    def frame(i: int) -> dict[str, Any]:
        return {"observation.images.cam": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
                "observation.tactile.left": rng.integers(0, 256, (16, 16, 3), dtype=np.uint8),
                "observation.state": np.full(3, i, dtype=np.float32), "task": "poke"}

    return lerobot_dataset(root, features, (10, 12), frame, repo_id="local/foreign", fps=30, use_videos=True)


def test_foreign_dataset_gets_the_gate_columns(tmp_path: Path) -> None:
    src = _foreign_dataset(tmp_path / "foreign")
    before = digests(src)
    lengths = _lengths(src)
    assert lengths == {0: 10, 1: 12}
    cols, vals = _gate_columns(lengths, seed=1)
    res = write_columns(src, tmp_path / "gated", cols)
    assert digests(src) == before
    out = res.out
    _check_values(out, vals)
    info = json.loads((out / "meta/info.json").read_text())
    names = list(info["features"])
    # new features sit before lerobot's own columns, as LeRobotDataset.create orders them
    assert names.index(CONTACT_GATE) < names.index("timestamp")
    assert [info["features"][k] for k in KEYS] == [FEATURES[k] for k in KEYS]
    data = pq.read_table(sorted((out / "data").rglob("*.parquet"))[0])
    assert data.column_names.index(CONTACT_GATE) + 1 == data.column_names.index("timestamp")
    assert str(data.schema.field(CONTACT_RHO).type) == "float"
    assert data.schema.field(CONTACT_DELTA).type.list_size == 2
    old = pq.read_table(sorted((src / "data").rglob("*.parquet"))[0])
    assert old.equals(data.drop_columns(list(KEYS)))  # the image column too
    ds = open_dataset(out)
    item = ds[11]
    assert tuple(item["observation.images.cam"].shape) == (3, 64, 64)
    assert tuple(item["observation.tactile.left"].shape) == (3, 16, 16)
    assert float(item[CONTACT_GATE]) == pytest.approx(float(vals[CONTACT_GATE][1][1, 0]))
    for k in KEYS:
        pooled = np.concatenate([vals[k][e] for e in sorted(lengths)])
        assert np.allclose(ds.meta.stats[k]["mean"], pooled.mean(axis=0), rtol=1e-5)
    ep = pq.read_table(sorted((out / "meta/episodes").rglob("*.parquet"))[0])
    assert ep.column_names.index(f"stats/{CONTACT_GATE}/q99") < ep.column_names.index("stats/timestamp/min")
    for v in (src / "videos").rglob("*.mp4"):
        assert (out / v.relative_to(src)).stat().st_ino == v.stat().st_ino


def test_in_place_keeps_a_backup(small_dataset: Path, tmp_path: Path) -> None:
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    before = digests(ds)
    stale = _loaded(ds)  # datasets caches what it loaded: the edit must not be hidden behind that cache
    cols, vals = _gate_columns(_lengths(ds), seed=2)
    res = write_columns(ds, None, cols, in_place=True)
    assert res.out == ds and res.backup is not None
    assert res.backup.parent == tmp_path and res.backup.name.startswith("ds.backup-")
    assert len(res.backup.name) == len("ds.backup-20250101T000000")
    assert digests(res.backup) == before
    assert not list(tmp_path.glob(".*tactool-partial"))
    _check_values(ds, vals)
    assert not np.array_equal(stale[CONTACT_RHO], _loaded(ds)[CONTACT_RHO])


def test_rows_must_cover_every_frame_once(small_dataset: Path, tmp_path: Path) -> None:
    import pyarrow as pa

    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    f = sorted((ds / "data").rglob("*.parquet"))[0]
    t = pq.read_table(f)
    fi = t["frame_index"].to_numpy().copy()
    fi[1] = fi[0]
    pq.write_table(t.set_column(t.column_names.index("frame_index"), "frame_index", pa.array(fi)), f)
    cols, _ = _gate_columns(_lengths(ds))
    with pytest.raises(DatasetError, match=r"episode \d+: frame 0 occurs 2 times"):
        write_columns(ds, tmp_path / "out", cols)
    assert not (tmp_path / "out").exists()


def test_out_exists_needs_overwrite(small_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    cols, _ = _gate_columns(_lengths(small_dataset))
    with pytest.raises(DatasetError, match="already exists"):
        write_columns(small_dataset, out, cols)
    assert [p.name for p in out.iterdir()] == ["keep.txt"] and not list(tmp_path.glob(".*"))
    write_columns(small_dataset, out, cols, overwrite=True)
    assert not (out / "keep.txt").exists() and (out / "meta/info.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_bad_targets_are_refused(small_dataset: Path, tmp_path: Path) -> None:
    cols, _ = _gate_columns(_lengths(small_dataset))
    for out in (small_dataset, small_dataset / "edited"):
        with pytest.raises(DatasetError, match="outside the source"):
            write_columns(small_dataset, out, cols, overwrite=True)
    with pytest.raises(DatasetError, match="contain"):
        write_columns(small_dataset, small_dataset.parent, cols, overwrite=True)
    with pytest.raises(DatasetError, match="not a LeRobot dataset"):
        write_columns(tmp_path, tmp_path / "x", cols)
    assert not (small_dataset / "edited").exists()


def test_wrong_length_names_the_episode(small_dataset: Path, tmp_path: Path) -> None:
    before = digests(small_dataset)
    lengths = _lengths(small_dataset)
    cols, vals = _gate_columns(lengths)
    short = dict(vals[CONTACT_RHO])
    short[2] = short[2][:-3]
    bad = [cols[0], NewColumn(CONTACT_RHO, FEATURES[CONTACT_RHO], short), cols[2]]
    with pytest.raises(DatasetError, match=rf"episode 2: .*{lengths[2] - 3} rows, the episode has {lengths[2]}"):
        write_columns(small_dataset, tmp_path / "out", bad)
    assert not list(tmp_path.iterdir())
    assert digests(small_dataset) == before


def test_missing_episode(small_dataset: Path, tmp_path: Path) -> None:
    cols, vals = _gate_columns(_lengths(small_dataset))
    gone = {e: v for e, v in vals[CONTACT_GATE].items() if e != 3}
    with pytest.raises(DatasetError, match="no values for episode 3"):
        write_columns(small_dataset, tmp_path / "out", [cols[0], cols[1], NewColumn(CONTACT_GATE,
                                                                                    FEATURES[CONTACT_GATE], gone)])
    assert not list(tmp_path.iterdir())


def test_bad_specs(small_dataset: Path, tmp_path: Path) -> None:
    cols, vals = _gate_columns(_lengths(small_dataset))
    for key, spec, match in (("timestamp", FEATURES[CONTACT_RHO], "lerobot manages"),
                             ("observation.tactile.left", FEATURES[CONTACT_RHO], "only float"),
                             (CONTACT_RHO, {"dtype": "int64", "shape": [1]}, "dtype"),
                             (CONTACT_RHO, {"dtype": "float32", "shape": [2, 2]}, "shape"),
                             (CONTACT_RHO, {"dtype": "float32", "shape": [1], "names": ["a", "b"]}, "names")):
        with pytest.raises(DatasetError, match=match):
            write_columns(small_dataset, tmp_path / "out", [NewColumn(key, spec, vals[CONTACT_RHO])])
    wide = NewColumn(CONTACT_RHO, FEATURES[CONTACT_DELTA], vals[CONTACT_RHO])
    with pytest.raises(DatasetError, match=r"episode 0: .*shape"):
        write_columns(small_dataset, tmp_path / "out", [wide])
    with pytest.raises(DatasetError, match="sidecar"):
        write_columns(small_dataset, tmp_path / "out", cols, sidecars={"../escape.json": b""})
    assert not list(tmp_path.iterdir())


def test_failure_while_writing_leaves_nothing(small_dataset: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    before = digests(small_dataset)
    cols, _ = _gate_columns(_lengths(small_dataset))

    def broken(*args: Any) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(edit, "_rewrite_episodes", broken)
    with pytest.raises(DatasetError, match="disk full"):
        write_columns(small_dataset, tmp_path / "out", cols)
    assert not list(tmp_path.iterdir())
    assert digests(small_dataset) == before
