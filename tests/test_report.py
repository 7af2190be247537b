from __future__ import annotations

import base64
import gc
import re
import shutil
import subprocess
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tactool.core.gate import GateParams, gate
from tactool.stats import figures as F
from tactool.stats.report import encode_thumbnail, fmt, render_report, sparkline
from tests.helpers import imdecode, imread

XSS = "<script>alert(1)</script>"
SECTIONS = ("Tasks", "Warnings", "Contact gate", "Tactile activity", "Sync quality", "Feature distributions",
            "Episodes")


def _rho(rng: np.random.Generator, n: int) -> np.ndarray:
    r = np.abs(rng.normal(1e-3, 4e-4, n))
    a, b = n // 3, 2 * n // 3
    r[a:b] += np.abs(rng.normal(3e-3, 1.5e-3, b - a))
    r[0] = 0.0
    return r


def _hist(rng: np.random.Generator, bins: int = 24) -> dict[str, Any]:
    counts, edges = np.histogram(rng.normal(0, 1, 500), bins=bins)
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}


def make_stats(n_episodes: int = 6, seed: int = 0) -> tuple[dict[str, Any], dict[str, Any]]:
    """Hand-built dataset_stats and gate_stats dicts of the documented shape."""
    rng = np.random.default_rng(seed)
    tasks = ["peel-cucumber", XSS, "insert-usb"]
    episodes: list[dict[str, Any]] = []
    for i in range(n_episodes):
        length = int(rng.integers(100, 400))
        warns = ["sync gap on wrist camera"] if i % 7 == 3 else []
        episodes.append({
            "episode_index": i, "task": tasks[i % 3], "length": length, "duration_s": length / 30,
            "success": None if i % 5 == 4 else bool(i % 2), "operator": "op-a", "contact_fraction": float(rng.random()),
            "onsets": int(rng.integers(0, 4)), "first_onset_s": 1.5, "gate_time_mean": float(rng.uniform(0.2, 0.8)),
            "gate_span": float(rng.uniform(0.3, 0.85)), "rho_median": float(rng.uniform(1e-3, 3e-3)),
            "skew_ms_max": float(rng.uniform(1, 20)), "gaps": int(i % 7 == 3), "dropped": 0, "warnings": warns,
        })
    frames = sum(e["length"] for e in episodes)
    dims = [{"name": f"joint_{j}", "min": -1.0, "max": 1.0, "mean": 0.01, "std": 0.3, "q01": -0.9, "q50": 0.0,
             "q99": 0.9, "hist": _hist(rng)} for j in range(7)]
    stats = {
        "dataset": {"path": "/data/ds/peel", "codebase_version": "v3.0", "fps": 30, "robot_type": "franka",
                    "episodes": n_episodes, "frames": frames, "duration_s": frames / 30,
                    "tasks": [{"task": t, "episodes": n_episodes // 3, "frames": frames // 3} for t in tasks],
                    "tactool": True},
        "features": {"observation.state": {"dims": dims}, "action": {"dims": dims[:4]}},
        "sync": {"available": True,
                 "streams": {"third_person": {"topic": "/cam/third/image", "episodes": n_episodes, "messages": 9000,
                                              "gaps": 1, "duplicated": 0, "dropped": 2, "skew_ms_p95": 4.2,
                                              "skew_ms_max": 17.0},
                             "tactile_left": {"topic": "/tac/left", "episodes": n_episodes, "messages": 9001,
                                              "gaps": 0, "duplicated": 1, "dropped": 0, "skew_ms_p95": 2.0,
                                              "skew_ms_max": 5.5}},
                 "skew_ms": {"mean": 2.1, "p50": 1.7, "p95": 4.2, "max": 17.0, "hist": _hist(rng, 40)}},
        "tactile": {"available": True, "phase_params": {"on": 0.004, "off": 0.002}, "onsets_total": 12,
                    "contact_fraction": {"mean": 0.4, "min": 0.0, "max": 0.9}, "episodes_without_contact": 1},
        "episodes": episodes,
        "warnings": [{"episode_index": e["episode_index"], "kind": "sync_gap", "message": e["warnings"][0]}
                     for e in episodes if e["warnings"]] + [{"episode_index": None, "kind": "fps", "message": XSS}],
    }
    rho_block = {"count": frames, "median": 1.3e-3, "p90": 5e-3, "mean": 2e-3, "std": 1.8e-3, "cv": 0.9}
    gate_stats = {
        "params": GateParams().to_dict(), "rho": rho_block,
        "episodes": [{k: e[k] for k in ("episode_index", "task", "length", "gate_span", "gate_time_mean")}
                     for e in episodes],
        "tasks": [{"task": t, "episodes": n_episodes // 3, "rho": rho_block, "gate_span_mean": 0.6,
                   "gate_time_mean_min": 0.2, "gate_time_mean_max": 0.8} for t in tasks],
        "sample": {"k": 3, "seed": 0, "episodes": [0, 1, 2]},
    }
    return stats, gate_stats


@pytest.fixture(scope="module")
def figs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("figs")
    rng = np.random.default_rng(1)
    eps = [_rho(rng, 240) for _ in range(3)]
    allr = np.concatenate([e[1:] for e in eps])
    p = GateParams()
    return {
        "rho_histogram": F.rho_histogram(allr, p, out / "rho_histogram")[0],
        "gate_curve": F.gate_curve(allr, GateParams(m=0.003), out / "gate_curve", others=[("paper", p)])[0],
        "episode_panels": F.episode_panels([(f"episode {i}", e, gate(e, p)) for i, e in enumerate(eps)], p,
                                           out / "episode_panels")[0],
    }


def _thumbs(n: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(2)
    return [{"episode_index": i, "frame_index": 40 + i, "time_s": (40 + i) / 30,
             "images": {"observation.images.third_person": rng.integers(0, 256, (240, 320, 3), dtype=np.uint8),
                        "observation.images.tactile_left": rng.integers(0, 256, (120, 90, 3), dtype=np.uint8)}}
            for i in range(n)]


def _color_pixels(img_bgr: np.ndarray, hex_color: str, tol: int = 40) -> int:
    rgb = np.array([int(hex_color[i:i + 2], 16) for i in (1, 3, 5)])
    diff = np.abs(img_bgr[..., ::-1].astype(np.int32) - rgb).sum(axis=2)
    return int((diff < tol).sum())


# --- figures -----------------------------------------------------------------------------------------------------


def test_figures_write_png_and_are_not_blank(figs: dict[str, Path]) -> None:
    for name, path in figs.items():
        img = imread(path)
        assert img.shape[0] > 300 and img.shape[1] > 500, name  # 200 dpi
        assert img.std() > 20, name
    panels = imread(figs["episode_panels"])
    assert _color_pixels(panels, F.RHO_COLOR) > 2000
    assert _color_pixels(panels, F.GATE_COLOR) > 2000
    curve = imread(figs["gate_curve"])
    assert _color_pixels(curve, F.GATE_COLOR) > 1000


def test_figures_svg_pdf_and_formats(tmp_path: Path) -> None:
    p = GateParams()
    rho = _rho(np.random.default_rng(3), 200)[1:]
    paths = F.gate_curve(None, p, tmp_path / "c", formats=("png", "SVG", "pdf", "png"))
    assert [x.name for x in paths] == ["c.png", "c.svg", "c.pdf"]
    assert paths[1].read_text().lstrip().startswith("<?xml") and paths[2].read_bytes()[:5] == b"%PDF-"
    assert b"/FontFile2" in paths[2].read_bytes()  # TrueType embedded, no Type 3
    # the same input gives the same vector files (no dates in the metadata)
    first = F.rho_histogram(rho, p, tmp_path / "h1", formats=("svg", "pdf"), title="peel")
    again = F.rho_histogram(rho, p, tmp_path / "h2", formats=("svg", "pdf"), title="peel")
    assert [a.read_bytes() for a in again] == [a.read_bytes() for a in first]
    for bad in (("jpg",), ("png", "eps")):
        with pytest.raises(ValueError, match=bad[-1]):
            F.gate_curve(rho, p, tmp_path / "x", formats=bad)
    assert not (tmp_path / "x.png").exists()


def test_figures_edge_cases(tmp_path: Path) -> None:
    p = GateParams()
    assert F.rho_histogram([], p, tmp_path / "empty")[0].is_file()
    one = [("short", [0.0], [0.15])]
    assert F.episode_panels(one, p, tmp_path / "one")[0].is_file()
    with pytest.raises(ValueError, match="at most 50"):
        F.episode_panels([("e", [0.0, 1e-3], [0.2, 0.3])] * 51, p, tmp_path / "many")
    with pytest.raises(ValueError, match="frames"):
        F.episode_panels([("e", [0.0, 1e-3], [0.2])], p, tmp_path / "bad")
    with pytest.raises(ValueError):
        F.episode_panels([], p, tmp_path / "none")
    rng = np.random.default_rng(4)
    eps = [(f"e{i}", r, gate(r, p)) for i, r in enumerate(_rho(rng, 90) for _ in range(5))]
    paths = F.episode_panels(eps, p, tmp_path / "grid", ncols=2, fps=15.0)
    img = imread(paths[0])
    assert img.shape[0] > img.shape[1] * 0.5


def test_figures_free_their_memory(tmp_path: Path) -> None:
    from matplotlib.figure import Figure

    def live() -> int:
        gc.collect()
        with warnings.catch_warnings():  # isinstance on every live object trips torch's deprecated aliases
            warnings.simplefilter("ignore")
            return sum(1 for o in gc.get_objects() if isinstance(o, Figure))

    p = GateParams()
    before = live()  # figures other tests' tracebacks may still hold
    for i in range(4):
        F.gate_curve([1e-3, 2e-3], p, tmp_path / f"c{i}")
    assert live() <= before


# --- report ------------------------------------------------------------------------------------------------------


def test_report_contents(tmp_path: Path, figs: dict[str, Path]) -> None:
    stats, gate_stats = make_stats(6)
    out = render_report(stats, gate_stats, figs, _thumbs(3), tmp_path / "sub" / "report.html")
    assert out == tmp_path / "sub" / "report.html"
    assert [p.name for p in out.parent.iterdir()] == ["report.html"]  # no temp file left behind
    page = out.read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page)
    assert "http://" not in page and "https://" not in page
    assert "@import" not in page and "url(" not in page
    assert page.count('src="data:image/png;base64,') == 3
    assert page.count('src="data:image/jpeg;base64,') == 6
    assert XSS not in page and html_escaped(XSS) in page
    for heading in SECTIONS:
        assert f"<h2>{heading}" in page
    assert page.count('<svg class="spark"') == 7 + 4 + 1
    assert "Warnings (2)" in page and "sync_gap" in page
    assert page.count("<tr", page.index('id="episodes"')) == 6 + 1


def html_escaped(s: str) -> str:
    import html

    return html.escape(s)


def test_report_without_gate_or_sync(tmp_path: Path) -> None:
    stats, _ = make_stats(2)
    stats["warnings"] = []
    stats["sync"] = {"available": False, "streams": {}, "skew_ms": None}
    stats["tactile"] = {"available": False, "phase_params": None, "contact_fraction": None, "onsets_total": 0,
                        "episodes_without_contact": 0}
    for e in stats["episodes"]:
        e.update(contact_fraction=None, onsets=None, gate_time_mean=None, rho_median=None, warnings=[])
    page = render_report(stats, None, {}, [], tmp_path / "r.html").read_text()
    assert "no warnings" in page and "gate statistics are unavailable" in page and "No synchronisation" in page
    with pytest.raises(FileNotFoundError):
        render_report(stats, None, {"gate_curve": tmp_path / "missing.png"}, [], tmp_path / "r2.html")


def test_report_scales_to_1000_episodes(tmp_path: Path, figs: dict[str, Path]) -> None:
    stats, gate_stats = make_stats(1000)
    page = render_report(stats, gate_stats, figs, _thumbs(10), tmp_path / "big.html").read_text()
    assert len(page.encode()) < 5_000_000
    tbody = page[page.index('id="episodes"'):]
    assert tbody.count("<tr") == 1000 + 1
    assert "<details><summary>" in page  # the long warning list folds


def test_helpers() -> None:
    assert fmt(None) == "–" and fmt(float("nan")) == "–" and fmt(True) == "yes" and fmt(12345) == "12,345"
    assert fmt(0.00012) == "1.200e-04" and fmt(0.00123) == "0.00123" and fmt(0.5) == "0.5"
    assert sparkline(None).endswith("</span>") and sparkline({"edges": [0, 1], "counts": [0]}).endswith("</span>")
    assert "<path d=\"M" in sparkline({"edges": [0, 1, 2], "counts": [3, 1]})
    uri = encode_thumbnail(np.zeros((480, 640, 3), np.uint8))
    img = imdecode(base64.b64decode(uri.split(",", 1)[1]))
    assert img.shape == (160, 213, 3)
    red = np.zeros((10, 10, 3), np.uint8)
    red[..., 0] = 255
    back = imdecode(base64.b64decode(encode_thumbnail(red).split(",", 1)[1]))
    assert back[..., 2].mean() > 200 and back[..., 0].mean() < 50  # RGB in, red stays red
    with pytest.raises(ValueError):
        encode_thumbnail(np.zeros((4, 4, 3), np.float32))


# --- headless Chromium -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("headless Chromium not installed (Debian package chromium; `make system` installs it)")
    return exe


def _chromium(exe: str, tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp / 'profile'}", "--hide-scrollbars", "--window-size=1280,2000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)


def test_report_in_headless_chromium(tmp_path: Path, figs: dict[str, Path], chromium: str) -> None:
    stats, gate_stats = make_stats(40)
    report = render_report(stats, gate_stats, figs, _thumbs(3), tmp_path / "report.html")
    shot = tmp_path / "shot.png"
    res = _chromium(chromium, tmp_path, f"--screenshot={shot}", report.as_uri())
    assert shot.is_file(), res.stderr[-2000:]
    img = imread(shot)
    assert img.shape[:2] == (2000, 1280)
    colors, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    assert len(colors) > 50
    assert 1 - counts.max() / counts.sum() > 0.15  # a real share of the page is not background

    # The DOM after scripts ran: the sorter marked the table ready, and "#sort=length:desc" sorted it on load.
    res = _chromium(chromium, tmp_path, "--dump-dom", report.as_uri() + "#sort=length:desc")
    dom = res.stdout
    for heading in SECTIONS:
        assert f"<h2>{heading}" in dom, res.stderr[-2000:]
    assert 'data-sortable="ready"' in dom
    body = dom[dom.index("<tbody>", dom.index('id="episodes"')):]
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", body.split("</tbody>")[0])
    assert len(rows) == 40
    lengths = [int(re.findall(r"<td[^>]*>([^<]*)</td>", r)[2].replace(",", "")) for r in rows]
    assert lengths == sorted(lengths, reverse=True)
