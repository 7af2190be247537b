"""tactool curate: filter, trim, split, merge and label on synthetic datasets, checked with lerobot's own loader
and decoded frames; refusals; provenance after every step."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.curate.split import assign
from tactool.dataset.edit import NewColumn, write_columns
from tactool.dataset.frames import frame_at
from tactool.dataset.lerobot_compat import open_dataset
from tactool.dataset.reader import episodes_table, info, read_columns
from tactool.dataset.schema import ACTION, CONTACT_GATE, CONTACT_RHO, EPISODE_META, SPACEMOUSE
from tactool.errors import DatasetError
from tests.helpers import digests, run_tactool, schema

runner = CliRunner()
VIDEO_KEYS = ("observation.images.third_person", "observation.images.wrist", "observation.tactile.left",
              "observation.tactile.right")
FLOATS = ("observation.state", ACTION, CONTACT_RHO, CONTACT_GATE, SPACEMOUSE)
HEAD, TAIL, MARGIN = 40, 35, 3  # idle frames put into episode 1's head and episode 2's tail; 0.1 s margin


def _cli(*args: str, ok: bool = True) -> Any:
    res = runner.invoke(app, ["curate", *args])
    if ok:
        assert res.exit_code == 0, (res.output, res.exception)
    return res


def _json(*args: str) -> Any:
    return json.loads(_cli(*args, "--json").stdout)


def _provenance(root: Path) -> list[dict[str, Any]]:
    man = json.loads((root / "meta/tactool/manifest.json").read_text())
    jsonschema = pytest.importorskip("jsonschema")
    jsonschema.validate(man, schema("manifest"))
    return list(man["provenance"])


def _columns(root: Path) -> dict[str, npt.NDArray[Any]]:
    return read_columns(root, [*FLOATS, "timestamp", "index", "task_index"])


def _episode(cols: dict[str, npt.NDArray[Any]], e: int, key: str) -> npt.NDArray[Any]:
    return cols[key][cols["episode_index"] == e]


def _check_stats(root: Path) -> None:
    """meta/stats.json agrees with the rows: min/max/mean of every float feature, counts, and the index columns."""
    stats = json.loads((root / "meta/stats.json").read_text())
    cols = _columns(root)
    for key in (*FLOATS, "index", "timestamp"):
        x = cols[key].reshape(len(cols["index"]), -1).astype(np.float64)
        assert stats[key]["count"] == [len(x)], key
        assert np.allclose(stats[key]["min"], x.min(axis=0), atol=1e-6), key
        assert np.allclose(stats[key]["max"], x.max(axis=0), atol=1e-6), key
        assert np.allclose(stats[key]["mean"], x.mean(axis=0), rtol=1e-5, atol=1e-6), key
    assert np.array_equal(cols["index"], np.arange(len(cols["index"])))


def _same_frames(a: Path, ea: dict[str, Any], b: Path, eb: dict[str, Any], offset: int, frames: list[int]) -> None:
    for key in VIDEO_KEYS:
        if info(a)["features"][key]["dtype"] not in ("video", "image"):
            continue
        for i in frames:
            assert np.array_equal(frame_at(a, key, ea, i + offset), frame_at(b, key, eb, i)), (key, i)


def _lerobot_frame(ds: Any, index: int, key: str) -> npt.NDArray[np.uint8]:
    x = ds[index][key]
    return np.asarray((x.permute(1, 2, 0).numpy() * 255).round(), dtype=np.uint8)


@pytest.fixture(scope="module")
def filtered(small_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("curate") / "filtered"
    _cli("filter", str(small_dataset), "--out", str(out), "--drop", "1", "-q")
    return out


@pytest.fixture(scope="module")
def idle(small_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """small_dataset with nothing commanded and no contact in episode 1's first HEAD frames and episode 2's
    last TAIL frames (written with tactool's own column editor), phases recomputed to match."""
    return _with_idle(small_dataset, tmp_path_factory.mktemp("curate") / "idle")


def _with_idle(src: Path, out: Path) -> Path:
    from tactool.core.phases import PhaseParams, compute
    from tactool.dataset import phasefile as phases_io

    feats = info(src)["features"]
    keys = (SPACEMOUSE, ACTION, CONTACT_GATE)
    cols = read_columns(src, list(keys))
    vals: dict[str, dict[int, npt.NDArray[np.float32]]] = {k: {} for k in keys}
    for e in range(4):
        sm, act, g = (_episode(cols, e, k).reshape(int((cols["episode_index"] == e).sum()), -1).astype(np.float32)
                      for k in keys)
        spans = {1: [(slice(0, HEAD), HEAD)], 2: [(slice(len(sm) - TAIL, None), len(sm) - TAIL - 1)]}.get(e, [])
        for span, ref in spans:
            sm[span], act[span], g[span] = 0.0, act[ref], 0.2
        vals[SPACEMOUSE][e], vals[ACTION][e], vals[CONTACT_GATE][e] = sm, act, g
    write_columns(src, out, [NewColumn(k, {f: feats[k][f] for f in ("dtype", "shape", "names")}, vals[k])
                             for k in keys])
    c = read_columns(out, [CONTACT_GATE])
    ei, fi = c["episode_index"].astype(np.int64), c["frame_index"].astype(np.int64)
    phases_io.write(out / "meta/tactool/phases.parquet", ei, fi, compute(ei, c[CONTACT_GATE].reshape(-1),
                                                                          PhaseParams()), PhaseParams())
    return out


def test_filter_dry_run_writes_nothing(small_dataset: Path, tmp_path: Path) -> None:
    before = digests(small_dataset)
    out = tmp_path / "never"
    lengths = [int(e["length"]) for e in episodes_table(small_dataset)]
    longest = max(lengths)
    res = _json("filter", str(small_dataset), "--out", str(out), "--dry-run", "--min-frames", str(longest))
    assert res["dry_run"] and res["written"] is None
    assert res["kept"] == [e for e, n in enumerate(lengths) if n >= longest]
    for row in res["episodes"]:
        assert row["keep"] == (row["frames"] >= longest)
        assert row["keep"] or any("frames <" in r for r in row["reasons"])
        assert 0.0 <= row["sync_quality"] <= 1.0
    tasks = {r["task"] for r in res["episodes"]}
    one = sorted(tasks)[0]
    res = _json("filter", str(small_dataset), "--dry-run", "--task", one, "--unlabeled", "--contact",
                "--require", "spacemouse_twist")
    for row in res["episodes"]:  # synthetic mcap logs: no success labels, SpaceMouse recorded, contact in each
        assert row["keep"] == (row["task"] == one), row
    assert not out.exists() and digests(small_dataset) == before
    assert not list(tmp_path.iterdir())


def test_filter_by_seconds_and_sync_quality(small_dataset: Path, tmp_path: Path) -> None:
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds, copy_function=os.link)
    lengths = [int(e["length"]) for e in episodes_table(ds)]
    # episode 2's third-person camera lost sync at every 4th frame (a fresh file: the copy is hardlinked)
    p = ds / EPISODE_META.format(index=2)
    rec = json.loads(p.read_text())
    rec["streams"]["third_person"]["gaps"] = [[i, 40.0] for i in range(0, lengths[2], 4)]
    p.unlink()
    p.write_text(json.dumps(rec))
    quality = []
    for e, n in enumerate(lengths):  # independently: share of frames listed in no stream's gaps
        streams = json.loads((ds / EPISODE_META.format(index=e)).read_text())["streams"].values()
        quality.append(1 - len({int(g[0]) for s in streams for g in s.get("gaps") or []}) / n)
    assert quality[2] < 0.8
    fps = float(info(ds)["fps"])
    seconds = [n / fps for n in lengths]
    mid = (min(seconds) + max(seconds)) / 2 if len(set(seconds)) > 1 else seconds[0]
    q_mid = float(np.median(quality))
    for args, lo, hi, q in ((("--min-seconds", str(mid)), mid, None, None),
                            (("--max-seconds", str(mid)), None, mid, None),
                            (("--min-sync-quality", str(q_mid)), None, None, q_mid)):
        res = _json("filter", str(ds), "--dry-run", *args)
        for e, row in enumerate(res["episodes"]):
            assert row["seconds"] == pytest.approx(seconds[e], abs=1e-3)
            assert row["sync_quality"] == pytest.approx(quality[e])
            why = ([f"{seconds[e]:.2f} s < {lo:g} s"] if lo is not None and seconds[e] < lo else []) + \
                  ([f"{seconds[e]:.2f} s > {hi:g} s"] if hi is not None and seconds[e] > hi else []) + \
                  ([f"sync quality {quality[e]:.3f} < {q:g}"] if q is not None and quality[e] < q else [])
            assert row["reasons"] == why and row["keep"] == (not why), (args, e, row)
        assert 0 < len(res["kept"]) < len(lengths) or len(set(seconds)) == 1, (args, res["kept"])
    assert 2 not in res["kept"]
    res = _cli("filter", str(ds), "--dry-run", "--min-seconds", "3", "--max-seconds", "2", ok=False)
    assert isinstance(res.exception, DatasetError) and "--min-seconds 3.0 is above --max-seconds 2.0" in str(
        res.exception)


