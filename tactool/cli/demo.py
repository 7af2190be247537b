"""`tactool demo`: the whole flow on synthetic logs, printing where everything went."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import typer

from tactool.cli.common import ConvertProgress, console, err_console, preload_lerobot, print_json, progress_bar

MARKER = ".tactool-demo"
DEMO_VAE_EPOCHS = 10  # enough for the demo's clusters, and about a minute on two cores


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
    and report, a t-SNE of tactile latents (a tactool VAE trained on the demo data) and a Rerun recording.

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
    outputs = {"logs": str(logs_dir), "dataset": str(ds_dir), "episodes": summary["episodes"],
               "frames": summary["frames"], "gate": summary.get("gate"), "convert_seconds": round(res.seconds, 2),
               "stats": str(stats_dir), "report": st["files"].get("report.html"),
               "stats_seconds": st["seconds"], "recording": str(rrd), "tsne": ts["files"]["figure"],
               "separability": {"latent": ts["latent"], "pixels": ts["pixels"]}, "tsne_seconds": ts["seconds"]}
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
                  f"{_f(ts['latent']['chance'])})")


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"
