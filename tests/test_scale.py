"""Scale-out: `convert --workers N` gives the dataset one worker gives; `tactool cluster` on datatrove's local
executor gives the dataset `convert` gives, skips finished tasks on a rerun, redoes failed ones, and its
aggregate refuses while a shard is missing."""

from __future__ import annotations

import itertools
import json
import multiprocessing
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.convert import ConvertOptions, convert
from tactool.dataset.staging import staging_dir
from tactool.errors import DatasetError, Interrupted, TactoolError
from tests.helpers import QuietProgress, episodes_meta, video_frames

runner = CliRunner()
VOLATILE = ("created_utc", "history", "seconds", "cluster")  # when and how fast, and how it was made


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Four good logs with two bad ones among them (one in each half), then one whose cameras are smaller."""
    from tactool.synth import SynthConfig, write_logs

    root = tmp_path_factory.mktemp("scale_logs")
    good = write_logs(root / "synth", SynthConfig(format="mcap", episodes=4, seconds=1.0, task="mixed",
                                                  scale=0.25, seed=3))
    small = write_logs(root / "small", SynthConfig(format="mcap", episodes=1, seconds=0.7, scale=0.2, seed=4))
    d = root / "logs"
    d.mkdir()
    # named so that their sorted order (the order `tactool convert` takes them in) is this order
    names = ["00-good.mcap", "01-garbage.mcap", "02-good.mcap", "03-good.mcap", "04-empty.mcap", "05-good.mcap",
             "06-small-cameras.mcap"]
    for src, name in zip([good[0], None, good[1], good[2], None, good[3], small[0]], names, strict=True):
        if src is not None:
            src.rename(d / name)
    (d / names[1]).write_bytes(b"not a log at all")
    (d / names[4]).write_bytes(b"")
    return [d / n for n in names]


@pytest.fixture(scope="module")
def reference(logs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]]]:
    """All logs with one worker, in this process: the dataset everything else must equal."""
    res = convert(logs, tmp_path_factory.mktemp("scale_ref") / "ds", ConvertOptions())
    assert res.out is not None and len(res.episodes) == 4
    return res.out, res.rejected


def _content(root: Path, *, exact_stats: bool = True) -> dict[str, Any]:
    """Every file of a dataset as what it means: parquet as its table (episodes metadata with the video
    timestamps rounded: lerobot sums their offsets in another order when it joins datasets of several
    episodes), JSON without the volatile fields, videos as bytes. Unless `exact_stats`, stats.json and the
    episodes metadata are rounded to 10 digits: joined from shards of several episodes, lerobot shifts the
    per-episode index statistics in two steps and folds the stats by shard, which changes their last bits."""
    import pyarrow.parquet as pq

    files: dict[str, Any] = {}
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = str(f.relative_to(root))
        if rel.startswith("meta/episodes/"):
            table = episodes_meta(f)
            files[rel] = table if exact_stats else _rounded(table)
        elif f.suffix == ".parquet":
            files[rel] = pq.read_table(f)
        elif rel == "meta/stats.json" and not exact_stats:
            files[rel] = _rounded(json.loads(f.read_text()))
        elif f.suffix == ".json":
            obj = json.loads(f.read_text())
            files[rel] = {k: v for k, v in obj.items() if k not in VOLATILE}
        else:
            files[rel] = f.read_bytes()
    return files


def _rounded(x: Any) -> Any:
    """Stats folded in another grouping differ in their last bits (relative 1e-16 .. 1e-14)."""
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_rounded(v) for v in x]
    return float(f"{x:.10g}") if isinstance(x, float) else x


def _frames(root: Path, key: str) -> np.ndarray:
    return np.stack([fr for f in sorted((root / "videos" / key).rglob("*.mp4")) for fr in video_frames(f)])


def assert_same_dataset(got: Path, want: Path, *, cluster: bool = False) -> None:
    a, b = _content(got, exact_stats=not cluster), _content(want, exact_stats=not cluster)
    assert sorted(a) == sorted(b)
    for rel in a:
        if rel.endswith(".mp4") and cluster and a[rel] != b[rel]:
            # joined from shards of several episodes, the mp4 container differs; the frames must not
            key = rel.split("/")[1]
            assert np.array_equal(_frames(got, key), _frames(want, key)), rel
        elif rel == "meta/tactool/manifest.json":
            assert {k: v for k, v in a[rel].items() if k != "rejected"} == \
                   {k: v for k, v in b[rel].items() if k != "rejected"}
        else:
            assert a[rel] == b[rel], rel


def _without(rejected: list[dict[str, str]], path: Path) -> list[dict[str, str]]:
    return [r for r in rejected if r["path"] != str(path)]


# --- convert --workers ------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_two_workers_equal_one(logs: list[Path], reference: tuple[Path, list[dict[str, str]]],
                               tmp_path: Path) -> None:
    ref, ref_rejected = reference
    out = tmp_path / "ds"
    res = runner.invoke(app, ["convert", *map(str, logs), "--out", str(out), "--workers", "2", "--json", "-q"])
    assert res.exit_code == 3, res.output  # logs were rejected, the rest converted
    summary = json.loads(res.stdout)
    assert summary["episodes"] == 4 and summary["out"] == str(out)
    # in log order, with the lines one worker writes; the smaller cameras are refused at their turn
    assert summary["rejected"] == ref_rejected
    assert [Path(r["path"]).name for r in ref_rejected] == ["01-garbage.mcap", "04-empty.mcap", logs[-1].name]
    assert "features differ from the dataset's first episode" in ref_rejected[-1]["error"]
    assert_same_dataset(out, ref)
    manifest = json.loads((out / "meta/tactool/manifest.json").read_text())
    assert [s["path"] for s in manifest["sources"]] == [str(p) for p in (logs[0], logs[2], logs[3], logs[5])]
    assert not staging_dir(out).exists() and not multiprocessing.active_children()


class _StopAfterFirst(QuietProgress):
    """Ctrl-C in the parent as soon as the first episode has its place (the other worker is still busy)."""

    def log_finished(self, path: Path, error: str | None) -> None:
        if error is None:
            raise KeyboardInterrupt


@pytest.mark.slow
def test_ctrl_c_with_workers_leaves_a_resumable_staging(logs: list[Path],
                                                        reference: tuple[Path, list[dict[str, str]]],
                                                        tmp_path: Path) -> None:
    ref, ref_rejected = reference
    out = tmp_path / "ds"
    with pytest.raises(Interrupted, match=r"finished episode\(s\) kept .* --resume") as err:
        convert(logs, out, ConvertOptions(workers=2), _StopAfterFirst())
    assert err.value.exit_code == 130
    assert not multiprocessing.active_children()  # the workers were stopped and waited for
    stage = staging_dir(out)
    assert not out.exists() and list((stage / "shards").glob("[!.]*"))
    assert not list((stage / "shards").glob(".tmp-*")) and not list(stage.glob("salvage*"))
    res = convert(logs, out, ConvertOptions(workers=2, resume=True))
    assert res.resumed >= 1 and len(res.episodes) == 4 and res.rejected == ref_rejected
    assert_same_dataset(out, ref)


# --- tactool cluster on datatrove's local executor ------------------------------------------------------------

@pytest.fixture(scope="module")
def cluster(logs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The good and bad logs (not the one with other cameras) in 2 tasks run at once, through the CLI."""
    pytest.importorskip("datatrove")
    root = tmp_path_factory.mktemp("scale_cluster")
    args = ["cluster", "convert", *map(str, logs[:-1]), "--out", str(root / "ds"), "--workdir", str(root / "wd"),
            "--tasks", "2", "--concurrency", "2", "--json", "-q"]
    res = runner.invoke(app, args)
    assert res.exit_code == 3, res.output  # logs were rejected, the rest converted
    return {"args": args, "out": root / "ds", "wd": root / "wd", "summary": json.loads(res.stdout)}


