"""`tactool demo`: the whole flow on synthetic logs (tactool.demo), printing where everything went."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape

from tactool.choices import LogFormat
from tactool.cli.common import (
    ConvertProgress,
    JsonOpt,
    QuietOpt,
    StageBars,
    console,
    preload_lerobot,
    print_json,
    progress_bar,
)

if TYPE_CHECKING:
    from rich.progress import Progress


def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the demo's outputs.")] = Path("tactool-demo"),
    episodes: Annotated[int, typer.Option("--num-episodes", "-n", min=1)] = 3,
    seconds: Annotated[float, typer.Option("--seconds", "-s", min=1.0)] = 6.0,
    scale: Annotated[float, typer.Option("--scale", min=0.05, max=1.0, help="Resolution factor of the logs.")] = 0.5,
    fmt: Annotated[LogFormat, typer.Option("--format", "-f", help="Container format of the synthetic logs.")] = "mcap",
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Synthesise a few short teleop episodes, convert them, inspect the dataset, write its statistics
    and report, a t-SNE of tactile latents (a tactool VAE trained on the demo data) and a Rerun recording;
    then train a tiny world action model, evaluate it open loop and make one policy prediction.

    Re-running replaces an earlier demo in the same folder; any other existing folder is left alone.

    Example:

      tactool demo --out /tmp/demo --num-episodes 2 --seconds 4
    """
    from tactool.demo import DemoOptions, prepare, run_demo

    prepare(out)
    preload_lerobot(quiet or as_json)
    with progress_bar(quiet or as_json) as bar:
        res = run_demo(out, DemoOptions(episodes=episodes, seconds=seconds, scale=scale, format=fmt), _Bars(bar))
    outputs = res.outputs
    if as_json:
        print_json(outputs)
        return
    from tactool.cli.inspect import show_dataset

    ts, wam, rrd, ds_dir = outputs["separability"], outputs["world_model"], outputs["recording"], outputs["dataset"]
    show_dataset(res.summary)
    console.print(f"\nlogs:    {outputs['logs']}\ndataset: {ds_dir}  (load it with lerobot's LeRobotDataset, "
                  f"root={ds_dir})\nstats:   {outputs['stats']}\nreport:  {outputs['report']}  (open it in a browser)"
                  f"\nrerun:   {rrd}  (open it with `rerun {rrd}`, or `tactool view {ds_dir} --episode 1`)"
                  f"\nt-SNE:   {outputs['tsne']}  (phase k-NN accuracy: tactool VAE "
                  f"{_f(ts['latent']['knn_accuracy'])}, pixels {_f(ts['pixels']['knn_accuracy'])}, chance "
                  f"{_f(ts['latent']['chance'])})"
                  f"\nmodel:   {_model_line(wam)}")


class _Bars:
    """The demo's progress (tactool.demo.DemoProgress) on one rich progress display."""

    def __init__(self, bar: Progress) -> None:
        self.bar = bar
        self.convert = ConvertProgress(bar)
        self.stages = StageBars(bar)
        self.stats: Any = None

    def step(self, stage: str, done: int, total: int) -> None:
        if self.stats is not None:  # the statistics have no count: they are done when the next stage starts
            self.bar.update(self.stats, description="stats and report", total=1, completed=1)
            self.stats = None
        self.stages(stage, done, total)

    def note(self, message: str) -> None:
        if self.stats is None:
            self.stats = self.bar.add_task("stats and report", total=None)
        self.bar.update(self.stats, description=f"stats and report: {escape(message)}")


def _model_line(wam: dict[str, Any]) -> str:
    none, paper = wam["eval"]["none"], wam["eval"]["paper"]
    return (f"{wam['run']}  ({wam['config']}, {wam['steps']} steps; open-loop action MSE {none['action_mse']:.3g}, "
            f"{paper['action_mse']:.3g} with the step cache at {paper['latency_ms']:.0f} instead of "
            f"{none['latency_ms']:.0f} ms per chunk; policy: a {wam['policy']['chunk']} chunk at "
            f"g = {wam['policy']['gate']:.2f})")


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"
