"""`convert --workers`: wall time of the same standard episodes with 1 and with 2 (or more) workers, in one run.

The standard episode (DESIGN section 10): 20 s at 30 Hz, two 640x480 RGB cameras, two 400x700 (W x H)
tactile views, default AV1. A raw 20 s log is ~2 GB, so by default 2 distinct logs are synthesised and the
8 episodes cycle through them (--distinct 8 for all different, ~16 GB of disk); a log converted twice is
converted twice (without --resume nothing is reused), and the page cache serves the rereads.

Each conversion runs in a fresh process that imports lerobot before its clock starts; the workers' own
start-up (a spawned interpreter importing lerobot each) is inside the time, as a user pays it. The datasets
of every run are checked to be the same (data and videos byte for byte), then the speedup is printed.

usage: python benchmarks/parallel.py [--episodes 8] [--seconds 20] [--scale 1] [--workers 1,2] [--distinct 2]
       python benchmarks/parallel.py --episodes 2 --seconds 5      # a quick check that it works
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
from pathlib import Path

def main():
    workers, out, logs = int(sys.argv[1]), Path(sys.argv[2]), [Path(p) for p in sys.argv[3:]]
    import lerobot.datasets.lerobot_dataset  # before the clock, as in benchmarks/convert.py
    from tactool.convert import ConvertOptions, convert
    t0 = time.perf_counter()
    res = convert(logs, out, ConvertOptions(workers=workers))
    dt = time.perf_counter() - t0
    assert not res.rejected, res.rejected
    print("RESULT " + json.dumps({"seconds": dt, "frames": res.frames, "merge_seconds": res.merge_seconds,
                                  "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))

if __name__ == "__main__":  # the spawned workers import this file again
    main()
"""


def run_child(script: Path, workers: int, out: Path, logs: list[Path]) -> dict[str, float]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    p = subprocess.run([sys.executable, str(script), str(workers), str(out), *map(str, logs)], capture_output=True,
                       text=True, env=env, check=False)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return dict(json.loads(line[7:]))
    raise SystemExit(f"--workers {workers} run failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")


def fingerprint(root: Path) -> dict[str, str]:
    """sha256 of the data and video files (the meta files hold times)."""
    return {str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(root.rglob("*")) if f.is_file() and f.parts[len(root.parts)] in ("data", "videos")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts; the first is the baseline")
    ap.add_argument("--distinct", type=int, default=2, help="distinct logs synthesised (the episodes cycle them)")
    ap.add_argument("--format", default="mcap")
    a = ap.parse_args()
    counts = [int(x) for x in a.workers.split(",")]
    from tactool.synth import SynthConfig, write_logs

    tmp = Path(tempfile.mkdtemp(prefix="tactool-bench-parallel-"))
    try:
        t0 = time.perf_counter()
        distinct = write_logs(tmp / "logs", SynthConfig(format=a.format, episodes=min(a.distinct, a.episodes),
                                                        seconds=a.seconds, scale=a.scale, task="mixed", seed=7))
        logs = [distinct[i % len(distinct)] for i in range(a.episodes)]
        print(f"{a.episodes} episodes of {a.seconds:g} s at scale {a.scale:g} ({len(distinct)} distinct {a.format} "
              f"logs, synthesised in {time.perf_counter() - t0:.1f} s), {os.cpu_count()} cores")
        script = tmp / "child.py"
        script.write_text(CHILD)
        results, prints = {}, {}
        for n in counts:
            out = tmp / f"ds-{n}"
            results[n] = run_child(script, n, out, logs)
            prints[n] = fingerprint(out)
            r = results[n]
            print(f"--workers {n}:  {r['seconds']:7.1f} s   {r['frames'] / r['seconds']:6.1f} frames/s   merge "
                  f"{r['merge_seconds']:.1f} s   parent peak RSS {r['peak_rss'] / 2**20:.0f} MiB")
        base = counts[0]
        for n in counts[1:]:
            same = "same data and videos" if prints[n] == prints[base] else "DIFFERENT DATASETS"
            print(f"speedup --workers {n} / --workers {base}: {results[base]['seconds'] / results[n]['seconds']:.2f}x"
                  f"  ({same})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
