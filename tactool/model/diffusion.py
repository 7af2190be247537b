"""EDM (Karras et al. 2022) around the DiT: preconditioning, the paper's hybrid noise-level distribution and
the denoising loss split into its terms (paper Eq. total_loss).

D(y; sigma) = c_skip y + c_out F(c_in y, c_noise); the loss weight lambda(sigma) = (sigma^2 + sd^2) /
(sigma sd)^2 makes every noise level count alike. Context tokens are never noised (sigma 0): they enter
the DiT as they are and are conditioned as clean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tactool.model.config import WamConfig
from tactool.model.dit import Context, Targets, WamDiT


def sample_sigma(cfg: WamConfig, n: int, generator: torch.Generator | None = None,
                 device: torch.device | str = "cpu") -> Tensor:
    """The hybrid mixture: log-normal (p_mean, p_std) truncated to [sigma_min, sigma_max] with weight
    1 - uniform_weight, uniform on [uniform_low, uniform_high] otherwise. (n,) float32."""
    u = torch.rand(n, generator=generator, device=device, dtype=torch.float64)
    pick = torch.rand(n, generator=generator, device=device, dtype=torch.float64) < cfg.uniform_weight
    # truncation by inverse CDF: exact, and no sample piles up on the bounds as clamping would
    cdf = [0.5 * (1 + math.erf((math.log(b) - cfg.p_mean) / (cfg.p_std * math.sqrt(2))))
           for b in (cfg.sigma_min, cfg.sigma_max)]
    lognormal = torch.exp(cfg.p_mean + cfg.p_std * torch.special.ndtri(cdf[0] + (cdf[1] - cdf[0]) * u))
    v = torch.rand(n, generator=generator, device=device, dtype=torch.float64)
    uniform = cfg.uniform_low + (cfg.uniform_high - cfg.uniform_low) * v
    return torch.where(pick, uniform, lognormal).float()


@dataclass
class Precond:
    c_skip: Tensor
    c_out: Tensor
    c_in: Tensor
    c_noise: Tensor
    weight: Tensor


def precond(sigma: Tensor, sigma_data: float) -> Precond:
    s2, d2 = sigma**2, sigma_data**2
    return Precond(c_skip=d2 / (s2 + d2), c_out=sigma * sigma_data / (s2 + d2).sqrt(), c_in=1 / (s2 + d2).sqrt(),
                   c_noise=sigma.log() / 4, weight=(s2 + d2) / (sigma * sigma_data) ** 2)


def bcast(v: Tensor, like: Tensor) -> Tensor:
    return v.view(-1, *([1] * (like.ndim - 1))).to(like.dtype)


class EDMDenoiser(nn.Module):
    """D(y_noisy; sigma, context) -> the denoised targets."""

    def __init__(self, net: WamDiT) -> None:
        super().__init__()
        self.net = net
        self.cfg = net.cfg

    def forward(self, noisy: Targets, sigma: Tensor, ctx: Context) -> Targets:
        pc = precond(sigma, self.cfg.sigma_data)
        out = self.net(noisy.map(lambda t: bcast(pc.c_in, t) * t), pc.c_noise, ctx)
        return noisy.zip(out, lambda y, f: bcast(pc.c_skip, y) * y + bcast(pc.c_out, f) * f)


@dataclass
class LossTerms:
    total: Tensor
    action: Tensor
    image: Tensor
    tactile: Tensor
    state: Tensor

    def floats(self) -> dict[str, float]:
        return {k: float(getattr(self, k).detach()) for k in ("total", "action", "image", "tactile", "state")}


def denoise_loss(model: EDMDenoiser, y: Targets, ctx: Context, action_mask: Tensor,
                 generator: torch.Generator | None = None, sigma: Tensor | None = None) -> LossTerms:
    """Noise the targets (one sigma per sample, shared by all of them: they are denoised jointly), denoise,
    and take the weighted MSE per term. `action_mask` (B, H) is 0 on the chunk's padding past an episode end."""
    cfg: WamConfig = getattr(model, "module", model).cfg  # through a DistributedDataParallel wrapper too
    b = y.action.shape[0]
    dev = y.action.device
    gen_dev = generator.device if generator is not None else dev
    if sigma is None:
        sigma = sample_sigma(cfg, b, generator, gen_dev).to(dev)
    noisy = y.map(lambda t: t + bcast(sigma, t) * torch.randn(t.shape, generator=generator,
                                                              device=gen_dev).to(dev, t.dtype))
    den = model(noisy, sigma, ctx)
    w = precond(sigma, cfg.sigma_data).weight

    def term(d: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        err = (d.float() - target.float()) ** 2
        per = err.flatten(1).mean(1) if mask is None else \
            (err * mask[..., None]).flatten(1).sum(1) / (mask.sum(1) * err.shape[-1]).clamp_min(1)
        return (w * per).mean()

    act = term(den.action, y.action, action_mask.float())
    img = term(den.image, y.image)
    tac = term(den.tactile, y.tactile) if den.tactile is not None and y.tactile is not None \
        else torch.zeros((), device=dev)
    st = term(den.state, y.state)
    total = act + cfg.lambda_img * img + cfg.lambda_tac * tac + cfg.lambda_state * st
    return LossTerms(total, act, img, tac, st)