@pytest.mark.slow
def test_cluster_equals_convert(cluster: dict[str, Any], logs: list[Path],
                                reference: tuple[Path, list[dict[str, str]]]) -> None:
    ref, ref_rejected = reference
    s, wd = cluster["summary"], cluster["wd"]
    assert s["episodes"] == 4 and s["tasks"] == 2 and s["converted_tasks"] == [0, 1]
    assert s["rejected"] == _without(ref_rejected, logs[-1])  # rank 0's garbage log, then rank 1's empty one
    plan = json.loads((wd / "plan.json").read_text())
    assert plan["blocks"] == [[0, 3], [3, 6]]
    for rank in (0, 1):
        assert (wd / "logs/convert/completions" / f"{rank:05d}").is_file()  # datatrove's completion markers
        rep = json.loads((wd / "shards" / f"rank-{rank:05d}.json").read_text())
        assert rep["episodes"] == 2 and len(rep["rejected"]) == 1
    assert_same_dataset(cluster["out"], ref, cluster=True)
    manifest = json.loads((cluster["out"] / "meta/tactool/manifest.json").read_text())
    assert manifest["rejected"] == s["rejected"] and manifest["cluster"]["tasks"] == 2
    st = runner.invoke(app, ["cluster", "status", "--workdir", str(wd), "--json"])
    assert st.exit_code == 0, st.output
    status = json.loads(st.stdout)
    assert status["done"] == 2 and status["aggregated"] and [r["state"] for r in status["ranks"]] == ["done"] * 2


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(f.relative_to(folder)): (f.stat().st_ino, f.stat().st_mtime_ns) for f in folder.rglob("*")}


