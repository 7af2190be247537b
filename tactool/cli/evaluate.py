"""`tactool infer`, `tactool eval` and `tactool calibrate-cache`: open-loop predictions and errors of a trained run
on a dataset, and the cache schedule they allow."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from tactool.cli.common import JsonOpt, QuietOpt, console, index_list, print_json, progress_bar, usage_error

CACHE_HELP = ("Diffusion-step cache: none | paper (full forward at calls 1 and 3, the blocks' residual reused) | "
              "adaptive[:THRESHOLD] (full when the modulated input has changed enough, TeaCache-like; 0.3) | "
              "fixed:1/6/7 (full at those calls) | taylor:1/6/7 (the same, residual extrapolated to first order).")


def _sample_options(steps: int, sampler: str, seed: int) -> Any:
    from tactool.model.sample import SampleOptions

    try:
        return SampleOptions(steps=steps, sampler=sampler, seed=seed)
    except ValueError as err:
        raise usage_error(str(err)) from err


def infer(
    run: Path = typer.Argument(..., help="A run folder of `tactool train`."),
    dataset: Path = typer.Argument(..., help="A dataset with the schema the run was trained on."),
    episode: int = typer.Option(..., "--episode", min=0, help="The episode to predict over."),
    out: Path = typer.Option(Path("infer"), "--out", "-o", help="Folder for predictions.parquet."),
    every: int = typer.Option(1, "--every", min=1, help="Predict at every N-th frame."),
    cache: str = typer.Option("none", "--cache", help=CACHE_HELP),
    steps: int = typer.Option(10, "--steps", min=1, help="Sampler steps."),
    sampler: str = typer.Option("euler", "--sampler", help="euler | heun"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("auto", "--device"),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Open-loop predictions of a run over one episode: the action chunk and the future latents at every
    frame, against what was recorded; saved as OUT/predictions.parquet.

    Examples:

      tactool infer runs/peel datasets/peel --episode 3 --out infer/

      tactool view datasets/peel --episode 3 --predictions infer/
    """
    from tactool.model.evaluate import make_cache
    from tactool.model.infer import infer_episode

    opts = _sample_options(steps, sampler, seed)
    try:
        make_cache(cache)
    except ValueError as err:
        raise usage_error(str(err), "--cache") from err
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
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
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

    eps = index_list(episodes)
    try:
        opts = EvalOptions(every=every, caches=tuple(c.strip() for c in caches.split(",") if c.strip()),
                           sample=_sample_options(steps, sampler, seed), device=device)
    except ValueError as err:
        raise usage_error(str(err), "--caches") from err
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


def calibrate_cache(
    run: Path = typer.Argument(..., help="A run folder of `tactool train`."),
    dataset: Path = typer.Argument(..., help="A dataset with the schema the run was trained on."),
    episodes: str | None = typer.Option(None, "--episodes", help="Comma-separated calibration episodes, which "
                                        "the run did not train on (default: the dataset's `calib` split)."),
    tolerance: float = typer.Option(0.05, "--tolerance", min=0.0, help="Largest relative rise of the action MSE."),
    max_full: int = typer.Option(3, "--max-full", min=2, help="Most full denoiser calls to try."),
    every: int = typer.Option(6, "--every", min=1, help="Use every N-th frame as a context."),
    contexts: int = typer.Option(96, "--contexts", min=1, help="Most contexts (one batch)."),
    steps: int = typer.Option(10, "--steps", min=1),
    sampler: str = typer.Option("euler", "--sampler", help="euler | heun"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("auto", "--device"),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Choose the diffusion-step cache schedule of a run: the fewest full denoiser calls (call 1 always full,
    the residual reused or extrapolated at the others) whose open-loop action MSE on calibration episodes
    stays within --tolerance of the uncached sampler. Use the result with `--cache` of infer and eval, or
    `TactilePolicy.from_run(RUN, cache=make_cache(SPEC))`. Exits 1 when no schedule is within the tolerance
    (the best one tried is still reported).

    Examples:

      tactool calibrate-cache runs/peel datasets/peel --episodes 40,41,42

      tactool calibrate-cache runs/peel datasets/peel --tolerance 0.02 --max-full 4 --json
    """
    from tactool.model.cache_schedule import calibrate

    eps = index_list(episodes)
    sample = _sample_options(steps, sampler, seed)
    with progress_bar(quiet or as_json) as bar:
        task = bar.add_task("calibrate", total=None)
        cal = calibrate(run, dataset, eps, tolerance=tolerance, max_full=max_full, every=every, contexts=contexts,
                        sample=sample, device=device, progress=lambda d, t: bar.update(task, completed=d, total=t))
    if as_json:
        print_json({"run": str(run), "dataset": str(dataset), "chosen": cal.chosen, "met": cal.met,
                    "tolerance": cal.tolerance, "episodes": cal.episodes, "contexts": cal.contexts,
                    "base_action_mse": cal.base_mse, "best_per_size": dict(cal.best_per_size()),
                    "tried": dict(cal.tried)})
    else:
        best = ", ".join(f"{spec} {change:+.1%}" for spec, change in cal.best_per_size())
        console.print(f"{cal.contexts} contexts of episodes {cal.episodes}: action MSE {cal.base_mse:.4g} without "
                      f"cache; best of each size: {best}")
        console.print(f"{'within' if cal.met else 'none within'} {cal.tolerance:+.1%}: --cache {cal.chosen}")
    if not cal.met:
        raise typer.Exit(1)