def test_filter_drops_episode_without_reencoding(small_dataset: Path, filtered: Path) -> None:
    src_eps, out_eps = episodes_table(small_dataset), episodes_table(filtered)
    assert [e["episode_index"] for e in out_eps] == [0, 1, 2]
    assert [e["length"] for e in out_eps] == [src_eps[i]["length"] for i in (0, 2, 3)]
    for key in VIDEO_KEYS:  # same files, only the spans of the kept episodes point into them
        rel = f"videos/{key}/chunk-000/file-000.mp4"
        assert (small_dataset / rel).stat().st_size == (filtered / rel).stat().st_size
        assert os.path.samefile(small_dataset / rel, filtered / rel) or \
            (small_dataset / rel).read_bytes() == (filtered / rel).read_bytes()
    a, b = _columns(small_dataset), _columns(filtered)
    for new, old in ((0, 0), (1, 2), (2, 3)):
        for key in FLOATS:
            assert np.array_equal(_episode(a, old, key), _episode(b, new, key)), key
        last = int(out_eps[new]["length"]) - 1
        _same_frames(small_dataset, src_eps[old], filtered, out_eps[new], 0, [0, 1, 57, last])
    ds, ref = open_dataset(filtered), open_dataset(small_dataset)
    assert len(ds) == sum(int(e["length"]) for e in out_eps)
    i, j = int(out_eps[1]["dataset_from_index"]) + 11, int(src_eps[2]["dataset_from_index"]) + 11
    assert int(ds[i]["episode_index"]) == 1 and int(ds[i]["frame_index"]) == 11
    for key in ("observation.images.wrist", "observation.tactile.right"):
        assert np.array_equal(_lerobot_frame(ds, i, key), _lerobot_frame(ref, j, key))
    assert ds[i]["task"] == ref[j]["task"]
    _check_stats(filtered)
    steps = _provenance(filtered)
    assert steps[-1]["op"] == "filter" and steps[-1]["result"]["kept"] == [0, 2, 3]
    assert steps[-1]["result"]["dropped"] == {"1": "in --drop"}
    assert steps[-1]["inputs"][0]["path"] == str(small_dataset.resolve())
    man = json.loads((filtered / "meta/tactool/manifest.json").read_text())
    src_man = json.loads((small_dataset / "meta/tactool/manifest.json").read_text())
    assert [s["sha256"] for s in man["sources"]] == [src_man["sources"][i]["sha256"] for i in (0, 2, 3)]
    rec = json.loads((filtered / "meta/tactool/episodes/episode_000001.json").read_text())
    assert rec["episode_index"] == 1 and rec["source"]["path"] == src_man["sources"][2]["path"]
    ph = pq.read_table(filtered / "meta/tactool/phases.parquet")
    assert ph.num_rows == len(ds) and sorted(set(ph["episode_index"].to_pylist())) == [0, 1, 2]


