"""`tactool train`: the tactile world action model from a tactool dataset."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import typer

from tactool.choices import EncoderName
from tactool.cli.common import (
    JsonOpt,
    QuietOpt,
    RepoIdOpt,
    RootOpt,
    console,
    dataset_arg,
    print_json,
    progress_bar,
    usage_error,
)

VARIANT_HELP = "visual-wam | vt-wam | vt-wam-bias (the paper's ablation), optionally with a size suffix"


def train(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="A tactool LeRobot dataset. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    out: Path = typer.Option(..., "--out", "-o", help="Run folder (weights, config, normalisation, schema, "
                             "losses.csv, state/ for --resume)."),
    config: str = typer.Option("vt-wam-bias", "--config", "-c", help=VARIANT_HELP),
    size: str = typer.Option("tiny", "--size", help="tiny (CPU) | small | base (a GPU)"),
    steps: int = typer.Option(1000, "--steps", min=1),
    batch: int = typer.Option(16, "--batch", min=1, help="Samples per step (per process under torchrun)."),
    lr: float = typer.Option(1e-4, "--lr", min=0.0, help="Peak learning rate (paper: 1e-4)."),
    encoder: EncoderName = typer.Option("pixels", "--encoder", help="Encoder of every image stream's "
                                        "latents."),
    weights: Path | None = typer.Option(None, "--weights", help="Local encoder weights (wan, "
                                        "diffusers-kl, tactool); never downloaded."),
    side: int = typer.Option(16, "--side", min=1, help="pixels encoder: latent side (16 keeps the tiny model's "
                             "patches narrower than its width)."),
    text: str = typer.Option("auto", "--text", help="Task text encoder: auto | minilm | learned."),
    backend: str = typer.Option("auto", "--backend", help="CASA attention: auto | dense | flashbias | flex | "
                                "eager | none."),
    alpha: float = typer.Option(2.0, "--alpha", min=0.0, help="Tactile logit-bias strength (paper: 2.0)."),
    horizon: int = typer.Option(20, "--horizon", min=1, help="Action chunk H (paper: 20)."),
    action_tokens: str = typer.Option("linear", "--action-tokens", help="linear | latent-frame (Cosmos "
                                      "Policy's latent frame injection)."),
    lambda_img: float = typer.Option(1.0, "--lambda-img", min=0.0, help="Weight of the future-camera loss."),
    lambda_tac: float = typer.Option(1.0, "--lambda-tac", min=0.0, help="Weight of the future-tactile loss."),
    lambda_state: float = typer.Option(1.0, "--lambda-state", min=0.0, help="Weight of the future-state loss."),
    uniform_weight: float = typer.Option(0.3, "--uniform-weight", min=0.0, max=1.0, help="Share of the uniform "
                                         "[1, 85] component in the noise-level mixture (the rest: log-normal)."),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda | cuda:N"),
    precision: str = typer.Option("auto", "--precision", help="auto (bf16 on a GPU) | fp32 | bf16"),
    seed: int = typer.Option(0, "--seed"),
    log_every: int = typer.Option(10, "--log-every", min=1, help="Steps between rows of losses.csv."),
    save_every: int = typer.Option(500, "--save-every", min=1, help="Steps between checkpoints."),
    split: str = typer.Option("train", "--split", help="Dataset split trained on (all episodes when the "
                              "dataset has no such split)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Discard an existing run in --out."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Train the Dream-Tac-style world action model: one DiT denoising the action chunk, the future
    camera and tactile latents and the future state, conditioned on the current observations and the task,
    with contact-aware self-attention.

    Every image stream is encoded once through the latent cache; training never decodes video. The
    optimiser and schedule are the paper's (AdamW 1e-4, betas (0.9, 0.99), weight decay 0.1, warm-up,
    1.0 -> 0.3 -> 0.06), scaled to short runs. Ctrl-C keeps the last checkpoint for --resume.

    Several GPUs: torchrun --nproc_per_node 8 -m tactool train DATASET --size base --out RUN

    Examples:

      tactool train datasets/peel --config vt-wam-bias --out runs/peel --steps 2000

      tactool train datasets/peel --config visual-wam --out runs/visual --steps 2000 --seed 1

      tactool train datasets/peel --out runs/peel --steps 4000 --resume

      tactool train datasets/peel --size base --encoder wan --weights ~/models/Wan2.1-VAE --out runs/base
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from tactool.model.config import make_config
    from tactool.model.train import EncoderSpec, TrainOptions, check_out
    from tactool.model.train import train as run

    try:
        cfg = make_config(config, size, alpha=alpha, backend=backend, horizon=horizon, action_tokens=action_tokens,
                          text_encoder=text, lambda_img=lambda_img, lambda_tac=lambda_tac,
                          lambda_state=lambda_state, uniform_weight=uniform_weight)
        opts = TrainOptions(steps=steps, batch=batch, lr=lr, seed=seed, device=device, precision=precision,
                            log_every=log_every, save_every=save_every, split=split)
    except ValueError as err:
        raise usage_error(str(err)) from err
    from tactool.dataset.reader import is_dataset
    from tactool.errors import DatasetError

    if not is_dataset(dataset):
        raise DatasetError(f"{dataset}: not a LeRobot dataset (no meta/info.json)")
    check_out(out, resume, overwrite)  # before any progress display: a refusal is one line
    spec = EncoderSpec(encoder, str(weights) if weights else None, side=side if encoder == "pixels" else None)
    with progress_bar(quiet or as_json or os.environ.get("RANK", "0") != "0") as bar:
        tasks: dict[str, Any] = {}

        def progress(stage: str, done: int, total: int, losses: dict[str, float]) -> None:
            label = "encode latents" if stage == "latents" else f"train {cfg.name}"
            if stage not in tasks:
                tasks[stage] = bar.add_task(label, total=total)
            desc = label if not losses else f"{label}  loss {losses['total']:.4f}"
            bar.update(tasks[stage], completed=done, total=total, description=desc)

        res = run(dataset, out, cfg, spec, opts, resume=resume, overwrite=overwrite, progress=progress)
    if os.environ.get("RANK", "0") != "0":  # under torchrun only rank 0 reports
        return
    summary = {"run": str(res.run), "config": cfg.name, "steps": res.steps, "resumed_from": res.resumed_from,
               "episodes": res.episodes, "frames": res.frames, "parameters": res.parameters, "device": res.device,
               "seconds": round(res.seconds, 2), "samples_per_s": round(res.samples_per_s, 1),
               "final_losses": {k: round(v, 6) for k, v in res.losses.items()}}
    if as_json:
        print_json(summary)
    else:
        console.print(f"{cfg.name}: {res.parameters:,} parameters, {res.steps - res.resumed_from} steps on "
                      f"{res.episodes} episodes ({res.frames} frames) in {res.seconds:.1f} s "
                      f"({res.samples_per_s:.0f} samples/s), final loss {res.losses.get('total', float('nan')):.4f}"
                      f" -> {res.run}")

