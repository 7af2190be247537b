"""Saving one standard episode to .rrd: tactool's viewer vs the lerobot-dataset-viz way, in one run.

The standard episode (DESIGN section 10): 20 s at 30 Hz, two 640x480 RGB cameras, two 400x700 (W x H)
tactile views, default AV1, converted once by `tactool.convert` and cached. Both sides start from that dataset
on disk and end with a complete .rrd:
  - tactool: `tactool.viz.content.from_dataset` then `tactool.viz.session.save`. The AV1 videos are remuxed per
    episode (no decoding) and referenced as AssetVideo; only the two tactile views are decoded, for their
    difference images (JPEG); every entity goes in with one send_columns call.
  - baseline: what `lerobot-dataset-viz --save 1` does (lerobot/scripts/lerobot_dataset_viz.py): a
    LeRobotDataset of the episode through a torch DataLoader (batch 32), every frame of every camera key
    decoded, then per frame rr.set_time, rr.log(key, rr.Image(to_hwc_uint8_numpy(...))) for each camera key
    (the tactile views too: they are video features), rr.log of action and state as rr.Scalars vectors, and
    rr.save at the end of the buffered recording. lerobot pins rerun-sdk < 0.34; this runs it on the project's
    rerun (0.41), where the script's calls still exist. Adapted: the application id has no "/" (0.41 migrates
    such ids with a warning), and rr.disconnect() after rr.save, so the file (footer included) is complete
    before the clock stops; the script leaves that to process exit. No viewer is spawned, as with --save 1.
    DataLoader workers: 0 by default (visualize_dataset's default, and peak RSS is then the whole side's); the
    CLI's default is 4 (`--num-workers 4`; peak RSS then counts only the main process).
Each side runs in a fresh process; rerun, PyAV, OpenCV, pyarrow and the side's own modules (torch and lerobot
for the baseline) are imported before the clock starts. Measured: wall seconds from the dataset root to the
closed .rrd, the file's size, peak RSS (VmHWM). Printed, not asserted: the speed ratio baseline / tactool
(target >= 10x) and the size ratio (target: tactool's file smaller). Checked: both files exist and are not
empty, and tactool's holds a blueprint. The timed tactool run also reports its stages' seconds. `--profile` adds
a cProfile run of the tactool side (not the timed one): top 15 cumulative, and top 15 by own time, since the
tactile views decode in worker threads (seen by cProfile from Python 3.12) and their waits lead the cumulative
list.

The first run builds the cache (<tmp>/tactool-bench-view-<seconds>s-<scale>), about a minute at full scale on 2 cores.

usage: python benchmarks/view.py [--seconds 20] [--scale 1] [--cache DIR] [--num-workers 0] [--repeat 1]
                                 [--skip-baseline] [--profile] [--json]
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

SPEED_TARGET = 10.0

CHILD = r"""
import cProfile, io, json, pstats, sys, time
from collections.abc import Callable
from pathlib import Path
mode, root, out, episode, workers, profile = (sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4]),
                                              int(sys.argv[5]), sys.argv[6] == "1")
import av, cv2, numpy as np, pyarrow.dataset, pyarrow.parquet, rerun as rr, rerun.blueprint  # before the clock
def vm(key):
    with open("/proc/self/status") as f:
        return int(dict(line.split(":", 1) for line in f)[key].split()[0]) * 1024
stages = {}
def timed(mod, name, stage):
    # the stage's seconds summed over calls; calls from worker threads overlap, so stages may sum past the wall
    inner = getattr(mod, name)
    def wrapper(*a, **k):
        t = time.perf_counter()
        try:
            return inner(*a, **k)
        finally:
            stages[stage] = stages.get(stage, 0.0) + time.perf_counter() - t
    setattr(mod, name, wrapper)
if mode == "tactool":
    import tactool.dataset.frames, tactool.dataset.phasefile, tactool.dataset.reader, tactool.stats.datasetstats
    import tactool.viz.content as content, tactool.viz.session as session
    timed(content, "episode_mp4", "remux videos")
    timed(content, "diff_images", "tactile decode + diff JPEGs (per thread)")
    timed(session, "log_episode", "log columns")
    def work():
        view = content.from_dataset(root, episode)
        session.save([view], [out])
        return view.length
