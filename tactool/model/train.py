"""Training the world action model: the paper's optimiser and schedule, gradient clipping, bf16 autocast on
a GPU, a CSV of the loss terms, checkpoints and --resume.

Several GPUs or machines go through torchrun (DDP); each process then reads its own share of every batch:

    torchrun --nproc_per_node 8 -m tactool train DATASET --config vt-wam-bias --size base --out RUN

Sampling is a pure function of (seed, step, rank): a resumed run draws the batches an uninterrupted one
would, and with the noise generator's state restored, trains to the same weights.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import default_collate

from tactool.dataset.meta import split_episodes
from tactool.errors import Interrupted, TactoolError
from tactool.model import checkpoint as ck
from tactool.model.config import WamConfig
from tactool.model.data import WamData, WamDataset, check_schema, load_data
from tactool.model.diffusion import EDMDenoiser, denoise_loss
from tactool.model.dit import Context, Targets

DATA_FIELDS = ("latent_shape", "patch", "state_dim", "action_dim", "text_dim", "n_tasks")  # set by the dataset
LOSS_FIELDS = ("step", "lr", "total", "action", "image", "tactile", "state", "grad_norm", "samples_per_s")


@dataclass(frozen=True)
class EncoderSpec:
    name: str = "pixels"
    weights: str | None = None
    size: int | None = None
    side: int | None = None  # pixels only

    @classmethod
    def from_config(cls, d: dict[str, Any]) -> EncoderSpec:
        """The spec a run recorded in its config.json ("encoder")."""
        return cls(d["name"], d.get("weights"), d.get("size"), d.get("side"))

    def make(self, device: str = "cpu") -> Any:
        from tactool.latent.encoders import make_encoder

        opts = {"side": self.side} if self.side is not None else {}
        return make_encoder(self.name, self.weights, self.size, device=device, **opts)


@dataclass(frozen=True)
class TrainOptions:
    """The paper's settings (AdamW lr 1e-4, betas (0.9, 0.99), eps 1e-8, weight decay 0.1; warm-up over
    2,000 steps, decay 1.0 -> 0.3 until 20,000, then 0.06). Runs shorter than `reference_steps` scale the
    schedule's breakpoints by steps / reference_steps."""

    steps: int = 1000
    batch: int = 16
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.99)
    eps: float = 1e-8
    weight_decay: float = 0.1
    clip: float = 1.0
    warmup: int = 2000
    knee: int = 20000
    reference_steps: int = 25000
    seed: int = 0
    device: str = "auto"
    precision: str = "auto"  # bf16 on CUDA, fp32 on CPU
    log_every: int = 10
    save_every: int = 500
    split: str | None = "train"  # the dataset split trained on; all episodes when the dataset has none

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch < 1:
            raise ValueError(f"steps and batch must be >= 1, got {self.steps} and {self.batch}")
        if self.precision not in ("auto", "fp32", "bf16"):
            raise ValueError(f"precision must be auto, fp32 or bf16, got {self.precision!r}")


def lr_multiplier(step: int, opts: TrainOptions) -> float:
    scale = min(1.0, opts.steps / opts.reference_steps)
    warm, knee = max(1.0, opts.warmup * scale), max(2.0, opts.knee * scale)
    if step < warm:
        return (step + 1) / warm
    if step < knee:
        return 1.0 - 0.7 * (step - warm) / max(1.0, knee - warm)
    return 0.06


@dataclass
class TrainResult:
    run: Path
    steps: int
    resumed_from: int
    losses: dict[str, float]
    seconds: float
    samples_per_s: float
    frames: int
    episodes: int
    parameters: int
    device: str
    config: dict[str, Any] = field(default_factory=dict)


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise TactoolError(f"--device {device}: no CUDA device is available")
    return device


def to_model(batch: dict[str, torch.Tensor], device: str) -> tuple[Targets, Context, torch.Tensor]:
    b = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    y = Targets(b["action"], b["future_image"], b.get("future_tactile"), b["future_state"])
    return y, Context(b["context"], b["state"], b["task"], b["gate"]), b["action_mask"]


class Batches:
    """Batch `step` of rank `rank`: epoch permutations seeded by (seed, epoch), read in order, each rank
    taking its own `batch` of every world * batch samples."""

    def __init__(self, ds: WamDataset, batch: int, seed: int, rank: int = 0, world: int = 1) -> None:
        self.ds, self.batch, self.seed, self.rank, self.world = ds, batch, seed, rank, world
        self._perm: tuple[int, torch.Tensor] | None = None

    def indices(self, step: int) -> list[int]:
        n = len(self.ds)
        start = (step * self.world + self.rank) * self.batch
        out: list[int] = []
        for pos in range(start, start + self.batch):
            epoch, i = divmod(pos, n)
            if self._perm is None or self._perm[0] != epoch:
                g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
                self._perm = (epoch, torch.randperm(n, generator=g))
            out.append(int(self._perm[1][i]))
        return out

    def __call__(self, step: int) -> dict[str, torch.Tensor]:
        return default_collate([self.ds[i] for i in self.indices(step)])


