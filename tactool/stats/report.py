"""One self-contained HTML page for a dataset: statistics, gate figures, sync quality and a sortable episode table.

Everything is inline (CSS, a small sorting script, images as data: URIs) so the file opens offline and can be
mailed or archived as is. Per-episode content is one light table row each, so 1,000 episodes stay fast to render.
"""

from __future__ import annotations

import base64
import html
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tactool.files import write_text

THUMB_HEIGHT = 160
MAX_WARNINGS_SHOWN = 50
_MIME = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}
GATE_FIGURES = (
    ("rho_histogram", "Distribution of the frame-to-frame tactile change ρ_t (t ≥ 1)."),
    ("gate_curve", "Mapping ρ_t → g_t, with the data's quantiles marked on the curve."),
    ("episode_panels", "ρ_t (blue, left axis) and g_t (red, right axis) over time; dotted: episode p75 of ρ_t."),
)

_CSS = """
:root{--fg:#1d2330;--mute:#5f6b7a;--line:#dde2e8;--bg:#f5f6f8;--card:#fff;--warn:#b54708;--warnbg:#fff6e5;
--ok:#067647;--acc:#1f5fbf}
*{box-sizing:border-box}
body{margin:0;background:var(--bg);color:var(--fg);font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,
"Helvetica Neue",Arial,sans-serif}
main{max-width:1240px;margin:0 auto;padding:20px 24px 60px}
header h1{font-size:22px;margin:0 0 2px}header .path{color:var(--mute);font-family:ui-monospace,Menlo,Consolas,
monospace;font-size:12.5px;word-break:break-all}
nav{margin:10px 0 0;font-size:13px}nav a{color:var(--acc);text-decoration:none;margin-right:14px}
section{background:var(--card);border:1px solid var(--line);border-radius:8px;padding:14px 18px;margin:16px 0}
h2{font-size:17px;margin:0 0 10px}h3{font-size:14.5px;margin:16px 0 6px}
.kpis{display:flex;flex-wrap:wrap;gap:10px;margin:12px 0 4px}
.kpi{background:var(--card);border:1px solid var(--line);border-radius:8px;padding:8px 14px;min-width:120px}
.kpi b{display:block;font-size:19px}.kpi span{color:var(--mute);font-size:12px}
table{border-collapse:collapse;font-size:13px;margin:4px 0 8px}
th,td{padding:3px 9px;border-bottom:1px solid var(--line);text-align:left;white-space:nowrap}
th{background:#f0f2f5;font-weight:600}td.n,th.n{text-align:right;font-variant-numeric:tabular-nums}
.muted{color:var(--mute)}.small{font-size:12px}
.warnings{border-color:#f5c26b;background:var(--warnbg)}.warnings h2{color:var(--warn)}
.warnings ul{margin:4px 0;padding-left:20px}.warnings li{margin:1px 0}.kind{font-weight:600}
.nowarn{color:var(--ok);font-weight:600}
figure{margin:8px 0;display:inline-block;vertical-align:top;max-width:100%}
figure img{max-width:100%;height:auto;border:1px solid var(--line);border-radius:4px;background:#fff}
figcaption{color:var(--mute);font-size:12px;max-width:620px}
.figrow figure{width:49%;min-width:320px}.figrow figure img{width:100%}figure.wide img{max-width:960px;width:100%}
.thumbs td{vertical-align:top}.thumbs img{display:block;max-height:160px;border-radius:3px}
svg.spark{display:block}svg.spark path{fill:#5b8fd6}
.scroll{overflow-x:auto}
#episodes{max-height:720px;overflow:auto;border:1px solid var(--line);border-radius:6px}
#episodes table{margin:0;min-width:100%;font-size:12.5px}
#episodes thead th{position:sticky;top:0;cursor:pointer;user-select:none;z-index:1;white-space:normal;
vertical-align:bottom;line-height:1.25;padding:4px 6px}#episodes td{padding:2px 6px}#episodes{font-size:12.5px}
#episodes td:nth-child(2){max-width:180px;overflow:hidden;text-overflow:ellipsis}
#episodes thead th::after{content:"\\2195";color:#aab2bd;font-size:10px;margin-left:2px}
#episodes thead th[aria-sort=ascending]::after{content:"\\25B2";color:var(--acc)}
#episodes thead th[aria-sort=descending]::after{content:"\\25BC";color:var(--acc)}
#episodes tbody tr:nth-child(even){background:#fafbfc}#episodes tbody tr.w td:last-child{color:var(--warn);
font-weight:600}
footer{color:var(--mute);font-size:12px;text-align:center}
"""

