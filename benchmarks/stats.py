"""`tactool stats` speed: statistics and report of 100 standard-length episodes, and how time grows with episodes.

The standard episode (DESIGN section 10) is 20 s at 30 Hz (600 frames). Converting 100 of them at full
resolution takes about an hour on 2 cores, so the datasets are built once from synthetic logs at a reduced
image scale (`--scale`, default 0.25) and cached. That does not change what is measured: stats time follows
frame counts, parquet columns and metadata, and only the few contact-onset thumbnails decode video (one
keyframe seek per view). The 100-episode dataset is converted from all logs; each smaller size is a dataset
of its own converted from the first logs, since write_stats has no episode filter.

Each size is timed in a fresh process (nothing imported or cached carries over); lerobot, torch, matplotlib's
figure and Agg modules, PyAV and tactool are imported before the clock starts. Timed: write_stats with the
defaults (report on, 8 thumbnails, png), split into its stages through its `step` callback, with the
thumbnail decode inside "report" timed on its own; peak RSS of the process (VmHWM) and write_stats' own
peak over the RSS after imports. Target (printed, not asserted): under 60 s for 100 episodes on 2 cores,
growing linearly (t(100)/t(25) <= 4.4, 10% over 4.0). `--profile` adds a cProfile run of the largest size
(not the timed one) and prints its top 15 cumulative entries.

The first run builds the cache (<tmp>/tactool-bench-stats-<scale>: 100 logs, 25- and 100-episode datasets),
about 25 min on 2 cores; later runs reuse it and take a minute or two.

usage: python benchmarks/stats.py [--sizes 25,100] [--scale 0.25] [--cache DIR] [--repeat 1] [--profile] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

TARGET_S = 60.0
LINEAR_SLACK = 1.1  # growth within 10% of proportional still counts as linear
SECONDS = 20.0

CHILD = r"""
import cProfile, io, json, pstats, sys, tempfile, time
from pathlib import Path
root, profile = Path(sys.argv[1]), sys.argv[2] == "1"
import av, matplotlib, matplotlib.figure, matplotlib.backends.backend_agg  # imports before the clock
import lerobot.datasets.lerobot_dataset
import tactool.stats.run, tactool.stats.figures, tactool.stats.report, tactool.dataset.frames
from tactool.stats.run import write_stats
def vm(key):
    with open("/proc/self/status") as f:
        return int(dict(line.split(":", 1) for line in f)[key].split()[0]) * 1024
marks = []
thumbs = [0.0]
inner = tactool.stats.run._thumbnails
def timed_thumbnails(*a, **k):
    # the only video decoding in `tactool stats`: timed apart from the HTML rendering around it
    t = time.perf_counter()
    try:
        return inner(*a, **k)
    finally:
        thumbs[0] += time.perf_counter() - t
tactool.stats.run._thumbnails = timed_thumbnails
with tempfile.TemporaryDirectory(prefix="tactool-bench-stats-out-") as d:
    prof = cProfile.Profile() if profile else None
    # VmHWM, not ru_maxrss: after exec, ru_maxrss still holds the parent's peak (here the converter's), and
    # the peaks that exiting threads saw before the reset below.
    import_peak = vm("VmHWM")  # torch and lerobot alone
    rss0 = vm("VmRSS")
    try:  # reset the high-water mark, so the peak below is write_stats' own
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        reset = True
    except OSError:
        reset = False
    t0 = time.perf_counter()
    if prof:
        prof.enable()
    summary = write_stats(root, Path(d) / "stats", step=lambda s: marks.append((s, time.perf_counter())))
    if prof:
        prof.disable()
    t1 = time.perf_counter()
stages = {s: (marks[i + 1][1] if i + 1 < len(marks) else t1) - t for i, (s, t) in enumerate(marks)}
peak = vm("VmHWM")
res = {"seconds": t1 - t0, "stages": stages, "thumbnails_s": thumbs[0], "episodes": summary["episodes"],
       "frames": summary["frames"], "peak_rss": max(peak, import_peak), "rss_after_imports": rss0,
       "stats_peak_rss": peak if reset else None}
if prof:
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(15)
    res["profile"] = buf.getvalue()