def test_refusals_leave_nothing(small_dataset: Path, filtered: Path, tmp_path: Path) -> None:
    before = digests(filtered)
    res = _cli("filter", str(small_dataset), "--out", str(filtered), "--drop", "2", ok=False)
    assert res.exit_code != 0 and "already exists" in str(res.exception)
    assert digests(filtered) == before
    out = tmp_path / "x"
    for args, words in ((("--drop", "9"), "episode 9"), (("--episodes", "0,x"), "'x'"),
                        (("--require", "spacemose_twist"), "did you mean spacemouse_twist"),
                        (("--drop", "0:4"), "every episode")):
        res = _cli("filter", str(small_dataset), "--out", str(out), *args, ok=False)
        assert isinstance(res.exception, DatasetError) and words in str(res.exception), (args, res.exception)
    # a damaged video is found while the result is being built: the failure leaves no output and no staging
    broken = tmp_path / "broken"
    shutil.copytree(small_dataset, broken)
    (broken / f"videos/{VIDEO_KEYS[0]}/chunk-000/file-000.mp4").write_bytes(b"not an mp4")
    res = _cli("filter", str(broken), "--out", str(out), "--drop", "1", ok=False)
    assert isinstance(res.exception, DatasetError) and "file-000.mp4" in str(res.exception)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken"]
    # the command line a user runs: one line on stderr, non-zero exit
    p = run_tactool("curate", "filter", str(small_dataset), "--out", str(filtered), "--drop", "3")
    assert p.returncode == 1 and p.stderr.startswith("error:") and "already exists" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.slow