# Click a header to sort (numeric columns by data-v); "#sort=<column>:<asc|desc>" in the URL sorts on load.
_JS = """
(function(){
var t=document.querySelector('#episodes table');if(!t)return;
var ths=t.tHead.rows[0].cells,tb=t.tBodies[0];
function key(r,i,num){var c=r.cells[i],v=c.getAttribute('data-v');if(v===null)v=c.textContent;
if(!num)return v.toLowerCase();if(v===''||v==='\\u2013')return null;var x=parseFloat(v);return isNaN(x)?null:x;}
function sort(i,dir){var num=ths[i].classList.contains('n'),rows=Array.prototype.slice.call(tb.rows);
var ks=rows.map(function(r,j){return [key(r,i,num),j,r];});
ks.sort(function(a,b){if(a[0]===b[0])return a[1]-b[1];if(a[0]===null)return 1;if(b[0]===null)return -1;
return (a[0]<b[0]?-1:1)*dir;});
var f=document.createDocumentFragment();ks.forEach(function(k){f.appendChild(k[2]);});tb.appendChild(f);
for(var j=0;j<ths.length;j++)ths[j].setAttribute('aria-sort','none');
ths[i].setAttribute('aria-sort',dir>0?'ascending':'descending');}
for(var i=0;i<ths.length;i++){(function(i){ths[i].addEventListener('click',function(){
sort(i,ths[i].getAttribute('aria-sort')==='ascending'?-1:1);});})(i);ths[i].setAttribute('aria-sort','none');}
var m=/^#sort=([\\w.-]+)(?::(asc|desc))?$/.exec(location.hash);
if(m){for(var j=0;j<ths.length;j++)if(ths[j].getAttribute('data-col')===m[1])sort(j,m[2]==='desc'?-1:1);}
t.setAttribute('data-sortable','ready');
})();
"""


def _e(v: Any) -> str:
    return html.escape(str(v), quote=True)


def fmt(v: Any, digits: int = 4) -> str:
    """Display form of a number: '–' for None/NaN, thousands separators for ints, `digits` significant for floats."""
    if v is None:
        return "–"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    if isinstance(v, float | np.floating):
        x = float(v)
        if not np.isfinite(x):
            return "–"
        if x != 0 and (abs(x) >= 1e6 or abs(x) < 1e-3):
            return f"{x:.{max(digits - 1, 1)}e}"
        return f"{x:.{digits}g}"
    return str(v)