else:
    import torch, torch.utils.data
    from lerobot.scripts.lerobot_dataset_viz import to_hwc_uint8_numpy, build_blueprint_from_dataset
    from lerobot.utils.constants import ACTION, DONE, OBS_STATE, REWARD, SUCCESS
    from tactool.dataset.lerobot_compat import open_dataset, video_backend
    video_backend()  # its torchcodec probe (an import attempt) before the clock
    def work():
        dataset = open_dataset(root, episodes=[episode])
        loader = torch.utils.data.DataLoader(dataset, num_workers=workers, batch_size=32)
        blueprint = build_blueprint_from_dataset(dataset)
        rr.init(f"{dataset.repo_id}/episode_{episode}".replace("/", "_"), spawn=False, default_blueprint=blueprint)
        keys = dataset.meta.camera_keys  # the standard dataset has no depth keys
        first, n = None, 0
        for batch in loader:
            if first is None:
                first = batch["index"][0].item()
            for i in range(len(batch["index"])):
                rr.set_time("frame_index", sequence=batch["index"][i].item() - first)
                rr.set_time("timestamp", timestamp=batch["timestamp"][i].item())
                for key in keys:
                    rr.log(key, entity=rr.Image(to_hwc_uint8_numpy(batch[key][i])))
                if ACTION in batch:
                    rr.log(ACTION, rr.Scalars(batch[ACTION][i].numpy()))
                if OBS_STATE in batch:
                    rr.log("state", rr.Scalars(batch[OBS_STATE][i].numpy()))
                for key in (DONE, REWARD, SUCCESS):
                    if key in batch:
                        rr.log(key, rr.Scalars(batch[key][i].item()))
                n += 1
        rr.save(out)
        rr.disconnect()
        return n
rss0 = vm("VmRSS")
before = {m.split(".")[0] for m in sys.modules}
prof = cProfile.Profile() if profile else None
t0 = time.perf_counter()
if prof:
    prof.enable()
frames = work()
if prof:
    prof.disable()
dt = time.perf_counter() - t0
late = sorted({m.split(".")[0] for m in sys.modules} - before)  # packages first imported inside the clock
res = {"seconds": dt, "frames": frames, "peak_rss": vm("VmHWM"), "rss_after_imports": rss0, "stages": stages,
       "imported_in_clock": late}
if prof:
    buf = io.StringIO()
    for key in ("cumulative", "tottime"):
        pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(15)
    res["profile"] = buf.getvalue()