def test_trim_moves_spans_not_pixels(idle: Path, tmp_path: Path) -> None:
    plan = _json("trim", str(idle), "--dry-run", "--idle-seconds", "0.5", "--margin-seconds", "0.1")
    cut = {r["episode"]: (r["head"], r["tail"]) for r in plan["episodes"]}
    assert cut == {0: (0, 0), 1: (HEAD - MARGIN, 0), 2: (0, TAIL - MARGIN), 3: (0, 0)}
    out = tmp_path / "trimmed"
    res = _json("trim", str(idle), "--out", str(out), "--idle-seconds", "0.5", "--margin-seconds", "0.1")
    assert res["written"]["videos"]["reencoded"] == [] and res["written"]["videos"]["dead_seconds"] > 0
    for key in VIDEO_KEYS:  # no video was re-encoded: the very same bytes
        rel = f"videos/{key}/chunk-000/file-000.mp4"
        assert hashlib.sha256((idle / rel).read_bytes()).digest() == hashlib.sha256((out / rel).read_bytes()).digest()
    src_eps, out_eps = episodes_table(idle), episodes_table(out)
    head = HEAD - MARGIN  # an odd frame: the new span starts between two keyframes (a keyframe every 2 frames)
    assert int(out_eps[1]["length"]) == int(src_eps[1]["length"]) - head
    assert int(out_eps[2]["length"]) == int(src_eps[2]["length"]) - (TAIL - MARGIN)
    _same_frames(idle, src_eps[1], out, out_eps[1], head, [0, 1, 2, 5, int(out_eps[1]["length"]) - 1])
    _same_frames(idle, src_eps[2], out, out_eps[2], 0, [0, int(out_eps[2]["length"]) - 1])
    ds, ref = open_dataset(out), open_dataset(idle)  # lerobot's decoder agrees: it seeks to the keyframe before
    for k in (0, 1, 4):
        i, j = int(out_eps[1]["dataset_from_index"]) + k, int(src_eps[1]["dataset_from_index"]) + head + k
        assert np.isclose(float(ds[i]["timestamp"]), k / 30, atol=1e-6)
        for key in ("observation.images.third_person", "observation.tactile.left"):
            assert np.array_equal(_lerobot_frame(ds, i, key), _lerobot_frame(ref, j, key)), (key, k)
    a, b = _columns(idle), _columns(out)
    assert np.array_equal(_episode(a, 1, ACTION)[head:], _episode(b, 1, ACTION))
    assert _episode(b, 1, CONTACT_RHO)[0] == 0.0  # the contract's rho_0 = 0 holds for the new first frame
    assert np.array_equal(_episode(a, 1, CONTACT_RHO)[head + 1:], _episode(b, 1, CONTACT_RHO)[1:])
    _check_stats(out)
    lengths = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet",
                            columns=["stats/observation.tactile.left/count", "length"]).to_pylist()
    old = pq.read_table(idle / "meta/episodes/chunk-000/file-000.parquet",
                        columns=["stats/observation.tactile.left/count"]).to_pylist()
    assert lengths[1]["stats/observation.tactile.left/count"] != old[1]["stats/observation.tactile.left/count"]
    assert lengths[0]["stats/observation.tactile.left/count"] == old[0]["stats/observation.tactile.left/count"]
    rec = json.loads((out / "meta/tactool/episodes/episode_000001.json").read_text())
    assert rec["length"] == int(out_eps[1]["length"]) and len(rec["sync"]["skew_ms"]) == rec["length"]
    assert rec["trimmed"]["from_frame"] == head and rec["trimmed"]["source_length"] == int(src_eps[1]["length"])
    assert _provenance(out)[-1]["op"] == "trim" and _provenance(out)[-1]["result"]["cut"] == \
        {"1": [head, 0], "2": [0, TAIL - MARGIN]}
    # --compact says it re-encodes, and leaves no unused frames
    comp = tmp_path / "compact"
    res = _cli("trim", str(idle), "--out", str(comp), "--idle-seconds", "0.5", "--margin-seconds", "0.1",
               "--compact")
    assert "re-encoded" in res.output and "lossy" in res.output
    from tactool.curate.videos import frame_count

    for key in VIDEO_KEYS:
        assert frame_count(comp / f"videos/{key}/chunk-000/file-000.mp4") == sum(int(e["length"]) for e in out_eps)
    comp_eps = episodes_table(comp)
    x, y = frame_at(out, VIDEO_KEYS[0], out_eps[1], 3), frame_at(comp, VIDEO_KEYS[0], comp_eps[1], 3)
    assert np.abs(x.astype(int) - y.astype(int)).mean() < 4.0  # the same picture, a generation later


