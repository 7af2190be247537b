"""Conversion throughput: tactool vs lerobot's default writer on the standard episode, in one run.

The standard episode (DESIGN section 10): 20 s at 30 Hz, two 640x480 RGB cameras, two 400x700 (W x H)
tactile views, default AV1. Both sides write the same frames with the same codec settings:
  - tactool: `tactool.convert` on the log (reading, decoding, sync, gate, streaming encode), end to end;
  - lerobot: the same frames, already decoded in memory, through LeRobotDataset.add_frame / save_episode
    with lerobot's defaults (PNG staging, then encoding). Its reading time is not counted.
Importing lerobot and torch happens before either clock starts.
A third run times AV1 encoding alone on the same frames, the floor under both writers, so the ratio can be
read against its ceiling. Each side runs in its own process so peak RSS is its own. A 60 s episode checks
that tactool's memory does not grow with episode length.

usage: python benchmarks/convert.py [--seconds 20] [--long 60] [--format mcap] [--skip-baseline]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
mode, log, out = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
import lerobot.datasets.lerobot_dataset  # both sides import lerobot and torch before the clock starts
if mode == "tactool":
    from tactool.convert import ConvertOptions, convert
    t0 = time.perf_counter()
    res = convert([log], out, ConvertOptions())
    dt = time.perf_counter() - t0
    assert not res.rejected, res.rejected
    extra = {"gate_seconds": res.gate_seconds, "frames": res.frames}
elif mode == "encode":
    # The floor: only AV1 encoding of the same frames, all videos at once, with the same codec settings
    # and thread split as tactool (the frames are decoded into memory first, outside the clock).
    import os, threading
    from fractions import Fraction
    import av
    from lerobot.configs.video import rgb_encoder_defaults
    from tactool.ingest import build_episode, iter_frames
    from tactool.mapping import resolve
    from tactool.sources import open_log
    from tactool.core.sync import SyncSettings
    with open_log(log) as src:
        ep = build_episode(src, resolve(src.topics(), log, None).to_dict(), "bench", SyncSettings())
        frames = list(iter_frames(src, ep))
    enc = rgb_encoder_defaults()
    roles = list(frames[0])
    lp = max(1, (os.cpu_count() or 1) // len(roles))
    out.mkdir(parents=True)
    def encode(role):
        with av.open(str(out / f"{role}.mp4"), "w") as c:
            st = c.add_stream(enc.vcodec, 30, options=enc.get_codec_options(lp, as_strings=True))
            st.pix_fmt = enc.pix_fmt
            st.height, st.width = frames[0][role].shape[:2]
            st.time_base = Fraction(1, 30)
            for i, fr in enumerate(frames):
                vf = av.VideoFrame.from_ndarray(fr[role], format="rgb24")
                vf.pts = i
                for p in st.encode(vf):
                    c.mux(p)
            for p in st.encode():
                c.mux(p)
    t0 = time.perf_counter()
    ths = [threading.Thread(target=encode, args=(r,)) for r in roles]
    for th in ths:
        th.start()
    for th in ths:
        th.join()
    dt = time.perf_counter() - t0
    extra = {"frames": len(frames)}
else:
    import numpy as np
    from tactool.dataset import lerobot_compat
    from tactool.dataset.schema import (build_features, STATE, ACTION, SPACEMOUSE, CONTACT_DELTA,
                                        CONTACT_RHO, CONTACT_GATE)
    from tactool.ingest import build_episode, iter_frames
    from tactool.mapping import resolve
    from tactool.core.roles import FEATURE_KEY
    from tactool.sources import open_log
    from tactool.core.sync import SyncSettings
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    with open_log(log) as src:
        mp = resolve(src.topics(), log, None)
        ep = build_episode(src, mp.to_dict(), "bench", SyncSettings())
        frames = list(iter_frames(src, ep))
    shapes = {r: f.shape for r, f in frames[0].items()}
    feats = build_features(shapes, ep.action_names, "video")
    t0 = time.perf_counter()
    ds = LeRobotDataset.create(repo_id="local/bench", fps=30, features=feats, root=out, robot_type="franka",
                               video_backend=lerobot_compat.video_backend())
    for k, fr in enumerate(frames):
        frame = {FEATURE_KEY[r]: img for r, img in fr.items()}
        frame.update({STATE: ep.state[k], ACTION: ep.action[k], SPACEMOUSE: ep.spacemouse[k],
                      CONTACT_DELTA: np.zeros(2, np.float32), CONTACT_RHO: np.zeros(1, np.float32),
                      CONTACT_GATE: np.zeros(1, np.float32), "task": "bench"})
        ds.add_frame(frame)
    ds.save_episode()
    ds.finalize()
    dt = time.perf_counter() - t0
    extra = {"frames": len(frames)}
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print("RESULT " + json.dumps({"seconds": dt, "peak_rss": rss, **extra}))
"""


def run_child(mode: str, log: Path, out: Path) -> dict[str, float]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    p = subprocess.run([sys.executable, "-c", CHILD, mode, str(log), str(out)], capture_output=True, text=True,
                       env=env, check=False)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return dict(json.loads(line[7:]))
    raise SystemExit(f"{mode} run failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")


def synth(tmp: Path, fmt: str, seconds: float, name: str) -> Path:
    from tactool.synth import SynthConfig, write_logs

    return write_logs(tmp / name, SynthConfig(format=fmt, episodes=1, seconds=seconds, seed=7))[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--long", type=float, default=60.0, help="length of the memory-growth episode (0: skip)")
    ap.add_argument("--format", default="mcap")
    ap.add_argument("--skip-baseline", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="tactool-bench-") as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        log = synth(tmp, a.format, a.seconds, "std")
        print(f"standard episode: {a.seconds:g} s, {a.format}, synthesised in {time.perf_counter() - t0:.1f} s")
        tac = run_child("tactool", log, tmp / "ds_tactool")
        rtf = a.seconds / tac["seconds"]
        share = 100 * tac["gate_seconds"] / tac["seconds"]
        print(f"tactool convert:        {tac['seconds']:7.2f} s   real-time factor {rtf:.2f}x   "
              f"peak RSS {tac['peak_rss'] / 2**20:7.0f} MiB   gate share {share:.2f}% of it, in CPU time (target < 3%)")
        if not a.skip_baseline:
            floor = run_child("encode", log, tmp / "encode_only")
            print(f"AV1 encoding alone:     {floor['seconds']:7.2f} s   (the same frames from memory, all videos at "
                  f"once: the floor for both writers)")
            base = run_child("lerobot", log, tmp / "ds_lerobot")
            print(f"lerobot default writer: {base['seconds']:5.2f} s   (frames already decoded in memory)   "
                  f"peak RSS {base['peak_rss'] / 2**20:7.0f} MiB")
            print(f"ratio lerobot / tactool: {base['seconds'] / tac['seconds']:.2f}x  (target >= 4x; at most "
                  f"{base['seconds'] / floor['seconds']:.2f}x with encoding alone as tactool's time)")
        if a.long > 0:
            long_log = synth(tmp, a.format, a.long, "long")
            lng = run_child("tactool", long_log, tmp / "ds_long")
            grow = lng["peak_rss"] / tac["peak_rss"]
            print(f"tactool {a.long:g} s episode: {lng['seconds']:7.2f} s   peak RSS {lng['peak_rss'] / 2**20:7.0f} MiB"
                  f"   RSS ratio {a.long:g} s / {a.seconds:g} s: {grow:.2f} (target <= 1.3)")


if __name__ == "__main__":
    main()