def _param_groups(model: torch.nn.Module, wd: float) -> list[dict[str, Any]]:
    """Weight decay on matrices only: decaying norms, biases and embeddings towards 0 helps nothing."""
    decay = [p for n, p in model.named_parameters() if p.ndim >= 2 and "emb" not in n]
    rest = [p for n, p in model.named_parameters() if not (p.ndim >= 2 and "emb" not in n)]
    return [{"params": decay, "weight_decay": wd}, {"params": rest, "weight_decay": 0.0}]


def _comparable(config: dict[str, Any]) -> dict[str, Any]:
    """What a resume must share with the run: everything but the run length and logging cadence."""
    free = ("steps", "log_every", "save_every", "device")
    train = {k: v for k, v in config.get("train", {}).items() if k not in free}
    return {"model": config.get("model"), "train": train, "encoder": config.get("encoder"),
            "text_encoder": config.get("text_encoder")}


def _distributed() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return world, int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))


def check_out(run: Path, resume: bool, overwrite: bool) -> ck.Run | None:
    """The run to resume, or None for a new one; refuses to train over a run without --overwrite."""
    if resume:
        return ck.open_run(run)
    if run.exists() and not run.is_dir():
        raise ck.RunError(f"{run}: exists and is not a folder")
    if run.exists() and any(run.iterdir()) and not overwrite:
        raise ck.RunError(f"{run}: already exists and is not empty; use --resume to continue it or --overwrite "
                          "to start over")
    return None