def test_trim_and_filter_image_storage(lossless_dataset: Path, tmp_path: Path) -> None:
    idle = _with_idle(lossless_dataset, tmp_path / "idle")
    out = tmp_path / "trimmed"
    _cli("trim", str(idle), "--out", str(out), "--idle-seconds", "0.5", "--margin-seconds", "0.1",
         "--episodes", "1", "-q")
    src_eps, out_eps = episodes_table(idle), episodes_table(out)
    head = HEAD - MARGIN
    assert int(out_eps[2]["length"]) == int(src_eps[2]["length"])  # not in --episodes
    _same_frames(idle, src_eps[1], out, out_eps[1], head, [0, 1, 10])
    key = "observation.tactile.left"
    rows = pq.read_table(out / "data/chunk-000/file-000.parquet", columns=["episode_index", "frame_index", key])
    rows_src = pq.read_table(idle / "data/chunk-000/file-000.parquet", columns=["episode_index", "frame_index", key])
    got = [r[key]["bytes"] for r in rows.to_pylist() if r["episode_index"] == 1]
    want = [r[key]["bytes"] for r in rows_src.to_pylist() if r["episode_index"] == 1][head:]
    assert got == want  # PNG bytes copied row by row
    stats = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet", columns=[f"stats/{key}/mean"])
    stats_src = pq.read_table(idle / "meta/episodes/chunk-000/file-000.parquet", columns=[f"stats/{key}/mean"])
    assert stats.to_pylist()[1] != stats_src.to_pylist()[1] and stats.to_pylist()[0] == stats_src.to_pylist()[0]
    assert np.array(stats.to_pylist()[1][f"stats/{key}/mean"]).shape == (3, 1, 1)
    ds = open_dataset(out)
    assert len(ds) == sum(int(e["length"]) for e in out_eps) and ds[int(out_eps[1]["dataset_from_index"])][key] \
        .shape[0] == 3
    _check_stats(out)