@pytest.mark.slow
def test_cluster_rerun_skips_done_tasks(cluster: dict[str, Any]) -> None:
    before = _snapshot(cluster["wd"] / "shards") | {"ds/" + k: v for k, v in _snapshot(cluster["out"]).items()}
    res = runner.invoke(app, cluster["args"])
    assert res.exit_code == 3, res.output
    s = json.loads(res.stdout)
    assert s["skipped_tasks"] == [0, 1] and s["converted_tasks"] == [] and s["up_to_date"]
    after = _snapshot(cluster["wd"] / "shards") | {"ds/" + k: v for k, v in _snapshot(cluster["out"]).items()}
    assert after == before  # nothing rewritten


@pytest.mark.slow
def test_cluster_redoes_a_failed_task_and_aggregate_refuses_without_it(
        cluster: dict[str, Any], logs: list[Path], reference: tuple[Path, list[dict[str, str]]]) -> None:
    from tactool.scale.cluster import aggregate
    from tactool.scale.engine import run_local

    wd, ref = cluster["wd"], reference[0]
    # rank 1 fails: its result is gone and a file stands where its shard dataset must go
    (wd / "shards/rank-00001.json").unlink()
    shutil.rmtree(wd / "shards/rank-00001")
    (wd / "logs/convert/completions/00001").unlink()
    (wd / "shards/rank-00001").write_text("in the way")
    rank0 = _snapshot(wd / "shards/rank-00000")
    with pytest.raises(DatasetError, match=r"task\(s\) 1 did not finish.*run the same command again"):
        run_local(logs[:-1], cluster["out"], wd, ConvertOptions(), concurrency=1, overwrite=True)
    assert not (wd / "logs/convert/completions/00001").exists()
    with pytest.raises(DatasetError, match=r"1 of 2 shard\(s\) not done.*rank 1 .*rank-00001 is missing.*"
                                           r"tactool cluster convert"):
        aggregate(wd, overwrite=True)
    (wd / "shards/rank-00001").unlink()
    run = run_local(logs[:-1], cluster["out"], wd, ConvertOptions(), concurrency=1, overwrite=True)
    assert run.skipped == [0] and run.converted == [1]
    assert _snapshot(wd / "shards/rank-00000") == rank0  # the done shard was not touched
    assert run.aggregate is not None and not run.aggregate.up_to_date
    assert_same_dataset(cluster["out"], ref, cluster=True)


