"""The whole flow on synthetic logs (`tactool demo`): logs, a dataset, its statistics and report, a Rerun
recording, a t-SNE of tactile latents, and a tiny world action model with its evaluation and one policy
prediction. Heavy libraries are imported by the steps that need them."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from tactool.choices import LogFormat
from tactool.errors import TactoolError

if TYPE_CHECKING:
    from tactool.convert import Progress as ConvertProgress

MARKER = ".tactool-demo"
VAE_EPOCHS = 10  # enough for the demo's clusters, and about a minute on two cores
TRAIN_STEPS = 60  # a tiny world model: seconds on two cores; shows the flow, not a good policy

Step = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass(frozen=True)
class DemoOptions:
    episodes: int = 3
    seconds: float = 6.0
    scale: float = 0.5  # resolution factor of the logs
    format: LogFormat = "mcap"


class DemoProgress(Protocol):
    """What the demo reports while it runs."""

    @property
    def convert(self) -> ConvertProgress: ...

    def step(self, stage: str, done: int, total: int) -> None: ...

    def note(self, message: str) -> None: ...  # what the statistics are doing (no counts)


@dataclass
class DemoResult:
    outputs: dict[str, Any]  # where everything went, and the headline numbers
    summary: dict[str, Any]  # the dataset's (tactool.dataset.reader.summarize)


def prepare(out: Path) -> None:
    """An empty `out`, or one an earlier demo wrote (replaced); any other existing folder is refused."""
    if out.exists() and any(out.iterdir()):
        if not (out / MARKER).exists():
            raise TactoolError(f"{out} exists and is not a tactool demo folder; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("outputs of `tactool demo`; safe to delete\n")


def run_demo(out: Path, opts: DemoOptions, progress: DemoProgress) -> DemoResult:
    """Everything into `out`, a folder `prepare` has made ready (a separate step, so that a refusal comes
    before lerobot loads)."""
    from tactool.convert import ConvertOptions, convert
    from tactool.dataset.reader import summarize
    from tactool.latent.run import TsneRun, run_tsne
    from tactool.stats.run import StatsOptions, write_stats
    from tactool.synth import SynthConfig, write_logs
    from tactool.viz.content import from_dataset
    from tactool.viz.session import save as save_rrd

    logs_dir, ds_dir, stats_dir, tsne_dir = out / "logs", out / "dataset", out / "stats", out / "tsne"
    logs = write_logs(logs_dir, SynthConfig(format=opts.format, episodes=opts.episodes, seconds=opts.seconds,
                                            task="mixed", scale=opts.scale),
                      progress=lambda done, total: progress.step("synth", done, total))
    res = convert(logs, ds_dir, ConvertOptions(), progress.convert)
    if res.out is None or res.rejected:
        raise TactoolError("demo conversion failed: " + "; ".join(r["error"] for r in res.rejected))
    summary = summarize(ds_dir)
    st = write_stats(ds_dir, stats_dir, StatsOptions(), progress.note)
    rrd = save_rrd([from_dataset(ds_dir, 0)], [out / "episode_0.rrd"])[0]
    ts = run_tsne(ds_dir, tsne_dir, TsneRun(vae_epochs=VAE_EPOCHS), progress.step)
    wam = world_model(ds_dir, out, tsne_dir / "vae", progress.step)
    outputs = {"logs": str(logs_dir), "dataset": str(ds_dir), "episodes": summary["episodes"],
               "frames": summary["frames"], "gate": summary.get("gate"), "convert_seconds": round(res.seconds, 2),
               "stats": str(stats_dir), "report": st["files"].get("report.html"),
               "stats_seconds": st["seconds"], "recording": str(rrd), "tsne": ts["files"]["figure"],
               "separability": {"latent": ts["latent"], "pixels": ts["pixels"]}, "tsne_seconds": ts["seconds"],
               "world_model": wam}
    return DemoResult(outputs, summary)


def world_model(ds: Path, out: Path, vae: Path, step: Step) -> dict[str, Any]:
    """A tiny world action model on the demo data (latents from the demo's tactool VAE), its open-loop
    evaluation with and without the step cache, and one policy prediction from raw frames."""
    import numpy as np

    from tactool.dataset.frames import episode_frames
    from tactool.dataset.reader import episodes_table, read_columns
    from tactool.model.config import make_config
    from tactool.model.evaluate import EvalOptions, evaluate
    from tactool.model.policy import TactilePolicy
    from tactool.model.train import EncoderSpec, TrainOptions, train

    cfg = make_config("vt-wam-bias", "tiny", text_encoder="learned")
    res = train(ds, out / "model", cfg, EncoderSpec("tactool", str(vae)),
                TrainOptions(steps=TRAIN_STEPS, batch=8, lr=1e-3, save_every=TRAIN_STEPS),
                progress=lambda stage, done, total, _: step(f"world model ({stage})", done, total))
    ev = evaluate(out / "model", ds, None, EvalOptions(every=6, latency_samples=3),
                  progress=lambda done, total: step("world model (eval)", done, total))
    ep = episodes_table(ds)[0]
    t = int(ep["length"]) // 2
    keys = ["observation.images.third_person", "observation.images.wrist", "observation.tactile.left",
            "observation.tactile.right"]
    policy = TactilePolicy.from_run(out / "model", device="cpu")
    frames = {k: episode_frames(ds, k, ep, t - 1) for k in keys}
    state = read_columns(ds, ["observation.state"], [0])["observation.state"]
    for i in (t - 1, t):  # the previous frame first, so the online gate has its predecessor
        pred = policy.predict({**{k: next(f) for k, f in frames.items()}, "observation.state": state[i],
                               "task": str(ep["tasks"][0])})
    for f in frames.values():
        f.close()
    return {"run": str(out / "model"), "config": cfg.name, "steps": res.steps, "final_loss": res.losses.get("total"),
            "eval": {m: {k: r[k] for k in ("action_mse", "action_mse_step1", "latency_ms", "block_runs_per_chunk")}
                     for m, r in ev["results"].items()},
            "policy": {"frame": t, "chunk": "x".join(map(str, pred.action.shape)), "gate": pred.gate,
                       "first_action": np.round(pred.action[0], 4).tolist(),
                       "decoded_future_tactile": pred.future_tactile_rgb is not None}}
