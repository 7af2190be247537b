"""tactool curate annotate: the contact phases as lerobot language annotations, read back through lerobot's own
loader and its language_render resolver; the published copy, in-place re-runs and refusals."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner

from tactool.cli.annotate import annotate
from tactool.core.phases import PHASE_NAMES
from tactool.curate.annotate import Subtask, subtasks
from tactool.dataset import phasefile
from tactool.dataset.lerobot_compat import open_dataset
from tactool.dataset.reader import read_columns
from tactool.dataset.schema import CONTACT_GATE, MANIFEST
from tactool.errors import DatasetError
from tests.helpers import digests, schema

VIDEO = "videos/observation.images.wrist/chunk-000/file-000.mp4"
DATA = "data/chunk-000/file-000.parquet"
runner = CliRunner()
app = typer.Typer()
app.command("annotate")(annotate)


@app.callback()
def _group() -> None:
    """Keeps `annotate` a subcommand, as `tactool curate` registers it."""


def _cli(*args: str, ok: bool = True) -> Any:
    res = runner.invoke(app, ["annotate", *args])
    if ok:
        assert res.exit_code == 0, (res.output, res.exception)
    return res


def _expected(root: Path) -> dict[int, list[tuple[str, float]]]:
    """(phase name, start time) of every phase segment, from the phases sidecar and the data's timestamps."""
    ph, _, origin = phasefile.load(root)
    assert origin == "stored"
    cols = read_columns(root, ["timestamp"])
    assert np.array_equal(ph["episode_index"], cols["episode_index"])
    assert np.array_equal(ph["frame_index"], cols["frame_index"])
    out: dict[int, list[tuple[str, float]]] = {}
    for e in np.unique(cols["episode_index"]):
        m = cols["episode_index"] == e
        p, ts = ph["phase"][m], cols["timestamp"][m].reshape(-1)
        starts = [0, *[i for i in range(1, len(p)) if p[i] != p[i - 1]]]
        out[int(e)] = [(PHASE_NAMES[int(p[i])], float(ts[i])) for i in starts]
    return out


def test_subtasks_one_row_per_segment() -> None:
    ts = np.arange(7, dtype=np.float32) / 30
    got = subtasks(np.array([0, 0, 1, 1, 1, 2, 1], dtype=np.int8), ts)
    assert got == [Subtask("approach", 0.0, 0), Subtask("contact", float(ts[2]), 2),
                   Subtask("release", float(ts[5]), 5), Subtask("contact", float(ts[6]), 6)]
    assert subtasks(np.array([], dtype=np.int8), np.array([], dtype=np.float32)) == []
    with pytest.raises(ValueError, match="2 phases for 3 timestamps"):
        subtasks([0, 1], [0.0, 0.1, 0.2])


