"""`tactool infer` and `tactool eval`: open-loop predictions and errors of a trained run on a dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from tactool.cli.common import console, print_json, progress_bar

CACHE_HELP = ("Diffusion-step cache: none | paper (full forward at calls 1 and 3, the blocks' residual reused) | "
              "adaptive[:THRESHOLD] (full when the modulated input has changed enough, TeaCache-like; 0.3) | "
              "fixed:1/6/7 (full at those calls) | taylor:1/6/7 (the same, residual extrapolated to first order).")


def _sample_options(steps: int, sampler: str, seed: int) -> Any:
    from tactool.model.sample import SampleOptions

    try:
        return SampleOptions(steps=steps, sampler=sampler, seed=seed)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err


def infer(
    run: Path = typer.Argument(..., help="A run folder of `tactool train`."),
    dataset: Path = typer.Argument(..., help="A dataset with the schema the run was trained on."),
    episode: int = typer.Option(..., "--episode", "-e", min=0),
    out: Path = typer.Option(Path("infer"), "--out", "-o", help="Folder for predictions.parquet."),
    every: int = typer.Option(1, "--every", min=1, help="Predict at every N-th frame."),
    cache: str = typer.Option("none", "--cache", help=CACHE_HELP),
    steps: int = typer.Option(10, "--steps", min=1, help="Sampler steps."),
    sampler: str = typer.Option("euler", "--sampler", help="euler | heun"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("auto", "--device"),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Open-loop predictions of a run over one episode: the action chunk and the future latents at every
    frame, against what was recorded; saved as OUT/predictions.parquet.

    Examples:

      tactool infer runs/peel datasets/peel --episode 3 --out infer/

      tactool view datasets/peel --episode 3 --predictions infer/
    """
    from tactool.model.infer import infer_episode

    opts = _sample_options(steps, sampler, seed)
    with progress_bar(quiet or as_json) as bar:
        task = bar.add_task(f"infer episode {episode}", total=None)
        res = infer_episode(run, dataset, episode, out, every=every, cache=cache, opts=opts, device=device,
                            progress=lambda d, t: bar.update(task, completed=d, total=t))
    if as_json:
        print_json(res)
    else:
        s = res["summary"]
        console.print(f"episode {episode}: {res['frames']} chunks, action MSE {s['action_mse']:.3g} "
                      f"(step 1: {s['action_mse_step1']:.3g}) -> {res['out']}")


def evaluate(
    run: Path = typer.Argument(..., help="A run folder of `tactool train`."),
    dataset: Path = typer.Argument(..., help="A dataset with the schema the run was trained on."),
    episodes: str | None = typer.Option(None, "--episodes", help="Comma-separated episode indices (default: "
                                        "the dataset's validation split, else all)."),
    every: int = typer.Option(5, "--every", min=1, help="Evaluate at every N-th frame."),
    caches: str = typer.Option("none,paper", "--caches", help="Cache modes to compare, comma-separated: none, "
                               "paper, adaptive[:THRESHOLD], fixed:1/6/7, taylor:1/6/7 (see `tactool infer --help`)."),
    steps: int = typer.Option(10, "--steps", min=1),
    sampler: str = typer.Option("euler", "--sampler", help="euler | heun"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("auto", "--device"),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Open-loop evaluation: action MSE (overall, per dimension, at chunk step 1 and over the chunk),
    future-latent error and latency per chunk, with and without the diffusion-step cache.

    Examples:

      tactool eval runs/peel datasets/peel --json

      tactool eval runs/peel datasets/peel --episodes 0,3,7 --every 1 --sampler heun

      tactool eval runs/peel datasets/peel --caches none,paper,taylor:1/6/7,adaptive:0.2
    """
    from tactool.model.evaluate import EvalOptions
    from tactool.model.evaluate import evaluate as run_eval

    try:
        eps = [int(e) for e in episodes.split(",")] if episodes else None
        opts = EvalOptions(every=every, caches=tuple(c.strip() for c in caches.split(",") if c.strip()),
                           sample=_sample_options(steps, sampler, seed), device=device)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
    with progress_bar(quiet or as_json) as bar:
        task = bar.add_task("evaluate", total=None)
        res = run_eval(run, dataset, eps, opts, progress=lambda d, t: bar.update(task, completed=d, total=t))
    if as_json:
        print_json(res)
        return
    console.print(f"{res['samples']} chunks of episodes {res['episodes']} ({res['episode_source']}), "
                  f"{res['sampler']} {res['steps']} steps")
    for mode, r in res["results"].items():
        lat = r["future_latent_mse"]
        console.print(f"  cache {mode:5s}: action MSE {r['action_mse']:.4g} (step 1 {r['action_mse_step1']:.4g}), "
                      f"future latents " + ", ".join(f"{k} {v:.3g}" for k, v in lat.items())
                      + f", {r['latency_ms']:.1f} ms/chunk, {r['block_runs_per_chunk']} of "
                      f"{r['denoiser_calls_per_chunk']} calls ran the blocks")
