"""`tactool tsne`: the embedding, the figure and separability.json, from a dataset or a latents file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tactool.errors import TactoolError
from tactool.latent.run import TsneRun, run_tsne
from tactool.latent.tsne import TsneOptions, embed, representatives
from tests.helpers import imread, run_tactool


def _colours(png: Path) -> int:
    img = imread(png)
    return len(np.unique(img.reshape(-1, 3)[::7], axis=0))


def test_embed_is_deterministic_and_separates_clusters() -> None:
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(4 * c, 1, (60, 20)) for c in range(3)])
    for backend in ("opentsne", "sklearn"):
        a, used = embed(x, TsneOptions(seed=3, backend=backend, perplexity=15))
        b, _ = embed(x, TsneOptions(seed=3, backend=backend, perplexity=15))
        assert used == backend and a.shape == (180, 2)
        assert np.array_equal(a, b)
        centres = np.stack([a[i * 60:(i + 1) * 60].mean(axis=0) for i in range(3)])
        spread = max(a[i * 60:(i + 1) * 60].std(axis=0).max() for i in range(3))
        assert min(np.linalg.norm(centres[i] - centres[j]) for i in range(3) for j in range(i)) > 2 * spread
    with pytest.raises(TactoolError, match="at least 5"):
        embed(x[:3])
    with pytest.raises(TactoolError, match="--backend"):
        embed(x, TsneOptions(backend="umap"))


def test_representative_sits_inside_its_own_label() -> None:
    """A label that forms two clusters: its representative is inside one of them, not between them."""
    rng = np.random.default_rng(0)
    xy = np.concatenate([rng.normal((-10, 0), 1, (50, 2)), rng.normal((10, 0), 1, (50, 2)),
                         rng.normal((0, 0), 1, (50, 2))])
    labels = ["a"] * 100 + ["b"] * 50
    rep = representatives(xy, labels)
    assert abs(xy[rep["a"], 0]) > 5 and abs(xy[rep["b"], 0]) < 3


@pytest.mark.slow
def test_tsne_of_a_dataset(small_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "t"
    opts = TsneRun(label="phase", encoder="pixels", tsne=TsneOptions(seed=0, max_points=300))
    s = run_tsne(small_dataset, out, opts)
    assert s["points"] == 300 and s["frames"] >= 300
    emb = pq.read_table(out / "embedding.parquet").to_pandas()
    assert list(emb.columns) == ["x", "y", "label", "episode_index", "frame_index", "side"]
    assert len(emb) == 300 and set(emb["label"]) <= {"approach", "contact", "release"}
    assert set(emb["side"]) == {"left", "right"}
    sep = json.loads((out / "separability.json").read_text())
    for space in ("latent", "pixels"):
        assert 0 <= sep[space]["knn_accuracy"] <= 1 and -1 <= sep[space]["silhouette"] <= 1
        assert sep[space]["chance"] > 0
    assert sep["label"] == "phase" and sep["tsne"]["backend"] in ("opentsne", "sklearn")
    assert _colours(out / "tsne.png") > 50  # points in three colours and tactile thumbnails, not a blank
    again = run_tsne(small_dataset, out, opts)
    assert again["computed"] == 0  # every latent from the cache


@pytest.mark.slow
def test_tsne_cli_from_latents_file(small_dataset: Path, tmp_path: Path) -> None:
    lat = tmp_path / "pix.parquet"
    p = run_tactool("latent", "encode", str(small_dataset), "--encoder", "pixels", "--out", str(lat), "--every", "2",
                    "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["rows"] > 100
    p = run_tactool("tsne", str(lat), "--out", str(tmp_path / "t"), "--label", "observation.contact.gate", "--json",
                    "-q")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    emb = pq.read_table(s["files"]["embedding"]).to_pandas()
    assert emb["label"].dtype.kind == "f" and emb["label"].between(0.15, 1.0).all()  # the gate, continuous
    p = run_tactool("tsne", str(tmp_path / "nothing"), "--out", str(tmp_path / "t2"))
    assert p.returncode == 1 and "neither a LeRobot dataset" in p.stderr and "Traceback" not in p.stderr
    p = run_tactool("tsne", str(small_dataset), "--out", str(tmp_path / "t3"), "--encoder", "wan")
    assert p.returncode == 1 and "--weights" in p.stderr and "Traceback" not in p.stderr