def test_annotations_read_back_through_lerobot(small_dataset: Path, tmp_path: Path) -> None:
    from lerobot.datasets.language import LANGUAGE_EVENTS, LANGUAGE_PERSISTENT, PERSISTENT_ROW_FIELDS
    from lerobot.datasets.language_render import active_at

    from tactool.validate import validate

    before = digests(small_dataset)
    out = tmp_path / "annotated"
    res = json.loads(_cli(str(small_dataset), "--out", str(out), "--json").stdout)
    assert digests(small_dataset) == before
    want = _expected(small_dataset)
    assert res["phases"] == "stored" and res["rows"] == sum(map(len, want.values())) and res["backup"] is None
    assert {r["episode"]: [(s["content"], s["timestamp"]) for s in r["subtasks"]] for r in res["episodes"]} == want

    # lerobot's layout: both language columns declared as lerobot-annotate declares them, typed in the parquet
    feats = json.loads((out / "meta/info.json").read_text())["features"]
    assert list(feats)[-2:] == [LANGUAGE_PERSISTENT, LANGUAGE_EVENTS]
    assert feats[LANGUAGE_PERSISTENT] == {"dtype": "language", "shape": [1], "names": None}
    row_type = pq.ParquetFile(out / DATA).schema_arrow.field(LANGUAGE_PERSISTENT).type.value_type
    assert [f.name for f in row_type] == list(PERSISTENT_ROW_FIELDS)
    assert str(row_type.field("timestamp").type) == "float"
    assert os.path.samefile(small_dataset / VIDEO, out / VIDEO)  # videos hardlinked, not rewritten
    a = read_columns(small_dataset, [CONTACT_GATE, "timestamp", "index"])
    b = read_columns(out, [CONTACT_GATE, "timestamp", "index"])
    assert all(np.array_equal(a[k], b[k]) for k in a)

    # lerobot's loader: every frame carries its episode's rows; active_at gives each frame's phase
    ds = open_dataset(out)
    assert ds.meta.has_language_columns
    ph, _, _ = phasefile.load(small_dataset)
    hf = ds.hf_dataset.with_format(None)
    rows = hf[LANGUAGE_PERSISTENT]
    for i, (e, t) in enumerate(zip(hf["episode_index"], hf["timestamp"], strict=True)):
        assert [(r["content"], r["timestamp"]) for r in rows[i]] == want[e]
        assert {(r["role"], r["style"], r["camera"], r["tool_calls"]) for r in rows[i]} == \
            {("assistant", "subtask", None, None)}
        assert active_at(t, persistent=rows[i], style="subtask")["content"] == PHASE_NAMES[int(ph["phase"][i])]
    assert hf[LANGUAGE_EVENTS] == [[] for _ in rows]
    item = ds[len(ds) - 1]  # the item lerobot's training loop gets, videos decoded
    last = active_at(float(item["timestamp"]), persistent=item[LANGUAGE_PERSISTENT], style="subtask")
    assert last is not None and last["content"] == PHASE_NAMES[int(ph["phase"][-1])]

    report = validate(out)
    assert report.errors == [], report.errors
    assert {w.key for w in report.warnings} <= {LANGUAGE_PERSISTENT, LANGUAGE_EVENTS}, report.warnings
    man = json.loads((out / MANIFEST).read_text())
    pytest.importorskip("jsonschema").validate(man, schema("manifest"))
    assert man["history"][-1]["command"] == "curate annotate"
    assert man["history"][-1]["annotations"]["rows"] == res["rows"]


def test_in_place_reruns_and_refusals(small_dataset: Path, tmp_path: Path) -> None:
    from lerobot.annotations.steerable_pipeline.reader import iter_episodes
    from lerobot.annotations.steerable_pipeline.staging import EpisodeStaging
    from lerobot.annotations.steerable_pipeline.writer import LanguageColumnsWriter

    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds, copy_function=os.link)
    first = json.loads(_cli(str(ds), "--in-place", "--json").stdout)
    assert first["backup"] is not None and Path(first["backup"]).is_dir()
    assert digests(Path(first["backup"])) == digests(small_dataset)
    again = json.loads(_cli(str(ds), "--in-place", "--json").stdout)  # its own rows are replaced, not doubled
    assert again["episodes"] == first["episodes"]
    rows = pq.read_table(ds / DATA, columns=["language_persistent"]).column(0).to_pylist()
    assert len(rows[0]) == len(first["episodes"][0]["subtasks"])
    hist = json.loads((ds / MANIFEST).read_text())["history"]
    assert [h["command"] for h in hist].count("curate annotate") == 2

    res = _cli(str(ds), "--out", str(tmp_path / "x"), "--in-place", ok=False)
    assert res.exit_code == 2
    taken = tmp_path / "taken"
    taken.mkdir()
    res = _cli(str(ds), "--out", str(taken), ok=False)
    assert isinstance(res.exception, DatasetError) and "already exists" in str(res.exception)
    assert list(taken.iterdir()) == []

    # annotations of lerobot's other kinds (a plan written by its own writer) would be dropped: refused
    foreign = tmp_path / "foreign"
    shutil.copytree(small_dataset, foreign)
    plan = [{"role": "assistant", "content": "1. peel", "style": "plan", "timestamp": 0.0, "tool_calls": None}]
    EpisodeStaging(tmp_path / "rows", 1).write("plan", plan)
    LanguageColumnsWriter().write_all(list(iter_episodes(foreign)), tmp_path / "rows", foreign)
    res = _cli(str(foreign), "--out", str(tmp_path / "y"), ok=False)
    assert isinstance(res.exception, DatasetError) and "episode 1" in str(res.exception) \
        and "'plan'" in str(res.exception)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["ds", Path(first["backup"]).name,
                                                                 Path(again["backup"]).name, "taken", "foreign",
                                                                 "rows"])
