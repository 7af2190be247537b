"""Sampling: EDM Euler and Heun over a Karras noise schedule, and the diffusion-step cache.

The cache (the paper's appendix, after DreamZero / TeaCache) reuses the DiT blocks' residual: at a full
step the blocks run and `out - in` is kept; at a cached step the blocks are skipped and that residual is
added to the fresh embedding. Embeddings and the final layer run at every step, as in the authors' code,
except the context tokens (frames, state, task text), which do not depend on the noise and are embedded
once per sample, cached or not.
Steps index denoiser calls (Heun makes two per step but the last). Three modes:

  fixed     full at the listed calls (the paper: 1 and 3, 1-based), cached elsewhere;
  mask      any explicit list of booleans, one per call (True = full);
  adaptive  full when the accumulated relative L1 change of the first block's modulated input since the
            last full call reaches `threshold` (TeaCache-like); threshold 0 recomputes every call.

`order` 0 reuses the last residual as it is (the paper); 1 extrapolates it linearly in c_noise from the last
two full calls (first-order, as TaylorSeer does), which keeps late cached calls closer to a full forward.

The cache is reset for every sample.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import cast

import torch
import torch.nn.functional as F
from torch import Tensor

from tactool.model.diffusion import EDMDenoiser, bcast, precond
from tactool.model.dit import Block, Context, ContextTokens, Targets, WamDiT

SAMPLERS = ("euler", "heun")
PAPER_SCHEDULE = (1, 3)  # full forward at denoiser calls 1 and 3, cached at the others


@dataclass(frozen=True)
class SampleOptions:
    steps: int = 10
    sampler: str = "euler"
    sigma_max: float = 80.0
    sigma_min: float = 0.01  # the smallest noise level seen in training
    rho: float = 7.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if not 0 < self.sigma_min < self.sigma_max:
            raise ValueError(f"need 0 < sigma_min < sigma_max, got {self.sigma_min}, {self.sigma_max}")

    @property
    def calls(self) -> int:
        return self.steps if self.sampler == "euler" else 2 * self.steps - 1


@dataclass
class StepCache:
    """`mode` none | fixed | mask | adaptive. `full` lists the 1-based calls computed in full (fixed), or
    `mask` one boolean per call; `threshold` drives adaptive. Counters tell what happened in the last sample."""

    mode: str = "none"
    full: Sequence[int] = PAPER_SCHEDULE
    mask: Sequence[bool] = ()
    threshold: float = 0.1
    order: int = 0  # 0: reuse the residual; 1: extrapolate it from the last two full calls
    calls: int = 0
    block_runs: int = 0  # calls that ran the blocks
    computed: list[int] = field(default_factory=list)  # 1-based calls that ran the blocks
    _residual: Tensor | None = None
    _slope: Tensor | None = None  # d residual / d c_noise between the last two full calls
    _at: float = 0.0  # c_noise of the last full call
    _prev_mod: Tensor | None = None
    _acc: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in ("none", "fixed", "mask", "adaptive"):
            raise ValueError(f"cache mode must be none, fixed, mask or adaptive, got {self.mode!r}")
        if self.threshold < 0:
            raise ValueError(f"threshold must be >= 0, got {self.threshold}")
        if self.order not in (0, 1):
            raise ValueError(f"order must be 0 or 1, got {self.order}")

    @classmethod
    def paper(cls) -> StepCache:
        return cls("fixed", PAPER_SCHEDULE)

    def reset(self) -> None:
        self.calls = self.block_runs = 0
        self.computed = []
        self._residual = self._prev_mod = self._slope = None
        self._acc = 0.0

    def _decide(self, mod: Tensor) -> bool:
        """Whether call `self.calls` (1-based, already counted) runs the blocks."""
        if self._residual is None or self.mode == "none":
            return True
        if self.mode == "fixed":
            return self.calls in set(self.full)
        if self.mode == "mask":
            if self.calls > len(self.mask):
                raise ValueError(f"the cache mask has {len(self.mask)} entries, the sampler made call {self.calls}")
            return bool(self.mask[self.calls - 1])
        assert self._prev_mod is not None  # adaptive: set with the residual
        rel = float((mod - self._prev_mod).abs().mean() / self._prev_mod.abs().mean().clamp_min(1e-12))
        self._acc += rel
        return self._acc >= self.threshold

    def forward(self, net: WamDiT, y: Targets, c_noise: Tensor, ctx: Context,
                pre: ContextTokens | None = None) -> Targets:
        """F_theta through the cache. `pre`: the sample's context tokens (net.embed_context), computed once."""
        self.calls += 1
        x, cond, text = net.embed(y, c_noise, ctx, pre)
        mod = _modulated_input(net, x, cond) if self.mode == "adaptive" else x
        u = float(c_noise.flatten()[0]) if self.order == 1 else 0.0  # one level per batch; a sync on CUDA
        if self._decide(mod):
            out = net.run_blocks(x, cond, text, ctx.gate)
            residual = out - x
            if self.order == 1 and self._residual is not None and u != self._at:
                self._slope = (residual - self._residual) / (u - self._at)
            self._residual, self._at = residual, u
            self.block_runs += 1
            self.computed.append(self.calls)
            self._acc = 0.0
            self._prev_mod = mod
        else:
            assert self._residual is not None
            out = x + self._residual
            if self._slope is not None:
                out = out + self._slope * (u - self._at)
            if self.mode != "adaptive":
                self._prev_mod = mod
        return net.head(out, cond, y.action.shape[1])