@pytest.mark.slow
def test_cluster_plan_must_match(cluster: dict[str, Any], logs: list[Path]) -> None:
    from tactool.scale.engine import run_local

    with pytest.raises(DatasetError, match=r"other task \(None then, 'wipe it' now\)"):
        run_local(logs[:-1], cluster["out"], cluster["wd"], ConvertOptions(task="wipe it"))
    with pytest.raises(DatasetError, match=r"other --tasks \(2 then, 3 now\)"):
        run_local(logs[:-1], cluster["out"], cluster["wd"], ConvertOptions(), tasks=3)


@pytest.mark.slow
def test_slurm_jobs_are_built_and_pickle(cluster: dict[str, Any]) -> None:
    """The Slurm side as far as it goes without a cluster: the sbatch scripts, the dependency, and the steps
    surviving dill as datatrove ships them (the unpickled aggregate step finds the dataset up to date)."""
    dill = pytest.importorskip("dill")
    from tactool.scale.cluster import read_plan
    from tactool.scale.engine import SlurmOptions, slurm_executors

    wd = cluster["wd"]
    slurm = SlurmOptions(partition="cpu", time="01:30:00", sbatch_args={"account": "robots"})
    conv, agg = slurm_executors(read_plan(wd), wd, ConvertOptions(), slurm, workers_per_task=2)
    assert agg.depends is conv and conv.world_size == 2 and agg.world_size == 1
    script = conv.get_launch_file_contents(conv.get_sbatch_args(2), "launch_pickled_pipeline x.pik")
    for line in ("#SBATCH --partition=cpu", "#SBATCH --time=01:30:00", "#SBATCH --array=0-1",
                 "#SBATCH --cpus-per-task=4", "#SBATCH --account=robots"):
        assert line in script
    if sys.prefix != sys.base_prefix:
        assert f"source {sys.prefix}/bin/activate" in script
    step = dill.loads(dill.dumps(agg)).pipeline[0]
    assert dill.loads(dill.dumps(conv)).pipeline[0].workers == 2
    step.run(None, 0, 1)  # up to date: returns without rewriting


def test_slurm_needs_sbatch(logs: list[Path], tmp_path: Path) -> None:
    if shutil.which("sbatch"):
        pytest.skip("sbatch is installed here")
    res = runner.invoke(app, ["cluster", "convert", str(logs[0]), "--out", str(tmp_path / "ds"), "--workdir",
                              str(tmp_path / "wd"), "--executor", "slurm", "--slurm-partition", "cpu"])
    assert isinstance(res.exception, TactoolError) and "sbatch not found" in str(res.exception)
    assert not (tmp_path / "wd").exists()


def test_missing_datatrove_names_the_extra(logs: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("datatrove", "datatrove.executor"):
        monkeypatch.setitem(sys.modules, name, None)  # what an import finds when the package is absent
    res = runner.invoke(app, ["cluster", "convert", str(logs[0]), "--out", str(tmp_path / "ds"),
                              "--workdir", str(tmp_path / "wd")])
    assert isinstance(res.exception, TactoolError)
    assert "pip install 'tactool[scale]'" in str(res.exception)
    assert not (tmp_path / "wd").exists() and not (tmp_path / "ds").exists()


def test_blocks_keep_the_order() -> None:
    from tactool.scale.cluster import blocks_of

    assert blocks_of(5, 2) == [(0, 2), (2, 5)]
    assert blocks_of(7, 3) == [(0, 2), (2, 4), (4, 7)]
    b = blocks_of(1001, 64)
    assert b[0][0] == 0 and b[-1][1] == 1001 and all(x[1] == y[0] for x, y in itertools.pairwise(b))
    assert max(e - s for s, e in b) - min(e - s for s, e in b) <= 1