def train(dataset: Path | str, out: Path | str, cfg: WamConfig, encoder: EncoderSpec = EncoderSpec(),
          opts: TrainOptions = TrainOptions(), *, resume: bool = False, overwrite: bool = False,
          progress: Callable[[str, int, int, dict[str, float]], None] | None = None) -> TrainResult:
    """Train `cfg` on `dataset` into the run folder `out`. `progress(stage, done, total, losses)` reports
    latent encoding (stage "latents") and training (stage "train")."""
    from tactool import __version__
    from tactool.model.text import task_table

    root, run = Path(dataset), Path(out)
    world, rank, local_rank = _distributed()
    device = resolve_device(opts.device)
    if world > 1:
        import torch.distributed as dist

        if device == "cuda":
            device = f"cuda:{local_rank}"
            torch.cuda.set_device(local_rank)
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    previous = check_out(run, resume, overwrite)
    asked = {k: v for k, v in cfg.to_dict().items() if k not in DATA_FIELDS}
    if previous is not None and asked != {k: v for k, v in previous.config["model"].items() if k not in DATA_FIELDS}:
        raise ck.RunError(f"{run}: was trained with another model config ({previous.model_config.name}); resume with "
                          "the same config and options (only --steps may change), or start a new run")
    if previous is None and overwrite and rank == 0 and run.exists():
        ck.clear_run(run)
    split = opts.split if opts.split and opts.split in (_splits(root)) else None
    episodes = split_episodes(root, split)
    on_latents = (lambda d, t: progress("latents", d, t, {})) if progress is not None and rank == 0 else None
    _barrier(world)  # every rank has looked at the run folder before rank 0 writes to it
    if rank != 0:
        _barrier(world)  # rank 0 encodes the latents into the cache; the others then read them from there
    data: WamData = load_data(root, encoder.make(device if device.startswith("cuda") else "cpu"), cfg,
                              episodes=episodes, norm=previous.norm if previous else None, progress=on_latents)
    if rank == 0:
        _barrier(world)
    tasks = data.schema["tasks"]
    if previous is not None:
        check_schema(previous.schema, data.schema, root, str(run))
        text = previous.config["text_encoder"]
        table = None
        if text == "minilm":
            from safetensors.torch import load_file

            table = load_file(str(run / ck.WEIGHTS)).get("net.text_table")
        built = previous.model_config
    else:
        table, text_dim, text = task_table(tasks, cfg.text_encoder, cfg.dim)
        n_tasks = max(1, len(tasks))
        s_dim, a_dim = data.episodes[0].state.shape[1], data.episodes[0].action.shape[1]
        built = cfg.with_data(data.latent_shape, s_dim, a_dim, text_dim, n_tasks)
    config = {"model": built.to_dict(), "train": _jsonable(asdict(opts)), "encoder": asdict(encoder) |
              {"key": data.encoder_key}, "text_encoder": text, "dataset": str(root), "episodes": episodes,
              "tactool_version": __version__}
    if previous is not None and _comparable(previous.config) != _comparable(config):
        raise ck.RunError(f"{run}: was trained with other settings; resume with the same config, encoder and "
                          "options (only --steps may change), or start a new run")

    torch.manual_seed(opts.seed)
    model: torch.nn.Module = ck.build_model(built, table).to(device)
    denoiser: EDMDenoiser = model  # type: ignore[assignment]
    optimizer = torch.optim.AdamW(_param_groups(model, opts.weight_decay), lr=opts.lr, betas=opts.betas,
                                  eps=opts.eps)
    noise = torch.Generator(device="cpu").manual_seed(opts.seed * 7919 + rank)
    start = 0
    if previous is not None:
        start, rng = ck.load_state(run, model, optimizer)
        noise.set_state(rng[f"noise_{rank}"] if f"noise_{rank}" in rng else rng["noise_0"])
    if rank == 0:
        ck.save_run_meta(run, config, data.schema, data.norm)
    if start >= opts.steps:
        raise ck.RunError(f"{run}: already trained for {start} steps; give --steps above {start} to go on")
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        model = DistributedDataParallel(model, device_ids=[local_rank] if device.startswith("cuda") else None)
    ds = WamDataset(data, built.horizon)
    batches = Batches(ds, opts.batch, opts.seed, rank, world)
    bf16 = opts.precision == "bf16" or (opts.precision == "auto" and device.startswith("cuda"))
    for g in optimizer.param_groups:  # the schedule is a pure function of the step: start a resume at its step
        g.setdefault("initial_lr", g["lr"])
    sched = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_multiplier(s, opts), last_epoch=start - 1)
    log = _LossLog(run / ck.LOSSES, start) if rank == 0 else None
    t0 = time.perf_counter()
    last: dict[str, float] = {}
    done = start
    net: torch.nn.Module = denoiser if world == 1 else model.module  # type: ignore[assignment]
    model.train()
    with _StopOnSigint() as stop:
        try:
            for step in range(start, opts.steps):
                y, ctx, mask = to_model(batches(step), device)
                with torch.autocast(device_type="cuda" if device.startswith("cuda") else "cpu",
                                    dtype=torch.bfloat16, enabled=bf16):
                    terms = denoise_loss(model, y, ctx, mask, generator=noise)  # type: ignore[arg-type]
                if not torch.isfinite(terms.total):
                    raise TactoolError(f"{run}: the loss became {float(terms.total)} at step {step}; lower the "
                                       "learning rate or check the dataset's normalisation")
                optimizer.zero_grad(set_to_none=True)
                terms.total.backward()
                grad = float(torch.nn.utils.clip_grad_norm_(model.parameters(), opts.clip))
                optimizer.step()
                sched.step()
                done = step + 1
                last = terms.floats()
                if progress is not None and rank == 0:
                    progress("train", done, opts.steps, last)
                if log is not None and (done % opts.log_every == 0 or done == opts.steps or stop.requested):
                    rate = (done - start) * opts.batch * world / (time.perf_counter() - t0)
                    log.write({"step": done, "lr": optimizer.param_groups[0]["lr"], **last, "grad_norm": grad,
                               "samples_per_s": rate})
                if rank == 0 and (done % opts.save_every == 0 or done == opts.steps or stop.requested):
                    ck.save_state(run, done, net, optimizer, {"noise_0": noise.get_state()})
                if stop.requested:
                    raise Interrupted(f"{run}: stopped after step {done}; its checkpoint is kept, continue with "
                                      "--resume")
        finally:
            if log is not None:
                log.close()
            if world > 1:
                import torch.distributed as dist

                dist.destroy_process_group()
    seconds = time.perf_counter() - t0
    n_params = sum(p.numel() for p in denoiser.parameters())
    return TrainResult(run, opts.steps, start, last, seconds, (opts.steps - start) * opts.batch * world / seconds,
                       data.frames, len(data.episodes), n_params, device, config)


class _StopOnSigint:
    """Ctrl-C during training finishes the current step, checkpoints it and stops (rather than leaving
    weights and optimizer of different steps)."""

    def __init__(self) -> None:
        self.requested = False
        self._old: Any = None

    def __enter__(self) -> _StopOnSigint:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:  # a second Ctrl-C: stop now, the last checkpoint stays
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def _barrier(world: int) -> None:
    if world > 1:
        import torch.distributed as dist

        dist.barrier()


def _splits(root: Path) -> dict[str, Any]:
    from tactool.dataset.reader import info

    return dict(info(root).get("splits") or {})


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


class _LossLog:
    """losses.csv, kept up to the step a run resumes from (rows after it are redone)."""

    def __init__(self, path: Path, start: int) -> None:
        rows: list[dict[str, str]] = []
        if start and path.is_file():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= start]
        self.f = open(path, "w", newline="")  # noqa: SIM115 - kept open for the whole run
        self.w = csv.DictWriter(self.f, fieldnames=LOSS_FIELDS)
        self.w.writeheader()
        self.w.writerows(rows)
        self.f.flush()

    def write(self, row: dict[str, float]) -> None:
        self.w.writerow({k: (f"{row[k]:.6g}" if k != "step" else int(row[k])) for k in LOSS_FIELDS})
        self.f.flush()

    def close(self) -> None:
        self.f.close()