def test_split_stratified_and_readable(small_dataset: Path, filtered: Path, tmp_path: Path) -> None:
    tasks = ["a"] * 10 + ["b"] * 6 + ["c"] * 4
    s = assign(tasks, {"val": 0.2, "test": 0.1}, seed=3)
    assert len(s["val"]) == 4 and len(s["test"]) == 2 and len(s["train"]) == 14
    assert sorted(s["train"] + s["val"] + s["test"]) == list(range(20))
    assert [tasks[e] for e in s["val"]].count("a") == 2  # in proportion to the task's share
    assert s == assign(tasks, {"val": 0.2, "test": 0.1}, seed=3) and s != assign(tasks, {"val": 0.2, "test": 0.1}, 4)
    tiny = assign(["x", "y", "z"], {"val": 0.1, "test": 0.1}, seed=0)
    assert all(len(v) == 1 for v in tiny.values())  # at least one each where that leaves one for train
    with pytest.raises(DatasetError):
        assign(tasks, {"val": 0.6, "test": 0.5}, seed=0)

    merged = tmp_path / "merged"
    _cli("merge", str(small_dataset), str(filtered), "--out", str(merged), "-q")
    out = tmp_path / "split"
    res = _json("split", str(merged), "--out", str(out), "--val", "0.3", "--test", "0.15", "--seed", "1")
    from tactool.dataset.meta import split_episodes

    parts = {k: split_episodes(out, k) or [] for k in ("train", "val", "test")}
    assert {k: sorted(v) for k, v in parts.items()} == res["splits"]
    assert sorted(e for v in parts.values() for e in v) == list(range(7)) and all(parts.values())
    assert any("," in v for v in info(out)["splits"].values())  # a set that is not one range
    assert open_dataset(out).meta.total_episodes == 7
    assert _provenance(out)[-1]["op"] == "split"
    assert digests(merged / "data") == digests(out / "data")  # only info.json and the manifest change


