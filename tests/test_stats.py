"""Gate statistics, contact phases and dataset statistics: known answers, independent numpy, the paper."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jsonschema
import numpy as np
import pyarrow.parquet as pq
import pytest

from tactool.core.gate import GateParams, gate
from tactool.core.phases import APPROACH, CONTACT, RELEASE, PhaseParams, contact_runs, onsets, segment
from tactool.dataset import phasefile as phases_io
from tactool.dataset.reader import episode_meta, read_columns
from tactool.stats.datasetstats import dataset_stats
from tactool.stats.gatestats import EpisodeGate, gate_stats, load_episodes, rho_stats, sample_episodes
from tactool.stats.run import StatsOptions, write_stats
from tests.helpers import schema

PAPER = {"median": 1.73e-3, "p90": 6.08e-3, "mean": 2.73e-3, "std": 2.32e-3}


def test_rho_stats_known_answer() -> None:
    s = rho_stats([1.0, 2.0, 3.0, 4.0])
    assert s["count"] == 4 and s["median"] == 2.5 and s["mean"] == 2.5
    assert s["p90"] == pytest.approx(3.7)  # linear interpolation at position 0.9 * 3
    assert s["std"] == pytest.approx(np.sqrt(1.25)) and s["cv"] == pytest.approx(np.sqrt(1.25) / 2.5)


def test_gate_stats_excludes_t0_and_spans() -> None:
    p = GateParams()
    # t = 0 is rho_0 = 0 by definition: it must not enter any statistic
    eps = [EpisodeGate(0, "a", np.array([0.0, 1e-3, 3e-3]), gate([0.0, 1e-3, 3e-3], p)),
           EpisodeGate(1, "b", np.array([0.0, 2e-3, 2e-3, 2e-3]), gate([0.0, 2e-3, 2e-3, 2e-3], p))]
    gs = gate_stats(eps, p)
    assert gs["rho"]["count"] == 5 and gs["rho"]["median"] == pytest.approx(2e-3)
    g0 = gate([1e-3, 3e-3], p)
    row = gs["episodes"][0]
    assert row["gate_span"] == pytest.approx((g0.max() - g0.min()) / 0.85)
    assert row["gate_time_mean"] == pytest.approx(g0.mean())
    assert gs["episodes"][1]["gate_span"] == 0.0 and gs["episodes"][1]["gate_time_mean"] == pytest.approx(0.575)
    assert {t["task"]: t["episodes"] for t in gs["tasks"]} == {"a": 1, "b": 1}
    jsonschema.validate(gs, schema("gate-stats"))


def _paper_array() -> np.ndarray:
    """874 values (the paper's 5 episodes, t >= 1) whose median and p90 are the paper's by construction,
    with the upper groups shaped so that mean and std are too."""
    med, p90, mean, std = PAPER["median"], PAPER["p90"], PAPER["mean"], PAPER["std"]
    # sorted: x[436] = x[437] = median (n even); numpy's p90 sits at 0.9 * 873 = 785.7, so x[785] = x[786] = p90
    lo = np.linspace(0.4e-3, med, 437)
    v = np.linspace(0, 1, 349)[1:-1]
    u = np.linspace(0, 1, 87) ** 2

    def build(q: float) -> np.ndarray:
        mid = np.concatenate(([med], med + (p90 - med) * v ** q, [p90, p90]))
        base = np.concatenate((lo, mid, np.full(87, p90)))
        a = (mean * 874 - base.sum()) / u.sum()  # the top group's scale fixes the mean exactly
        return np.concatenate((lo, mid, p90 + a * u))

    a, b = 1.0, 2.0
    for _ in range(60):  # std grows with q: bisect for the paper's std
        q = (a + b) / 2
        a, b = (q, b) if build(q).std() < std else (a, q)
    return build((a + b) / 2)


def test_paper_numbers_reproduce_from_definitions() -> None:
    x = _paper_array()
    assert len(x) == 874
    s = rho_stats(x)
    assert s["median"] == pytest.approx(PAPER["median"], rel=1e-9)
    assert s["p90"] == pytest.approx(PAPER["p90"], rel=1e-9)
    assert s["mean"] == pytest.approx(PAPER["mean"], rel=1e-6)
    assert s["std"] == pytest.approx(PAPER["std"], rel=1e-6)
    assert s["cv"] == pytest.approx(0.85, abs=0.005)  # "coefficient of variation std/mean ~ 0.85"
    p = GateParams()
    # the gate's fixed points: g(0) ~ g_min, g(m) the midpoint, slope at m = (g_max - g_min) k / (4 (s + eps))
    assert float(gate(0.0, p)) == pytest.approx(0.15, abs=3e-4)
    assert float(gate(p.m, p)) == pytest.approx(0.575)
    h = 1e-8
    slope = (float(gate(p.m + h, p)) - float(gate(p.m - h, p))) / (2 * h)
    assert slope == pytest.approx(0.85 * 4 / (4 * (p.s + p.eps)), rel=1e-4) and slope == pytest.approx(850, rel=1e-3)


def test_sample_is_seeded_and_distinct() -> None:
    a = sample_episodes(list(range(40)), 5, seed=3)
    assert a == sample_episodes(list(range(40)), 5, seed=3) and len(set(a)) == 5 and a == sorted(a)
    assert a != sample_episodes(list(range(40)), 5, seed=4)
    assert sample_episodes([4, 2], None, 0) == [2, 4]


def test_phases_hysteresis() -> None:
    p = PhaseParams(on=0.75, off=0.5, min_gap_s=0.1, min_contact_s=0.1, fps=30)  # gap 3, shortest 3 frames
    g = np.array([0.2] * 5 + [0.8] + [0.6] * 4 + [0.3] * 2 + [0.9] * 3 + [0.2] * 6 + [0.8] * 2 + [0.2] * 3)
    # contact 5..9 (on at 0.8, held above off), a 2-frame dip bridged, 12..14; a 2-frame blip dropped
    assert contact_runs(g, p) == [(5, 15)]
    ph = segment(g, p)
    assert (ph[:5] == APPROACH).all() and (ph[5:15] == CONTACT).all() and (ph[15:] == RELEASE).all()
    assert onsets(ph) == [5]
    assert (segment(np.full(10, 0.3), p) == APPROACH).all()
    with pytest.raises(ValueError, match="off"):
        PhaseParams(on=0.4, off=0.6)


def test_phases_stored_at_conversion(small_dataset: Path) -> None:
    stored = phases_io.read(small_dataset)
    assert stored is not None
    cols, params = stored
    assert params == PhaseParams()
    data = read_columns(small_dataset, ["observation.contact.gate"])
    assert np.array_equal(cols["episode_index"], data["episode_index"])
    assert np.array_equal(cols["frame_index"], data["frame_index"])
    # recomputed from the gate column as any reader would: the same phases
    again, _, origin = phases_io.load(small_dataset, PhaseParams(on=0.75, off=0.5, min_gap_s=0.3,
                                                                 min_contact_s=0.2, fps=30.0))
    assert origin == "stored" and np.array_equal(again["phase"], cols["phase"])
    other, p2, origin2 = phases_io.load(small_dataset, PhaseParams(on=0.9, off=0.8))
    assert origin2 == "computed" and p2.on == 0.9 and len(other["phase"]) == len(cols["phase"])


def test_phases_follow_synthetic_contact(small_dataset: Path) -> None:
    """The first contact onset lands within 0.3 s of the scripted contact start."""
    from tactool.synth import SynthConfig, episode_truth
    from tests.conftest import SMALL

    cfg = SynthConfig(**SMALL)  # type: ignore[arg-type]
    cols, _, _ = phases_io.load(small_dataset)
    for ep in range(4):
        truth = episode_truth(cfg, ep)
        start = next(p.start_s for p in truth.phases if p.name == "contact")
        on = onsets(cols["phase"][cols["episode_index"] == ep])
        assert on, f"episode {ep}: no contact found"
        assert abs(on[0] / 30 - start) < 0.3, (ep, on[0] / 30, start)


def test_dataset_stats_against_numpy(small_dataset: Path) -> None:
    ds = dataset_stats(small_dataset)
    jsonschema.validate(json.loads(json.dumps(ds)), schema("dataset-stats"))
    table = pq.read_table(sorted((small_dataset / "data").rglob("*.parquet"))[0]).to_pandas()
    state = np.stack(table["observation.state"].to_numpy())
    names = json.loads((small_dataset / "meta" / "info.json").read_text())["features"]["observation.state"]["names"]
    dims = ds["features"]["observation.state"]["dims"]
    assert [d["name"] for d in dims] == names
    for i, d in enumerate(dims):
        col = state[:, i].astype(np.float64)
        assert d["min"] == pytest.approx(col.min()) and d["max"] == pytest.approx(col.max())
        assert d["mean"] == pytest.approx(col.mean()) and d["std"] == pytest.approx(col.std(), abs=1e-9)
        assert d["q50"] == pytest.approx(np.percentile(col, 50))
        assert sum(d["hist"]["counts"]) == len(col)
    assert ds["dataset"]["episodes"] == 4 and ds["dataset"]["frames"] == len(table)
    assert sum(t["episodes"] for t in ds["dataset"]["tasks"]) == 4
    metas = {m["episode_index"]: m for m in episode_meta(small_dataset)}
    for role, s in ds["sync"]["streams"].items():
        assert s["messages"] == sum(m["streams"][role]["messages"] for m in metas.values())
        assert s["dropped"] == sum(m["streams"][role]["dropped"] for m in metas.values())
        assert s["skew_ms_max"] == pytest.approx(max(m["streams"][role]["max_abs_skew_ms"] for m in metas.values()))
    cols, _, _ = phases_io.load(small_dataset)
    for row in ds["episodes"]:
        ph = cols["phase"][cols["episode_index"] == row["episode_index"]]
        assert row["contact_fraction"] == pytest.approx(np.mean(ph == CONTACT))
        assert row["onsets"] == len(onsets(ph))
        assert row["length"] == len(ph)


def test_dataset_stats_warnings(small_dataset: Path, tmp_path: Path) -> None:
    from tactool.stats.datasetstats import Thresholds

    ds = dataset_stats(small_dataset, thresholds=Thresholds(min_seconds=10.0, skew_ms=0.5, gap_fraction=0.0))
    kinds = {w["kind"] for w in ds["warnings"]}
    assert {"too_short", "bad_sync"} <= kinds
    assert all(w["message"].startswith(f"episode {w['episode_index']}:") for w in ds["warnings"]
               if w["episode_index"] is not None)
    assert all("too_short" in r["warnings"] for r in ds["episodes"])
    # a dataset that has lost its wrist camera reports it missing
    info_p = tmp_path / "ds" / "meta" / "info.json"
    shutil.copytree(small_dataset, tmp_path / "ds")
    inf = json.loads(info_p.read_text())
    del inf["features"]["observation.images.wrist"]
    info_p.write_text(json.dumps(inf))
    ds2 = dataset_stats(tmp_path / "ds")
    assert any(w["kind"] == "missing_stream" and "wrist" in w["message"] for w in ds2["warnings"])


def test_write_stats_files(small_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    summary = write_stats(small_dataset, out, StatsOptions(sample=2, seed=1, formats=("png", "svg")))
    gs = json.loads((out / "gate_stats.json").read_text())
    jsonschema.validate(gs, schema("gate-stats"))
    jsonschema.validate(json.loads((out / "dataset_stats.json").read_text()), schema("dataset-stats"))
    assert gs["sample"]["k"] == 2 and len(gs["sample"]["episodes"]) == 2
    eps = {e.episode_index: e for e in load_episodes(small_dataset)}
    rho = np.concatenate([eps[i].rho[1:] for i in gs["sample"]["episodes"]])
    assert gs["rho"]["median"] == pytest.approx(np.median(rho)) and gs["rho"]["count"] == len(rho)
    for name in ("rho_histogram", "gate_curve", "episode_panels"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 10_000
        assert (out / "figures" / f"{name}.svg").read_text().lstrip().startswith("<?xml")
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "peel the cucumber" in html
    assert summary["gate"]["rho"]["count"] == len(rho)
    with pytest.raises(Exception, match="is a dataset"):
        write_stats(small_dataset, small_dataset, StatsOptions())


@pytest.mark.slow
def test_synthetic_peel_cucumber_near_paper(tmp_path: Path) -> None:
    """Five peel-cucumber episodes land near the paper's Peel Cucumber statistics."""
    from tactool.convert import ConvertOptions, convert
    from tactool.synth import SynthConfig, write_logs

    logs = write_logs(tmp_path / "logs", SynthConfig(format="rosbag1", episodes=5, seconds=6.0,
                                                     task="peel-cucumber", scale=0.25, seed=0))
    res = convert(logs, tmp_path / "ds", ConvertOptions())
    assert res.out is not None
    gs = gate_stats(load_episodes(res.out), GateParams())
    assert abs(gs["rho"]["median"] / PAPER["median"] - 1) < 0.30, gs["rho"]
    assert abs(gs["rho"]["p90"] / PAPER["p90"] - 1) < 0.30, gs["rho"]
    for row in gs["episodes"]:
        assert 0.4 <= row["gate_time_mean"] <= 0.7, row
