"""`tactool demo`: the whole flow on synthetic logs, printing where everything went."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import typer

from tactool.cli.common import ConvertProgress, console, err_console, preload_lerobot, print_json, progress_bar

MARKER = ".tactool-demo"
DEMO_VAE_EPOCHS = 10  # enough for the demo's clusters, and about a minute on two cores
DEMO_TRAIN_STEPS = 60  # a tiny world model: seconds on two cores; shows the flow, not a good policy


def demo(
    out: Path = typer.Option(Path("tactool-demo"), "--out", "-o", help="Folder for the demo's outputs."),
    episodes: int = typer.Option(3, "--episodes", "-n", min=1),
    seconds: float = typer.Option(6.0, "--seconds", "-s", min=1.0),
    scale: float = typer.Option(0.5, "--scale", min=0.05, max=1.0, help="Resolution factor of the logs."),
    fmt: str = typer.Option("mcap", "--format", "-f", help="Container format of the synthetic logs."),
    as_json: bool = typer.Option(False, "--json", help="Print the outputs as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Synthesise a few short teleop episodes, convert them, inspect the dataset, write its statistics
    and report, a t-SNE of tactile latents (a tactool VAE trained on the demo data) and a Rerun recording;
    then train a tiny world action model, evaluate it open loop and make one policy prediction.

    Re-running replaces an earlier demo in the same folder; any other existing folder is left alone.

    Example:

      tactool demo --out /tmp/demo --episodes 2 --seconds 4
    """
    from tactool.convert import ConvertOptions, convert
    from tactool.dataset.reader import summarize
    from tactool.errors import TactoolError
    from tactool.stats.run import StatsOptions, write_stats
    from tactool.synth import SynthConfig, write_logs

    if out.exists() and any(out.iterdir()):
        if not (out / MARKER).exists():
            raise TactoolError(f"{out} exists and is not a tactool demo folder; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("outputs of `tactool demo`; safe to delete\n")
    logs_dir, ds_dir, stats_dir = out / "logs", out / "dataset", out / "stats"
    preload_lerobot(quiet or as_json)
    with progress_bar(quiet or as_json) as bar:
        t = bar.add_task("synth", total=episodes)
        logs = write_logs(logs_dir, SynthConfig(format=fmt, episodes=episodes, seconds=seconds, task="mixed",
                                                scale=scale),
                          progress=lambda done, total: bar.update(t, completed=done))
        res = convert(logs, ds_dir, ConvertOptions(), ConvertProgress(bar))
    if res.out is None or res.rejected:
        raise TactoolError("demo conversion failed: " + "; ".join(r["error"] for r in res.rejected))
    summary = summarize(ds_dir)
    if quiet or as_json:
        st = write_stats(ds_dir, stats_dir, StatsOptions())
    else:
        with err_console.status("stats and report") as status:
            st = write_stats(ds_dir, stats_dir, StatsOptions(), lambda m: status.update(m))
    from tactool.viz.content import from_dataset
    from tactool.viz.session import save as save_rrd

    rrd = save_rrd([from_dataset(ds_dir, 0)], [out / "episode_0.rrd"])[0]
    from tactool.latent.run import TsneRun, run_tsne

    tsne_dir = out / "tsne"
    with progress_bar(quiet or as_json) as bar:
        tasks: dict[str, Any] = {}

        def step(stage: str, done: int, total: int) -> None:
            tasks.setdefault(stage, bar.add_task(stage, total=total))
            bar.update(tasks[stage], completed=done, total=total)

        ts = run_tsne(ds_dir, tsne_dir, TsneRun(vae_epochs=DEMO_VAE_EPOCHS), step)
        wam = _world_model(ds_dir, out, tsne_dir / "vae", step)
    outputs = {"logs": str(logs_dir), "dataset": str(ds_dir), "episodes": summary["episodes"],
               "frames": summary["frames"], "gate": summary.get("gate"), "convert_seconds": round(res.seconds, 2),
               "stats": str(stats_dir), "report": st["files"].get("report.html"),
               "stats_seconds": st["seconds"], "recording": str(rrd), "tsne": ts["files"]["figure"],
               "separability": {"latent": ts["latent"], "pixels": ts["pixels"]}, "tsne_seconds": ts["seconds"],
               "world_model": wam}
    if as_json:
        print_json(outputs)
        return
    from tactool.cli.inspect import _show_dataset

    _show_dataset(summary)
    console.print(f"\nlogs:    {logs_dir}\ndataset: {ds_dir}  (load it with lerobot's LeRobotDataset, root={ds_dir})"
                  f"\nstats:   {stats_dir}\nreport:  {outputs['report']}  (open it in a browser)"
                  f"\nrerun:   {rrd}  (open it with `rerun {rrd}`, or `tactool view {ds_dir} --episode 1`)"
                  f"\nt-SNE:   {ts['files']['figure']}  (phase k-NN accuracy: tactool VAE "
                  f"{_f(ts['latent']['knn_accuracy'])}, pixels {_f(ts['pixels']['knn_accuracy'])}, chance "
                  f"{_f(ts['latent']['chance'])})"
                  f"\nmodel:   {_model_line(wam)}")


def _model_line(wam: dict[str, Any]) -> str:
    none, paper = wam["eval"]["none"], wam["eval"]["paper"]
    return (f"{wam['run']}  ({wam['config']}, {wam['steps']} steps; open-loop action MSE {none['action_mse']:.3g}, "
            f"{paper['action_mse']:.3g} with the step cache at {paper['latency_ms']:.0f} instead of "
            f"{none['latency_ms']:.0f} ms per chunk; policy: a {wam['policy']['chunk']} chunk at "
            f"g = {wam['policy']['gate']:.2f})")

def _world_model(ds: Path, out: Path, vae: Path, step: Any) -> dict[str, Any]:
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
                TrainOptions(steps=DEMO_TRAIN_STEPS, batch=8, lr=1e-3, save_every=DEMO_TRAIN_STEPS),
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


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"