print("RESULT " + json.dumps(res))
"""


class ConvertProgress:
    """One line per converted log, with a running estimate of the time left."""

    def __init__(self, label: str, say: Callable[[str], None]) -> None:
        self.label, self.say = label, say
        self.t0 = time.perf_counter()

    def log_started(self, path: Path, index: int, total: int, frames: int) -> None:
        self.index, self.total = index, total

    def frame_done(self, done: int) -> None:
        pass

    def log_finished(self, path: Path, error: str | None) -> None:
        done = self.index + 1
        el = time.perf_counter() - self.t0
        self.say(f"  {self.label}: converted {done}/{self.total} in {el:6.0f} s, "
                 f"about {el / done * (self.total - done):.0f} s left" + (f"  REJECTED: {error}" if error else ""))


def episodes_in(ds: Path) -> int:
    try:
        return int(json.loads((ds / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError):
        return -1


def synth_cfg(n: int, scale: float) -> Any:
    from tactool.synth import SynthConfig

    return SynthConfig(format="mcap", episodes=n, seconds=SECONDS, task="mixed", scale=scale, seed=0)


def probe(cache: Path, scale: float) -> tuple[float, float]:
    """Seconds to synthesise and to convert one episode, for the build estimate."""
    from tactool.convert import ConvertOptions, convert
    from tactool.synth import write_logs

    d = cache / "probe"
    shutil.rmtree(d, ignore_errors=True)
    t0 = time.perf_counter()
    logs = write_logs(d / "logs", synth_cfg(1, scale))
    t1 = time.perf_counter()
    convert(logs, d / "ds", ConvertOptions())
    t2 = time.perf_counter()
    shutil.rmtree(d)
    return t1 - t0, t2 - t1


def build(cache: Path, sizes: list[int], scale: float, say: Callable[[str], None]) -> dict[int, Path]:
    """The logs and one dataset per size under `cache`, built only where missing or incomplete."""
    from tactool.convert import ConvertOptions, convert
    from tactool.synth import log_name, write_logs

    n = max(sizes)
    cfg = synth_cfg(n, scale)
    logs_dir = cache / "logs"
    # The episodes do not depend on the episode count, so logs cached for more episodes serve fewer.
    have = sorted(logs_dir.glob("episode_*.mcap")) if logs_dir.is_dir() else []
    need_logs = len(have) < n
    todo = [k for k in sizes if episodes_in(cache / f"ds{k}") != k]
    if not need_logs and not todo:
        say(f"cache {cache}: complete, reused")
        return {k: cache / f"ds{k}" for k in sizes}
    cache.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    t_syn, t_conv = probe(cache, scale)
    est = (n * t_syn if need_logs else 0.0) + sum(todo) * t_conv
    say(f"building cache {cache}: one {SECONDS:g} s scale-{scale:g} episode takes {t_syn:.1f} s to synthesise "
        f"and {t_conv:.1f} s to convert (as a dataset of its own); estimate {est / 60:.0f} min "
        f"({n if need_logs else 0} logs, {sum(todo)} episode conversions)")
    if need_logs:
        partial = cache / "logs.partial"  # renamed when complete, so an interrupted build is never reused
        shutil.rmtree(partial, ignore_errors=True)
        t0 = time.perf_counter()

        def said(done: int, total: int) -> None:
            el = time.perf_counter() - t0
            say(f"  synthesised {done}/{total} in {el:6.0f} s, about {el / done * (total - done):.0f} s left")

        write_logs(partial, cfg, said)
        shutil.rmtree(logs_dir, ignore_errors=True)
        partial.rename(logs_dir)
        for k in sizes:  # new logs: every dataset is rebuilt from them
            shutil.rmtree(cache / f"ds{k}", ignore_errors=True)
        todo = list(sizes)
    logs = [logs_dir / log_name(cfg, i) for i in range(n)]
    for k in sorted(todo):
        ds = cache / f"ds{k}"
        shutil.rmtree(ds, ignore_errors=True)
        res = convert(logs[:k], ds, ConvertOptions(), ConvertProgress(f"ds{k}", say))
        if res.rejected or episodes_in(ds) != k:
            raise SystemExit(f"{ds}: conversion incomplete: {res.rejected}")
    say(f"cache built in {(time.perf_counter() - started) / 60:.1f} min")
    return {k: cache / f"ds{k}" for k in sizes}


def run_child(root: Path, profile: bool) -> dict[str, Any]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    p = subprocess.run([sys.executable, "-c", CHILD, str(root), "1" if profile else "0"], capture_output=True,
                       text=True, env=env, check=False)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return dict(json.loads(line[7:]))
    raise SystemExit(f"stats run on {root} failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="25,100", help="episode counts, comma-separated (e.g. 25,50,100)")
    ap.add_argument("--scale", type=float, default=0.25, help="image scale of the synthetic logs")
    ap.add_argument("--cache", type=Path, default=None,
                    help="logs and datasets, kept between runs (default: <tmp>/tactool-bench-stats-<scale>)")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per size; the fastest is reported")
    ap.add_argument("--profile", action="store_true", help="also cProfile the largest size, top 15 cumulative")
    ap.add_argument("--json", action="store_true", help="print a JSON summary instead of the table")
    a = ap.parse_args()
    sizes = sorted({int(s) for s in a.sizes.split(",") if s.strip()})
    if not sizes or sizes[0] < 1:
        ap.error("--sizes needs positive episode counts")
    cache = a.cache or Path(tempfile.gettempdir()) / f"tactool-bench-stats-{a.scale:g}"
    if not a.json:
        print(f"datasets: {SECONDS:g} s episodes at 30 Hz, synthetic, image scale {a.scale:g} (stats time follows "
              "frames, columns and metadata; only the onset thumbnails decode video)")
    out = sys.stderr if a.json else sys.stdout  # --json keeps stdout to the JSON alone

    def say(msg: str) -> None:
        print(msg, file=out, flush=True)

    datasets = build(cache, sizes, a.scale, say)
    runs: dict[int, dict[str, Any]] = {}
    for k in sizes:
        runs[k] = min((run_child(datasets[k], False) for _ in range(max(1, a.repeat))), key=lambda r: r["seconds"])
    small, big = sizes[0], sizes[-1]
    expected = big / small
    ratio = runs[big]["seconds"] / runs[small]["seconds"]
    linear = ratio <= expected * LINEAR_SLACK
    at100 = runs.get(100)
    prof = run_child(datasets[big], True)["profile"] if a.profile else None
    kept = ("seconds", "stages", "thumbnails_s", "frames", "peak_rss", "rss_after_imports", "stats_peak_rss")
    # A fixed cost (figures, report) plus a cost per episode: the pair that the two end sizes give.
    per_ep = (runs[big]["seconds"] - runs[small]["seconds"]) / (big - small) if big > small else None
    fixed = None if per_ep is None else runs[small]["seconds"] - per_ep * small
    summary: dict[str, Any] = {
        "scale": a.scale, "cache": str(cache), "cpus": os.cpu_count(),
        "sizes": {str(k): {**{x: r[x] for x in kept}, "seconds_per_episode": r["seconds"] / k}
                  for k, r in runs.items()},
        "growth": {"from": small, "to": big, "ratio": ratio, "linear_expectation": expected, "linear": linear,
                   "fixed_s": fixed, "marginal_s_per_episode": per_ep},
        "target_s": TARGET_S, "target_met": None if at100 is None else at100["seconds"] < TARGET_S,
    }
    if prof is not None:
        summary["profile"] = prof
    if a.json:
        print(json.dumps(summary, indent=2))
        return
    print(f"write_stats, defaults (report, 8 thumbnails, png), fresh process each, {os.cpu_count()} CPUs:")
    for k, r in runs.items():
        st = "  ".join(f"{s} {v:.2f}" for s, v in r["stages"].items())
        own, base = r["stats_peak_rss"], r["rss_after_imports"]
        grew = "" if own is None else f", write_stats' own peak {(own - base) / 2**20:+.0f} MiB over that"
        print(f"  {k:4d} episodes ({r['frames']:6d} frames): {r['seconds']:7.2f} s   {r['seconds'] / k:.3f} s/episode"
              f"   peak RSS {r['peak_rss'] / 2**20:6.0f} MiB ({base / 2**20:.0f} after imports{grew})")
        print(f"       stages [s]: {st}  (thumbnail decode {r['thumbnails_s']:.2f} of report)")
    print(f"growth t({big})/t({small}): {ratio:.2f} against {expected:.1f} proportional: "
          f"{'linear' if linear else 'superlinear'}")
    if per_ep is not None and fixed is not None:
        print(f"  as fixed + per episode: {fixed:.2f} s + {per_ep * 1000:.1f} ms/episode "
              f"(a fixed cost under the ratio pulls it below proportional)")
    if at100 is not None:
        print(f"target < {TARGET_S:g} s for 100 episodes: {'met' if at100['seconds'] < TARGET_S else 'missed'} "
              f"({at100['seconds']:.1f} s)")
    if prof is not None:
        print(f"cProfile of {big} episodes (separate run):\n{prof}")


if __name__ == "__main__":
    main()
