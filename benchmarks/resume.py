"""What crash safety costs, measured in one run on the same logs:

  - the merge of the finished episodes into the dataset, as a share of a whole conversion;
  - a run killed (SIGKILL) at half its duration and then resumed: the resume's time against an uninterrupted
    run's (ideally about half: finished episodes are not converted again);
  - `--append` of one more log to the finished dataset against converting that log alone.

usage: python benchmarks/resume.py [--episodes 6] [--seconds 10] [--scale 0.5]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--scale", type=float, default=0.5)
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import lerobot.datasets.lerobot_dataset  # noqa: F401  (imports before any clock starts)

    from tactool.convert import ConvertOptions, convert
    from tactool.synth import SynthConfig, write_logs

    tmp = Path(tempfile.mkdtemp(prefix="tactool-bench-resume-"))
    try:
        cfg = SynthConfig(format="mcap", episodes=args.episodes + 1, seconds=args.seconds, task="mixed",
                          scale=args.scale, seed=1)
        logs = write_logs(tmp / "logs", cfg)
        main_logs, extra = logs[:-1], logs[-1:]

        t0 = time.perf_counter()
        whole = convert(main_logs, tmp / "whole", ConvertOptions())
        t_whole = time.perf_counter() - t0

        # killed at half time (the child pays its own imports, so give it those on top), then resumed
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import lerobot.datasets.lerobot_dataset"], check=True)
        t_import = time.perf_counter() - t0
        cmd = [sys.executable, "-m", "tactool", "convert", *map(str, main_logs), "--out", str(tmp / "killed"), "-q"]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            proc.wait(t_import + t_whole / 2)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        t0 = time.perf_counter()
        resumed = convert(main_logs, tmp / "killed", ConvertOptions(resume=True))
        t_resume = time.perf_counter() - t0

        t0 = time.perf_counter()
        convert(extra, tmp / "alone", ConvertOptions())
        t_alone = time.perf_counter() - t0
        t0 = time.perf_counter()
        convert(extra, tmp / "whole", ConvertOptions(append=True))
        t_append = time.perf_counter() - t0

        print(f"{args.episodes} episodes of {args.seconds:g} s at scale {args.scale:g} "
              f"({whole.frames} frames), {os.cpu_count()} cores")
        print(f"uninterrupted conversion      {t_whole:7.1f} s   merge {whole.merge_seconds:.1f} s "
              f"= {whole.merge_seconds / t_whole:.1%} of it")
        print(f"resume after a kill at 1/2    {t_resume:7.1f} s   = {t_resume / t_whole:.2f}x the uninterrupted run "
              f"({resumed.resumed} of {len(resumed.episodes)} episodes reused)")
        print(f"--append of one log           {t_append:7.1f} s   vs {t_alone:.1f} s converting it alone "
              f"= {t_append / t_alone:.2f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