def _modulated_input(net: WamDiT, x: Tensor, cond: Tensor) -> Tensor:
    """The first block's adaLN-modulated input: what TeaCache watches (cheap next to the blocks)."""
    b0 = cast(Block, net.blocks[0])
    shift, scale = b0.ada(F.silu(cond))[:, net.role].chunk(6, dim=-1)[:2]
    return b0.norm1(x) * (1 + scale) + shift


def karras_sigmas(opts: SampleOptions, device: torch.device | str = "cpu") -> Tensor:
    """steps noise levels from sigma_max down to sigma_min, then 0."""
    n = opts.steps
    ramp = torch.linspace(0, 1, n, dtype=torch.float64) if n > 1 else torch.zeros(1, dtype=torch.float64)
    hi, lo = opts.sigma_max ** (1 / opts.rho), opts.sigma_min ** (1 / opts.rho)
    s = (hi + ramp * (lo - hi)) ** opts.rho
    return torch.cat([s, torch.zeros(1, dtype=torch.float64)]).to(device)


def _denoise(model: EDMDenoiser, y: Targets, sigma: float, ctx: Context, cache: StepCache,
             pre: ContextTokens) -> Targets:
    b = y.action.shape[0]
    dev = y.action.device
    sig = torch.full((b,), sigma, device=dev, dtype=torch.float32)
    pc = precond(sig, model.cfg.sigma_data)
    f = cache.forward(model.net, y.map(lambda t: bcast(pc.c_in, t) * t), pc.c_noise, ctx, pre)
    return y.zip(f, lambda a, o: bcast(pc.c_skip, a) * a + bcast(pc.c_out, o) * o)


def _slope(y: Targets, denoised: Targets, sigma: float) -> Targets:
    """dy/dsigma of the probability-flow ODE: (y - D(y)) / sigma."""
    return y.zip(denoised, lambda a, o: (a - o) / sigma)


def _euler(h: float) -> Callable[[Tensor, Tensor], Tensor]:
    return lambda a, o: a + h * o


def noise_like(model: EDMDenoiser, batch: int, generator: torch.Generator,
               device: torch.device | str = "cpu") -> Targets:
    """Unit Gaussian targets of the model's shapes (drawn on the CPU generator, so every device agrees)."""
    cfg = model.cfg
    c, h, w = cfg.latent_shape

    def r(*shape: int) -> Tensor:
        return torch.randn(*shape, generator=generator).to(device)

    return Targets(r(batch, cfg.horizon, cfg.action_dim), r(batch, 2, c, h, w),
                   r(batch, 2, c, h, w) if cfg.tactile else None, r(batch, cfg.state_dim))


@torch.no_grad()
def sample(model: EDMDenoiser, ctx: Context, opts: SampleOptions = SampleOptions(),
           cache: StepCache | None = None, noise: Targets | None = None) -> Targets:
    """Denoised targets (normalised) for a batch of contexts. `noise` (unit Gaussian) fixes the start;
    else it is drawn from `opts.seed`."""
    cache = cache if cache is not None else StepCache()
    cache.reset()
    b = ctx.state.shape[0]
    dev = ctx.state.device
    if noise is None:
        noise = noise_like(model, b, torch.Generator().manual_seed(opts.seed), dev)
    sig = karras_sigmas(opts).tolist()
    pre = model.net.embed_context(ctx)  # the same at every noise level
    y = noise.map(lambda t: t * sig[0])
    for i in range(opts.steps):
        s, s_next = sig[i], sig[i + 1]
        d = _slope(y, _denoise(model, y, s, ctx, cache, pre), s)
        y_next = y.zip(d, _euler(s_next - s))
        if opts.sampler == "heun" and s_next > 0:
            d2 = _slope(y_next, _denoise(model, y_next, s_next, ctx, cache, pre), s_next)
            y_next = y.zip(d.zip(d2, lambda a, o: 0.5 * (a + o)), _euler(s_next - s))
        y = y_next
    return y