def test_merge_datasets(small_dataset: Path, filtered: Path, tmp_path: Path) -> None:
    out = tmp_path / "merged"
    res = _json("merge", str(filtered), str(small_dataset), "--out", str(out))
    assert res["offsets"] == [0, 3] and res["episodes"] == 7
    ds = open_dataset(out)
    eps, src_eps = episodes_table(out), episodes_table(small_dataset)
    assert len(ds) == sum(int(e["length"]) for e in eps) and sorted(res["tasks"]) == sorted(ds.meta.tasks.index)
    _same_frames(small_dataset, src_eps[1], out, eps[4], 0, [0, 30])
    a, b = _columns(small_dataset), _columns(out)
    assert np.array_equal(_episode(a, 2, "observation.state"), _episode(b, 5, "observation.state"))
    _check_stats(out)
    steps = _provenance(out)
    assert steps[-1]["op"] == "merge" and [i["episode_offset"] for i in steps[-1]["inputs"]] == [0, 3]
    assert [p["op"] for p in steps[-1]["inputs"][0]["provenance"]] == ["filter"]  # the input's own history
    man = json.loads((out / "meta/tactool/manifest.json").read_text())
    assert [s["episode_index"] for s in man["sources"]] == list(range(7))
    assert json.loads((out / "meta/tactool/episodes/episode_000006.json").read_text())["episode_index"] == 6
    # a dataset with other features is refused, naming the feature
    other = tmp_path / "other"
    n = {int(e["episode_index"]): int(e["length"]) for e in src_eps}
    extra = NewColumn("observation.extra", {"dtype": "float32", "shape": [1], "names": ["x"]},
                      {e: np.zeros((k, 1), np.float32) for e, k in n.items()})
    write_columns(small_dataset, other, [extra])
    bad = _cli("merge", str(small_dataset), str(other), "--out", str(tmp_path / "m2"), ok=False)
    assert isinstance(bad.exception, DatasetError) and "observation.extra" in str(bad.exception)
    bad = _cli("merge", str(small_dataset), str(filtered), "--out", str(out), ok=False)
    assert "already exists" in str(bad.exception)
    assert not (tmp_path / "m2").exists() and not list(tmp_path.glob(".*tactool*"))


def test_label_in_place_and_csv(small_dataset: Path, tmp_path: Path) -> None:
    ds_path = tmp_path / "ds"
    shutil.copytree(small_dataset, ds_path)
    before = digests(ds_path)
    res = _cli("label", str(ds_path), "--in-place", "--episode", "1", "--failure", "--note", "dropped it")
    backups = [p for p in tmp_path.iterdir() if p.name.startswith("ds.backup-")]
    assert len(backups) == 1 and str(backups[0]) in res.output.replace("\n", "")
    assert digests(backups[0]) == before  # the original, untouched
    rec = json.loads((ds_path / "meta/tactool/episodes/episode_000001.json").read_text())
    assert rec["success"] is False and rec["notes"][-1] == "dropped it"
    assert _provenance(ds_path)[-1]["op"] == "label"

    csv = tmp_path / "labels.csv"
    csv.write_text("episode,success,task,notes\n0,true,,\n2,,wipe the table,redo\n3,unlabeled,,\n")
    out = tmp_path / "relabelled"
    res = _json("label", str(ds_path), "--out", str(out), "--csv", str(csv))
    assert {r["episode"] for r in res["episodes"]} == {0, 2, 3}
    recs = [json.loads((out / f"meta/tactool/episodes/episode_{e:06d}.json").read_text()) for e in range(4)]
    assert [r["success"] for r in recs] == [True, False, None, None] and recs[2]["task"] == "wipe the table"
    ds = open_dataset(out)
    eps = episodes_table(out)
    assert ds[int(eps[2]["dataset_from_index"]) + 5]["task"] == "wipe the table"
    assert list(eps[2]["tasks"]) == ["wipe the table"] and "wipe the table" in ds.meta.tasks.index
    cols = _columns(out)
    for e, ep in enumerate(eps):  # task_index agrees with meta/tasks everywhere
        idx = set(_episode(cols, e, "task_index").tolist())
        assert idx == {int(ds.meta.tasks.loc[ep["tasks"][0], "task_index"])}
    assert len(ds.meta.tasks) == len({ep["tasks"][0] for ep in eps})
    _check_stats(out)
    assert [p["op"] for p in _provenance(out)] == ["label", "label"]
    for text, words in (("episode,success\n7,true\n", "episode 7"), ("episode,success\n1,maybe\n", "line 2"),
                        ("ep,success\n1,true\n", "'episode'")):
        csv.write_text(text)
        bad = _cli("label", str(ds_path), "--out", str(tmp_path / "no"), "--csv", str(csv), ok=False)
        assert isinstance(bad.exception, DatasetError) and words in str(bad.exception), bad.exception
    assert not (tmp_path / "no").exists()
