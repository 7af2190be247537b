"""`tactool latent train-vae | encode` and `tactool tsne`: tactile latents, their t-SNE and separability."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tactool.choices import EncoderName, TsneBackend
from tactool.cli.common import (
    EpisodesOpt,
    JsonOpt,
    QuietOpt,
    RepoIdOpt,
    RootOpt,
    StageBars,
    console,
    dataset_arg,
    index_list,
    print_json,
    progress_bar,
    usage_error,
)

app = typer.Typer(help="Tactile latents: train tactool's small VAE, encode a dataset's tactile frames.",
                  no_args_is_help=True)

ENCODER_HELP = "Tactile encoder"


def _sides(text: str) -> tuple[str, ...]:
    sides = tuple(s.strip() for s in text.split(",") if s.strip())
    if not sides:
        raise usage_error("give at least one side, e.g. left,right", "--sides")
    return sides


@app.command("train-vae")
def train_vae(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="LeRobot dataset with tactile image/video features. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    out: Path = typer.Option(..., "--out", "-o", help="Folder for model.safetensors and config.json."),
    epochs: int = typer.Option(30, "--epochs", min=1),
    batch: int = typer.Option(32, "--batch", min=1),
    size: int = typer.Option(64, "--size", min=16, help="Input side the VAE is trained at."),
    max_frames: int = typer.Option(20000, "--max-frames", min=2, help="Frames sampled for training."),
    sides: str = typer.Option("left,right", "--sides", help="Tactile sides to train on."),
    seed: int = typer.Option(0, "--seed"),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing checkpoint in --out."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Train tactool's small convolutional VAE on a dataset's own tactile frames (CPU, minutes).

    Deterministic for a seed. The checkpoint is safetensors plus a config.json; use it with
    `--encoder tactool --weights OUT`.

    Examples:

      tactool latent train-vae datasets/peel --out vae/peel

      tactool latent train-vae ds --out vae --epochs 10 --size 96 --seed 1
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from tactool.errors import TactoolError
    from tactool.latent.tactile_vae import train_vae as run

    if (out / "model.safetensors").exists() and not overwrite:
        raise TactoolError(f"{out} already holds a checkpoint (use --overwrite to replace it)")
    with progress_bar(quiet or as_json) as bar:
        task = bar.add_task("train tactool VAE", total=None)
        res = run(dataset, out, epochs=epochs, batch=batch, size=size, max_frames=max_frames,
                  sides=_sides(sides), seed=seed, progress=lambda d, t: bar.update(task, completed=d, total=t))
    last = res.loss_history[-1] if res.loss_history else {}
    summary = {"out": str(out), "frames": res.frames, "seconds": round(res.seconds, 2), "final": last}
    if as_json:
        print_json(summary)
    else:
        console.print(f"trained on {res.frames} frames in {res.seconds:.1f} s -> {out}")


@app.command("encode")
def encode(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="LeRobot dataset with tactile image/video features. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    encoder: EncoderName = typer.Option(..., "--encoder", help=ENCODER_HELP + "."),
    weights: Path | None = typer.Option(None, "--weights", help="Local model folder or file (wan, "
                                        "diffusers-kl: a diffusers folder or .safetensors; tactool: train-vae's "
                                        "folder). Never downloaded."),
    out: Path = typer.Option(..., "--out", "-o", help="Latents parquet to write."),
    every: int = typer.Option(1, "--every", min=1, help="Every N-th frame."),
    max_per_episode: int | None = typer.Option(None, "--max-per-episode", min=1),
    episodes: EpisodesOpt = None,
    sides: str = typer.Option("left,right", "--sides"),
    no_cache: bool = typer.Option(False, "--no-cache", help="Neither read nor write the latent cache."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Encode a dataset's tactile frames into latents (parquet: episode_index, frame_index, side, latent,
    task, phase, gate).

    Latents are cached on disk ($TACTOOL_CACHE, else ~/.cache/tactool/latents) by dataset, frame and
    encoder, so a second run computes nothing.

    Examples:

      tactool latent encode ds --encoder tactool --weights vae/ --out latents.parquet

      tactool latent encode ds --encoder wan --weights ~/models/Wan2.1-VAE --out wan.parquet --every 3

      tactool latent encode ds --encoder pixels --out pixels.parquet
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from tactool.latent.encode import encode_dataset, write_latents
    from tactool.latent.encoders import make_encoder

    eps = index_list(episodes)
    enc = make_encoder(encoder, weights)
    with progress_bar(quiet or as_json) as bar:
        task = bar.add_task(f"encode ({encoder})", total=None)
        table = encode_dataset(dataset, enc, sides=_sides(sides), episodes=eps, every=every,
                               max_per_episode=max_per_episode, cache=not no_cache,
                               progress=lambda d, t: bar.update(task, completed=d, total=t))
    write_latents(table, out)
    summary = {"out": str(out), "rows": len(table), "computed": table.computed,
               "latent_shape": list(table.latent_shape), "encoder": table.encoder_key}
    if as_json:
        print_json(summary)
    else:
        console.print(f"{len(table)} latents {tuple(table.latent_shape)} ({table.computed} computed, the rest "
                      f"from the cache) -> {out}")


def tsne(
    source: Path | None = typer.Argument(
        None, show_default=False, help="A LeRobot dataset, or a latents parquet from `tactool latent "
                                  "encode`. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    out: Path = typer.Option(..., "--out", "-o", help="Folder for embedding.parquet, tsne.png, "
                             "separability.json (created; files in it are replaced)."),
    label: str = typer.Option("phase", "--label", "-l", help="task | phase | episode | side | FEATURE | "
                              "FEATURE[i] (a numeric feature is binned into quartiles for the metrics)."),
    encoder: Annotated[EncoderName, typer.Option("--encoder", help=ENCODER_HELP + " (for a "
                                                 "dataset).")] = "tactool",
    weights: Path | None = typer.Option(None, "--weights", help="Model folder or file; with --encoder "
                                        "tactool and none given, a VAE is trained on the dataset into OUT/vae."),
    perplexity: float = typer.Option(30.0, "--perplexity", min=1.0),
    seed: int = typer.Option(0, "--seed"),
    max_points: int = typer.Option(10_000, "--max-points", min=10, help="Points in the embedding."),
    every: int | None = typer.Option(None, "--every", min=1, help="Every N-th frame (default: a stride that "
                                     "keeps about 2 x --max-points frames)."),
    sides: str = typer.Option("left,right", "--sides"),
    backend: Annotated[TsneBackend, typer.Option("--backend", help="t-SNE implementation; auto: openTSNE when "
                                                 "installed, else scikit-learn.")] = "auto",
    pixels_side: int = typer.Option(32, "--pixels-side", min=4, help="Side of the pixel-space baseline."),
    no_cache: bool = typer.Option(False, "--no-cache", help="Neither read nor write the latent cache."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """t-SNE of tactile latents (the paper's figure), and how well the labels separate in latent space and
    in pixel space (silhouette, held-out-episode k-NN accuracy).

    Examples:

      tactool tsne datasets/peel --out tsne-peel                  # trains a tactool VAE first

      tactool tsne ds --out t --encoder wan --weights ~/models/Wan2.1-VAE --label task

      tactool tsne latents.parquet --out t --label observation.contact.gate
    """
    source = dataset_arg(source, repo_id, root)
    from tactool.latent.run import TsneRun, run_tsne
    from tactool.latent.tsne import TsneOptions

    opts = TsneRun(label=label, encoder=encoder, weights=weights, sides=_sides(sides), every=every,
                   tsne=TsneOptions(perplexity=perplexity, seed=seed, max_points=max_points, backend=backend),
                   pixels_side=pixels_side, cache=not no_cache)
    with progress_bar(quiet or as_json) as bar:
        summary = run_tsne(source, out, opts, StageBars(bar))
    if as_json:
        print_json(summary)
        return
    lat, pix = summary["latent"], summary["pixels"]

    def fmt(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    console.print(f"{summary['points']} points of {summary['frames']} frames ({summary['encoder']}) -> {out}")
    console.print(f"separability of {label!r}: k-NN accuracy (held-out episodes) latent {fmt(lat['knn_accuracy'])}"
                  f", pixels {fmt(pix['knn_accuracy'] if pix else None)}, chance {fmt(lat['chance'])}; "
                  f"silhouette latent {fmt(lat['silhouette'])}, pixels {fmt(pix['silhouette'] if pix else None)}")
    for k, v in summary["files"].items():
        console.print(f"  {k}: {v}")