print("RESULT " + json.dumps(res))
"""


def run_child(mode: str, root: Path, out: Path, episode: int, workers: int, profile: bool) -> dict[str, Any]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    args = [mode, str(root), str(out), str(episode), str(workers), "1" if profile else "0"]
    p = subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True, text=True, env=env, check=False)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return dict(json.loads(line[7:]))
    raise SystemExit(f"{mode} run failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")


def episodes_in(ds: Path) -> int:
    try:
        return int(json.loads((ds / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError):
        return -1


def build(cache: Path, seconds: float, scale: float, say: Callable[[str], None]) -> Path:
    """The converted standard episode under `cache`, built only when missing or incomplete."""
    ds = cache / "ds"
    if episodes_in(ds) == 1:
        say(f"cache {cache}: complete, reused")
        return ds
    from tactool.convert import ConvertOptions, convert
    from tactool.synth import SynthConfig, write_logs

    partial = cache / "partial"  # renamed into place when complete, so an interrupted build is never reused
    shutil.rmtree(partial, ignore_errors=True)
    shutil.rmtree(ds, ignore_errors=True)
    t0 = time.perf_counter()
    cfg = SynthConfig(format="mcap", episodes=1, seconds=seconds, task="peel-cucumber", scale=scale, seed=0)
    logs = write_logs(partial / "logs", cfg)
    res = convert(logs, partial / "ds", ConvertOptions())
    if res.rejected or episodes_in(partial / "ds") != 1:
        raise SystemExit(f"{partial / 'ds'}: conversion incomplete: {res.rejected}")
    (partial / "ds").rename(ds)
    shutil.rmtree(partial)
    say(f"cache {cache}: built in {time.perf_counter() - t0:.0f} s")
    return ds


def blueprint_count(path: Path) -> int:
    from rerun.chunk import RrdReader

    return len(RrdReader(path).blueprints())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="episode length")
    ap.add_argument("--scale", type=float, default=1.0, help="image scale of the synthetic log")
    ap.add_argument("--cache", type=Path, default=None,
                    help="the converted dataset, kept between runs (default: <tmp>/tactool-bench-view-<s>s-<scale>)")
    ap.add_argument("--num-workers", type=int, default=0, help="baseline DataLoader workers (the script's CLI: 4)")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per side; the fastest is reported")
    ap.add_argument("--skip-baseline", action="store_true")
    ap.add_argument("--profile", action="store_true", help="also cProfile the tactool side, top 15 cumulative")
    ap.add_argument("--json", action="store_true", help="print a JSON summary instead of the table")
    a = ap.parse_args()
    cache = a.cache or Path(tempfile.gettempdir()) / f"tactool-bench-view-{a.seconds:g}s-{a.scale:g}"
    out = sys.stderr if a.json else sys.stdout  # --json keeps stdout to the JSON alone

    def say(msg: str) -> None:
        print(msg, file=out, flush=True)

    ds = build(cache, a.seconds, a.scale, say)
    sides = ["tactool"] + ([] if a.skip_baseline else ["baseline"])
    runs: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="tactool-bench-view-") as d:
        for side in sides:
            rrd = Path(d) / f"{side}.rrd"
            tries = []
            for _ in range(max(1, a.repeat)):
                r = run_child(side, ds, rrd, 0, a.num_workers, False)
                r["rrd_bytes"] = rrd.stat().st_size if rrd.is_file() else 0
                if not r["rrd_bytes"]:
                    raise SystemExit(f"{side}: no .rrd written (or an empty one) at {rrd}")
                r["blueprints"] = blueprint_count(rrd)
                rrd.unlink()  # the baseline's file is hundreds of MiB: not kept beside the next run's
                tries.append(r)
            runs[side] = min(tries, key=lambda r: r["seconds"])
            runs[side]["all_seconds"] = [r["seconds"] for r in tries]
        if runs["tactool"]["blueprints"] < 1:
            raise SystemExit("tactool's .rrd holds no blueprint")
        prof = run_child("tactool", ds, Path(d) / "profile.rrd", 0, 0, True)["profile"] if a.profile else None
    tac, base = runs["tactool"], runs.get("baseline")
    speed = None if base is None else base["seconds"] / tac["seconds"]
    size = None if base is None else base["rrd_bytes"] / tac["rrd_bytes"]
    summary: dict[str, Any] = {"seconds": a.seconds, "scale": a.scale, "cache": str(cache), "cpus": os.cpu_count(),
                               "baseline_num_workers": a.num_workers, "sides": runs, "speed_ratio": speed,
                               "speed_target": SPEED_TARGET, "speed_target_met": None if speed is None
                               else speed >= SPEED_TARGET, "size_ratio": size,
                               "size_target_met": None if size is None else size > 1.0}
    if prof is not None:
        summary["profile"] = prof
    if a.json:
        print(json.dumps(summary, indent=2))
        return
    say(f"episode 0 to .rrd: {a.seconds:g} s at 30 Hz, image scale {a.scale:g}, fresh process each, "
        f"{os.cpu_count()} CPUs")
    labels = {"tactool": "tactool from_dataset + save", "baseline": f"lerobot-dataset-viz way ({a.num_workers} w)"}
    for side, r in runs.items():
        say(f"  {labels[side]:32s} {r['seconds']:8.2f} s   .rrd {r['rrd_bytes'] / 2**20:8.1f} MiB   "
            f"peak RSS {r['peak_rss'] / 2**20:6.0f} MiB ({r['rss_after_imports'] / 2**20:.0f} after imports)   "
            f"{r['frames']} frames   blueprints {r['blueprints']}")
        if len(r["all_seconds"]) > 1:
            say(f"    all runs [s]: {' '.join(f'{t:.2f}' for t in r['all_seconds'])} (the fastest above)")
    st = "  ".join(f"{k} {v:.2f}" for k, v in tac["stages"].items())
    say(f"  tactool stages [s]: {st}")
    for side, r in runs.items():
        if r["imported_in_clock"]:
            say(f"  {side}: packages first imported inside the clock: {', '.join(r['imported_in_clock'])}")
    if speed is not None and size is not None:
        say(f"speed ratio baseline / tactool: {speed:.1f}x (target >= {SPEED_TARGET:g}x: "
            f"{'met' if speed >= SPEED_TARGET else 'missed'})")
        say(f"size ratio baseline / tactool: {size:.1f}x (target > 1, tactool's file smaller: "
            f"{'met' if size > 1 else 'missed'})")
    if prof is not None:
        say(f"cProfile of the tactool side (separate run), cumulative then own time:\n{prof}")


if __name__ == "__main__":
    main()