def _duration(seconds: Any) -> str:
    if seconds is None:
        return "–"
    s = float(seconds)
    h, rem = divmod(round(s), 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def _table(headers: Sequence[str], rows: Iterable[Sequence[Any]], numeric: Sequence[bool] | None = None,
           cls: str = "") -> str:
    """A table from display values; numbers are formatted and right-aligned, strings escaped."""
    num = list(numeric) if numeric is not None else [False] * len(headers)
    head = "".join(f'<th class="n">{_e(h)}</th>' if n else f"<th>{_e(h)}</th>" for h, n in zip(headers, num,
                                                                                                  strict=True))
    body = []
    for row in rows:
        cells = []
        for v, n in zip(row, num, strict=True):
            if isinstance(v, _Raw):
                cells.append(f"<td>{v.html}</td>")
            else:
                cells.append(f'<td class="n">{_e(fmt(v))}</td>' if n else f"<td>{_e(fmt(v))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    c = f' class="{cls}"' if cls else ""
    return f"<table{c}><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


class _Raw:
    """Already-safe HTML placed in a table cell as is."""

    def __init__(self, markup: str) -> None:
        self.html = markup


def sparkline(hist: Mapping[str, Any] | None, width: int = 120, height: int = 22) -> str:
    """A tiny inline SVG bar chart of histogram counts: one <path>, so hundreds of them stay light."""
    if not hist or not hist.get("counts"):
        return '<span class="muted">–</span>'
    counts = np.asarray(hist["counts"], dtype=np.float64)
    top = counts.max()
    if top <= 0:
        return '<span class="muted">–</span>'
    w = width / counts.size
    parts = []
    for i, c in enumerate(counts):
        h = c / top * (height - 1)
        if h > 0:
            parts.append(f"M{i * w:.1f} {height}v{-max(h, 0.6):.1f}h{max(w - 0.4, 0.4):.1f}V{height}z")
    edges = hist.get("edges") or []
    tip = f"{fmt(edges[0])} … {fmt(edges[-1])}, {int(counts.sum()):,} values" if len(edges) >= 2 else ""
    return (f'<svg class="spark" width="{width}" height="{height}" viewBox="0 0 {width} {height}">'
            f"<title>{_e(tip)}</title><path d=\"{''.join(parts)}\"/></svg>")


def _data_uri(path: Path) -> str:
    mime = _MIME.get(path.suffix.lower())
    if mime is None:
        raise ValueError(f"figure {path} is not a png, svg or jpeg file")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _figure(path: Path, caption: str, alt: str, cls: str = "") -> str:
    c = f' class="{cls}"' if cls else ""
    return (f'<figure{c}><img src="{_data_uri(path)}" alt="{_e(alt)}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def encode_thumbnail(image: Any, max_height: int = THUMB_HEIGHT) -> str:
    """RGB (H,W,3) or gray (H,W) uint8 -> data: URI of a JPEG at most `max_height` px high."""
    import cv2

    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3)):
        raise ValueError(f"thumbnail must be uint8 (H,W,3) RGB or (H,W) gray, got {a.dtype} {a.shape}")
    if a.shape[0] > max_height:
        w = max(1, round(a.shape[1] * max_height / a.shape[0]))
        a = cv2.resize(a, (w, max_height), interpolation=cv2.INTER_AREA)
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)  # cv2 encodes BGR
    ok, buf = cv2.imencode(".jpg", a, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ValueError("thumbnail could not be encoded")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _kpi(value: str, label: str) -> str:
    return f'<div class="kpi"><b>{_e(value)}</b><span>{_e(label)}</span></div>'


def _header(stats: Mapping[str, Any]) -> str:
    ds = stats.get("dataset") or {}
    name = Path(str(ds.get("path") or "dataset")).name or "dataset"
    kpis = "".join([
        _kpi(fmt(ds.get("episodes")), "episodes"),
        _kpi(fmt(ds.get("frames")), "frames"),
        _kpi(_duration(ds.get("duration_s")), f"duration ({fmt(ds.get('duration_s'))} s)"),
        _kpi(fmt(ds.get("fps")), "fps"),
        _kpi(str(len(ds.get("tasks") or [])), "tasks"),
    ])
    meta = (f"LeRobot {_e(ds.get('codebase_version') or '–')} · robot {_e(ds.get('robot_type') or '–')} · "
            f"tactile gate data: {_e(fmt(ds.get('tactool')))}")
    tasks = ds.get("tasks") or []
    task_table = _table(["task", "episodes", "frames"],
                        ([t.get("task"), t.get("episodes"), t.get("frames")] for t in tasks), [False, True, True])
    nav = "".join(f'<a href="#{i}">{t}</a>' for i, t in (
        ("warnings", "Warnings"), ("gate", "Gate"), ("tactile", "Tactile"), ("sync", "Sync"),
        ("features", "Distributions"), ("episode-table", "Episodes")))
    return (f"<header><h1>{_e(name)}</h1><div class=\"path\">{_e(ds.get('path') or '')}</div>"
            f'<div class="kpis">{kpis}</div><div class="muted small">{meta}</div><nav>{nav}</nav></header>'
            f'<section id="tasks"><h2>Tasks</h2>{task_table if tasks else "<p class=muted>no tasks</p>"}</section>')


def _warnings(stats: Mapping[str, Any]) -> str:
    items = list(stats.get("warnings") or [])
    if not items:
        return '<section id="warnings"><h2>Warnings</h2><p class="nowarn">no warnings</p></section>'
    kinds = Counter(str(w.get("kind")) for w in items)
    summary = ", ".join(f"{_e(k)} × {n}" for k, n in kinds.most_common())

    def li(w: Mapping[str, Any]) -> str:
        ep = w.get("episode_index")
        where = f"episode {_e(ep)}: " if ep is not None else ""
        return f'<li><span class="kind">{_e(w.get("kind"))}</span> — {where}{_e(w.get("message"))}</li>'

    shown = "".join(li(w) for w in items[:MAX_WARNINGS_SHOWN])
    rest = items[MAX_WARNINGS_SHOWN:]
    more = (f"<details><summary>{len(rest):,} more</summary><ul>{''.join(li(w) for w in rest)}</ul></details>"
            if rest else "")
    return (f'<section id="warnings" class="warnings"><h2>Warnings ({len(items):,})</h2>'
            f'<p class="small">{summary}</p><ul>{shown}</ul>{more}</section>')


_RHO_KEYS = ("count", "median", "p90", "mean", "std", "cv")


def _gate(gate_stats: Mapping[str, Any] | None, figures: Mapping[str, Path]) -> str:
    out = ['<section id="gate"><h2>Contact gate</h2>']
    if gate_stats is None:
        out.append('<p class="muted">No tactile data: gate statistics are unavailable.</p>')
    else:
        rho = gate_stats.get("rho") or {}
        params = gate_stats.get("params") or {}
        out.append('<div class="figrow" style="display:flex;gap:28px;flex-wrap:wrap"><div><h3>ρ_t over t ≥ 1</h3>')
        out.append(_table(list(_RHO_KEYS), [[rho.get(k) for k in _RHO_KEYS]], [True] * len(_RHO_KEYS)))
        out.append("</div><div><h3>Gate parameters</h3>")
        keys = [k for k in ("m", "s", "k", "eps", "g_min", "g_max") if k in params]
        out.append(_table(keys, [[params[k] for k in keys]], [True] * len(keys)))
        out.append("</div></div>")
        tasks = gate_stats.get("tasks") or []
        if tasks:
            out.append("<h3>Per task</h3>")
            out.append(_table(
                ["task", "episodes", "ρ median", "ρ p90", "ρ cv", "gate span (mean)", "gate time-mean min",
                 "gate time-mean max"],
                ([t.get("task"), t.get("episodes"), (t.get("rho") or {}).get("median"),
                  (t.get("rho") or {}).get("p90"), (t.get("rho") or {}).get("cv"), t.get("gate_span_mean"),
                  t.get("gate_time_mean_min"), t.get("gate_time_mean_max")] for t in tasks),
                [False] + [True] * 7))
    figs = [(name, cap) for name, cap in GATE_FIGURES if name in figures]
    if figs:
        row = "".join(_figure(figures[n], cap, n) for n, cap in figs if n != "episode_panels")
        out.append(f'<div class="figrow">{row}</div>')
    if "episode_panels" in figures:
        sample = (gate_stats or {}).get("sample") or {}
        eps = sample.get("episodes") or []
        note = ""
        if eps:
            shown = ", ".join(str(e) for e in eps[:50])
            note = f" Episodes {shown} (sample k={fmt(sample.get('k'))}, seed={fmt(sample.get('seed'))})."
        out.append(_figure(figures["episode_panels"], GATE_FIGURES[2][1] + note, "episode_panels", "wide"))
    out.append("</section>")
    return "".join(out)


def _thumbnails(thumbnails: Sequence[Mapping[str, Any]]) -> str:
    if not thumbnails:
        return ""
    keys: list[str] = []
    for th in thumbnails:
        for k in th.get("images") or {}:
            if k not in keys:
                keys.append(k)
    rows = []
    for th in thumbnails:
        imgs = th.get("images") or {}
        cells = "".join(
            f'<td><img src="{encode_thumbnail(imgs[k])}" alt="{_e(k)}"></td>' if k in imgs
            else '<td class="muted">–</td>' for k in keys)
        rows.append(f"<tr><td>episode {_e(th.get('episode_index'))}<br><span class=\"muted small\">frame "
                    f"{_e(fmt(th.get('frame_index')))} · {_e(fmt(th.get('time_s'), 3))} s</span></td>{cells}</tr>")
    head = "".join(f"<th>{_e(k)}</th>" for k in keys)
    return (f'<h3>Frames at contact onset</h3><div class="scroll"><table class="thumbs"><thead><tr><th>episode</th>'
            f"{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>")


def _tactile(stats: Mapping[str, Any], thumbnails: Sequence[Mapping[str, Any]]) -> str:
    tac = stats.get("tactile") or {}
    out = ['<section id="tactile"><h2>Tactile activity</h2>']
    if not tac.get("available"):
        out.append('<p class="muted">No tactile streams in this dataset.</p>')
    else:
        cf = tac.get("contact_fraction") or {}
        out.append(_table(
            ["contact fraction mean", "min", "max", "onsets (total)", "episodes without contact"],
            [[cf.get("mean"), cf.get("min"), cf.get("max"), tac.get("onsets_total"),
              tac.get("episodes_without_contact")]], [True] * 5))
        pp = tac.get("phase_params")
        if pp:
            out.append('<p class="small muted">contact phase parameters: '
                       + ", ".join(f"{_e(k)} = {_e(fmt(v))}" for k, v in pp.items()) + "</p>")
    out.append(_thumbnails(thumbnails))
    out.append("</section>")
    return "".join(out)


def _sync(stats: Mapping[str, Any]) -> str:
    sync = stats.get("sync") or {}
    out = ['<section id="sync"><h2>Sync quality</h2>']
    if not sync.get("available"):
        out.append('<p class="muted">No synchronisation report was recorded for this dataset.</p></section>')
        return "".join(out)
    streams = sync.get("streams") or {}
    cols = ("topic", "episodes", "messages", "gaps", "duplicated", "dropped", "skew_ms_p95", "skew_ms_max")
    out.append('<div class="scroll">')
    out.append(_table(
        ["stream", "topic", "episodes", "messages", "gaps", "duplicated", "dropped", "skew p95 [ms]",
         "skew max [ms]"],
        ([name] + [s.get(c) for c in cols] for name, s in streams.items()), [False, False] + [True] * 7))
    out.append("</div>")
    skew = sync.get("skew_ms")
    if skew:
        out.append("<h3>Skew to the grid, all streams [ms]</h3>")
        out.append(_table(["mean", "p50", "p95", "max", "histogram"],
                          [[skew.get("mean"), skew.get("p50"), skew.get("p95"), skew.get("max"),
                            _Raw(sparkline(skew.get("hist"), 240, 40))]], [True] * 4 + [False]))
    out.append("</section>")
    return "".join(out)


_DIM_KEYS = ("min", "q01", "q50", "q99", "max", "mean", "std")


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", s)


def _features(stats: Mapping[str, Any], figures: Mapping[str, Path]) -> str:
    feats = stats.get("features") or {}
    out = ['<section id="features"><h2>Feature distributions</h2>']
    if not feats:
        out.append('<p class="muted">No numeric features.</p>')
    for key, feat in feats.items():
        dims = feat.get("dims") or []
        out.append(f'<h3 id="f-{_e(_slug(key))}">{_e(key)} <span class="muted small">({len(dims)} dims)</span></h3>')
        out.append('<div class="scroll">')
        out.append(_table(["name", *_DIM_KEYS, "histogram"],
                          ([d.get("name"), *(d.get(k) for k in _DIM_KEYS), _Raw(sparkline(d.get("hist")))]
                           for d in dims), [False] + [True] * len(_DIM_KEYS) + [False]))
        out.append("</div>")
        fig = figures.get(f"dist_{key}")
        if fig is not None:
            out.append(_figure(fig, f"Distribution of {key}.", f"dist_{key}"))
    out.append("</section>")
    return "".join(out)


# (header, episode key, numeric, display scale); rho in units of 1e-3 as in the figures
_EP_COLS: tuple[tuple[str, str, bool, float], ...] = (
    ("episode", "episode_index", True, 1), ("task", "task", False, 1), ("length", "length", True, 1),
    ("duration [s]", "duration_s", True, 1), ("success", "success", False, 1),
    ("contact fraction", "contact_fraction", True, 1), ("onsets", "onsets", True, 1),
    ("gate time‑mean", "gate_time_mean", True, 1), ("gate span", "gate_span", True, 1),
    ("ρ median [×10⁻³]", "rho_median", True, 1e3), ("max skew [ms]", "skew_ms_max", True, 1),
    ("gaps", "gaps", True, 1), ("dropped", "dropped", True, 1), ("warnings", "warnings", True, 1),
)


def _episode_row(ep: Mapping[str, Any]) -> str:
    cells = []
    for _, key, numeric, scale in _EP_COLS:
        v = ep.get(key)
        if key == "warnings":
            v = len(v or [])
        if scale != 1 and isinstance(v, int | float) and not isinstance(v, bool):
            v = float(v) * scale
        text = _e(fmt(v, 3))
        if numeric:
            # data-v only where the shown text is not the exact number (rounded floats, thousands separators)
            raw = "" if v is None else repr(float(v)) if isinstance(v, float) else str(v)
            cells.append(f'<td class="n" data-v="{_e(raw)}">{text}</td>' if raw != text
                         else f'<td class="n">{text}</td>')
        elif key == "task":
            cells.append(f'<td title="{text}">{text}</td>')  # long task names are cut with an ellipsis
        else:
            cells.append(f"<td>{text}</td>")
    cls = ' class="w"' if ep.get("warnings") else ""
    return f"<tr{cls}>{''.join(cells)}</tr>"


def _episodes(stats: Mapping[str, Any]) -> str:
    eps = stats.get("episodes") or []
    head = "".join(f'<th class="{"n" if n else ""}" data-col="{_e(key)}">{_e(h)}</th>' for h, key, n, _ in _EP_COLS)
    rows = "".join(_episode_row(ep) for ep in eps)
    return (f'<section id="episode-table"><h2>Episodes ({len(eps):,})</h2>'
            '<p class="small muted">Click a column header to sort.</p>'
            f'<div id="episodes"><table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table></div></section>')


def _extra_figures(figures: Mapping[str, Path]) -> str:
    known = {n for n, _ in GATE_FIGURES}
    rest = [n for n in figures if n not in known and not n.startswith("dist_")]
    if not rest:
        return ""
    return ('<section id="figures"><h2>Figures</h2>' + "".join(_figure(figures[n], n, n) for n in rest)
            + "</section>")


def render_report(
    stats: dict[str, Any],
    gate_stats: dict[str, Any] | None,
    figures: dict[str, Path],
    thumbnails: list[dict[str, Any]],
    out: Path,
) -> Path:
    """Write the dataset report to `out` (atomically) and return `out`.

    `figures` maps a name to an image file; "rho_histogram", "gate_curve" and "episode_panels" go to the gate
    section, "dist_<feature key>" under that feature's table, any other name to a figures section at the end.
    """
    from tactool import __version__

    for name, path in figures.items():
        if not Path(path).is_file():
            raise FileNotFoundError(f"figure {name!r}: {path} does not exist")
    figs = {name: Path(path) for name, path in figures.items()}
    ds = stats.get("dataset") or {}
    title = f"tactool report — {Path(str(ds.get('path') or 'dataset')).name}"
    body = "".join([
        _header(stats), _warnings(stats), _gate(gate_stats, figs), _tactile(stats, thumbnails), _sync(stats),
        _features(stats, figs), _episodes(stats), _extra_figures(figs),
    ])
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width,initial-scale=1">'
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body><main>{body}"
        f"<footer>tactool {_e(__version__)}</footer></main><script>{_JS}</script></body></html>\n"
    )
    out = Path(out)
    write_text(out, page)
    return out
