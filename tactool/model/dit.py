"""The diffusion transformer: one sequence of clean context tokens and noisy target tokens, DiT blocks with
per-token adaLN (context tokens are conditioned as clean, targets on their noise level), cross-attention
to the task text, and contact-aware self-attention (CASA) with the gate of each sample.

Token layout (P = tokens per latent frame, H = the action chunk):

    context  [third_person | wrist | left | right]  P each, clean    [state]  1
    targets  [third_person | wrist]  P each at t+H   [left | right]  P each at t+H   [state at t+H]  1
             [action]  H (linear) or P (one latent frame, Cosmos Policy's injection)

Tactile tokens (M = 1) are the left/right frames, context and target alike. `visual-wam` has no tactile
tokens at all. The model sees everything already normalised; `tactool.model.diffusion` wraps it with the
EDM preconditioning.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tactool.model.attention import casa_attention, resolve_backend
from tactool.model.config import WamConfig


@dataclass
class Targets:
    """The jointly denoised part, normalised: actions (B, H, A), camera latents (B, 2, C, h, w), tactile
    latents (B, 2, C, h, w) or None without tactile, state (B, S)."""

    action: Tensor
    image: Tensor
    tactile: Tensor | None
    state: Tensor

    def map(self, fn: Callable[[Tensor], Tensor]) -> Targets:
        return Targets(fn(self.action), fn(self.image), None if self.tactile is None else fn(self.tactile),
                       fn(self.state))

    def zip(self, other: Targets, fn: Callable[[Tensor, Tensor], Tensor]) -> Targets:
        """fn applied part by part to two Targets of the same layout."""
        tac = None if self.tactile is None or other.tactile is None else fn(self.tactile, other.tactile)
        return Targets(fn(self.action, other.action), fn(self.image, other.image), tac, fn(self.state, other.state))


@dataclass
class Context:
    """The clean conditioning: latents of every view at t (B, V, C, h, w), state (B, S), task index (B,),
    gate g_t (B,)."""

    latents: Tensor
    state: Tensor
    task: Tensor
    gate: Tensor


class ContextTokens(NamedTuple):
    tokens: Tensor  # (B, n_context, D): the context frames and the current state
    text: Tensor  # (B, K, D)
    pooled: Tensor  # (B, D)


def timestep_embedding(x: Tensor, dim: int) -> Tensor:
    """Sinusoidal features of a scalar per sample: (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=x.device, dtype=torch.float32) / half)
    args = x.float()[:, None] * freqs[None] * 1000.0 / 4.0  # c_noise = ln(sigma)/4 is O(1): spread it out
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    return F.pad(emb, (0, dim % 2)) if dim % 2 else emb


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.q_norm = nn.RMSNorm(dim // heads)  # QK-norm keeps logits bounded so the additive bias matters
        self.k_norm = nn.RMSNorm(dim // heads)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: Tensor, tactile: Tensor | None, gate: Tensor | None, alpha: float, backend: str) -> Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)  # (B, h, N, dh)
        y = casa_attention(self.q_norm(q), self.k_norm(k), v, tactile, gate, alpha, backend)
        return self.out(y.transpose(1, 2).reshape(b, n, d))


class CrossAttention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: Tensor, text: Tensor) -> Tensor:
        b, n, d = x.shape
        q = self.q(x).view(b, n, self.heads, -1).transpose(1, 2)  # (B, h, N, dh)
        k, v = self.kv(text).view(b, text.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)  # (B, h, K, dh)
        return self.out(F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """DiT block with adaLN-Zero: self-attention (CASA), cross-attention to the text, MLP."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.cross = CrossAttention(dim, heads)
        self.norm3 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, dim))
        self.ada = nn.Linear(dim, 6 * dim)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)

    def forward(self, x: Tensor, cond: Tensor, role: Tensor, text: Tensor, tactile: Tensor | None,
                gate: Tensor | None, alpha: float, backend: str) -> Tensor:
        # cond (B, 2, D): clean / noisy conditioning; role (N,) picks one per token
        mod = self.ada(F.silu(cond))[:, role]  # (B, N, 6D)
        s1, sc1, g1, s2, sc2, g2 = mod.chunk(6, dim=-1)
        x = x + g1 * self.attn(self.norm1(x) * (1 + sc1) + s1, tactile, gate, alpha, backend)
        x = x + self.cross(self.norm2(x), text)
        return x + g2 * self.mlp(self.norm3(x) * (1 + sc2) + s2)


class WamDiT(nn.Module):
    """F_theta of the world action model. `forward(noisy targets, c_noise, context) -> Targets`."""

    tactile_mask: Tensor  # (N,) bool, M of Eq. casa_logit
    text_table: Tensor  # (n_tasks, text_dim) sentence embeddings, when the text encoder is fixed
    role: Tensor  # (N,) 0 clean context, 1 noisy target

    def __init__(self, cfg: WamConfig, text_table: Tensor | None = None) -> None:
        super().__init__()
        if not cfg.ready:
            raise ValueError("the model config has no data shapes yet (WamConfig.with_data)")
        self.cfg = cfg
        c, h, w = cfg.latent_shape
        p, d = cfg.patch, cfg.dim
        self.grid = (h // p, w // p)
        self.frame_tokens = self.grid[0] * self.grid[1]
        self.patch_dim = c * p * p
        self.n_views = len(cfg.views)
        self.patch_in = nn.Linear(self.patch_dim, d)
        self.view_emb = nn.Parameter(torch.zeros(self.n_views + 1, d))  # + the injected action frame
        self.pos_emb = nn.Parameter(torch.zeros(self.frame_tokens, d))
        self.target_emb = nn.Parameter(torch.zeros(d))  # tells t from t+H for the same view
        self.state_in = nn.Linear(cfg.state_dim, d)
        linear = cfg.action_tokens == "linear"  # else the chunk goes through patch_in / patch_out
        self.action_in = nn.Linear(cfg.action_dim, d) if linear else None
        self.chunk_emb = nn.Parameter(torch.zeros(cfg.horizon, d)) if linear else None
        self.t_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.clean = nn.Parameter(torch.zeros(d))  # conditioning of the clean context tokens
        if text_table is not None:  # fixed sentence embeddings of the dataset's tasks
            self.register_buffer("text_table", text_table.float().clone())
            self.task_emb: nn.Embedding | None = None
        else:
            self.task_emb = nn.Embedding(cfg.n_tasks, cfg.text_dim)
        self.text_proj = nn.Linear(cfg.text_dim, cfg.text_tokens * d)
        self.text_norm = nn.LayerNorm(d)
        self.blocks = nn.ModuleList([Block(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth)])
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Linear(d, 2 * d)
        self.patch_out = nn.Linear(d, self.patch_dim)
        self.state_out = nn.Linear(d, cfg.state_dim)
        self.action_out = nn.Linear(d, cfg.action_dim) if linear else None
        for e in (self.pos_emb, self.view_emb, self.chunk_emb):
            if e is not None:
                nn.init.normal_(e, std=0.02)
        for m in (self.final_ada, self.patch_out, self.state_out, self.action_out):  # adaLN-Zero / DiT
            if m is not None:
                nn.init.zeros_(m.weight)
                nn.init.zeros_(m.bias)
        self._layout()

    # -- layout ----------------------------------------------------------------------------------------
    def _layout(self) -> None:
        """Static token slices, the tactile mask M and the role (0 clean, 1 noisy) of every token."""
        cfg, p_ = self.cfg, self.frame_tokens
        n_ctx = self.n_views * p_ + 1
        n_img = 2 * p_
        n_tac = 2 * p_ if cfg.tactile else 0
        n_act = p_ if cfg.action_tokens == "latent-frame" else cfg.horizon
        self.slices = {"context": slice(0, n_ctx), "image": slice(n_ctx, n_ctx + n_img),
                       "tactile": slice(n_ctx + n_img, n_ctx + n_img + n_tac),
                       "state": slice(n_ctx + n_img + n_tac, n_ctx + n_img + n_tac + 1)}
        start = self.slices["state"].stop
        self.slices["action"] = slice(start, start + n_act)
        self.n_tokens = start + n_act
        tactile = torch.zeros(self.n_tokens, dtype=torch.bool)
        if cfg.tactile:
            tactile[2 * p_: 4 * p_] = True  # context left/right
            tactile[self.slices["tactile"]] = True
        role = torch.ones(self.n_tokens, dtype=torch.long)
        role[self.slices["context"]] = 0
        self.register_buffer("tactile_mask", tactile, persistent=False)
        self.register_buffer("role", role, persistent=False)

    # -- patches -----------------------------------------------------------------------------------------
    def patchify(self, x: Tensor) -> Tensor:
        """(B, V, C, h, w) -> (B, V*P, C*p*p)."""
        b, v, c, h, w = x.shape
        p = self.cfg.patch
        x = x.view(b, v, c, h // p, p, w // p, p).permute(0, 1, 3, 5, 2, 4, 6)  # (B, V, gh, gw, C, p, p)
        return x.reshape(b, v * self.frame_tokens, self.patch_dim)

    def unpatchify(self, x: Tensor, views: int) -> Tensor:
        """(B, V*P, C*p*p) -> (B, V, C, h, w)."""
        b = x.shape[0]
        c, h, w = self.cfg.latent_shape
        p = self.cfg.patch
        gh, gw = self.grid
        x = x.view(b, views, gh, gw, c, p, p).permute(0, 1, 4, 2, 5, 3, 6)  # (B, V, C, gh, p, gw, p)
        return x.reshape(b, views, c, h, w)

    def _frames(self, latents: Tensor, view_ids: list[int], target: bool) -> Tensor:
        tok = self.patch_in(self.patchify(latents))  # (B, V*P, D)
        emb = (self.view_emb[view_ids][:, None, :] + self.pos_emb[None]).reshape(-1, self.cfg.dim)
        return tok + emb + (self.target_emb if target else 0.0)

    def _inject(self, action: Tensor) -> Tensor:
        """(B, H, A) -> (B, 1, C, h, w): the chunk flattened into one zero-padded latent frame."""
        b = action.shape[0]
        c, h, w = self.cfg.latent_shape
        flat = action.reshape(b, -1)
        if flat.shape[1] > c * h * w:
            raise ValueError(f"an action chunk of {flat.shape[1]} values does not fit a {c}x{h}x{w} latent frame; "
                             "use action_tokens='linear'")
        return F.pad(flat, (0, c * h * w - flat.shape[1])).view(b, 1, c, h, w)

    # -- forward -----------------------------------------------------------------------------------------
    def text_tokens(self, task: Tensor) -> Tensor:
        """Task indices (B,) into the model's table, or (with a fixed sentence-embedding table) text
        embeddings (B, text_dim) of tasks it was not trained on."""
        if task.is_floating_point():
            if self.task_emb is not None:
                raise ValueError("this model learned one embedding per task; it takes task indices only")
            table = task.to(self.text_table.dtype)
        else:
            table = self.task_emb(task) if self.task_emb is not None else self.text_table[task]
        return self.text_norm(self.text_proj(table).view(task.shape[0], self.cfg.text_tokens, self.cfg.dim))

    def embed_context(self, ctx: Context) -> ContextTokens:
        """The tokens that do not depend on the noise level: a sampler computes them once per sample."""
        if ctx.latents.shape[1] != self.n_views:
            raise ValueError(f"context has {ctx.latents.shape[1]} views, the model expects {self.n_views} "
                             f"({', '.join(self.cfg.views)})")
        tokens = torch.cat([self._frames(ctx.latents, list(range(self.n_views)), False),
                            self.state_in(ctx.state)[:, None]], dim=1)
        text = self.text_tokens(ctx.task)
        return ContextTokens(tokens, text, text.mean(dim=1))

    def embed(self, y: Targets, c_noise: Tensor, ctx: Context,
              pre: ContextTokens | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Tokens (B, N, D), conditioning (B, 2, D) and text tokens (B, K, D). `pre`: embed_context(ctx)."""
        cfg = self.cfg
        pre = pre if pre is not None else self.embed_context(ctx)
        parts = [pre.tokens, self._frames(y.image, [0, 1], True)]
        if cfg.tactile:
            if y.tactile is None:
                raise ValueError("this model predicts tactile latents: targets need a tactile part")
            parts.append(self._frames(y.tactile, [2, 3], True))
        parts.append(self.state_in(y.state)[:, None] + self.target_emb)
        if self.action_in is None or self.chunk_emb is None:
            parts.append(self._frames(self._inject(y.action), [self.n_views], True))
        else:
            parts.append(self.action_in(y.action) + self.chunk_emb[None, : y.action.shape[1]])
        x = torch.cat(parts, dim=1)  # (B, N, D)
        t = self.t_mlp(timestep_embedding(c_noise, cfg.dim))
        cond = torch.stack([self.clean.expand_as(t) + pre.pooled, t + pre.pooled], dim=1)  # (B, 2, D)
        return x, cond, pre.text

    def run_blocks(self, x: Tensor, cond: Tensor, text: Tensor, gate: Tensor,
                   blocks: range | None = None) -> Tensor:
        cfg = self.cfg
        backend = resolve_backend(cfg.backend if cfg.bias else "none", x.device, x.dtype, x.shape[1])
        tactile = self.tactile_mask[None].expand(x.shape[0], -1) if cfg.bias else None
        g = gate.to(x.dtype) if cfg.bias else None
        for i in blocks if blocks is not None else range(len(self.blocks)):
            x = self.blocks[i](x, cond, self.role, text, tactile, g, cfg.alpha, backend)
        return x

    def head(self, x: Tensor, cond: Tensor, action_len: int) -> Targets:
        cfg = self.cfg
        shift, scale = self.final_ada(F.silu(cond))[:, self.role].chunk(2, dim=-1)
        x = self.final_norm(x) * (1 + scale) + shift
        s = self.slices
        image = self.unpatchify(self.patch_out(x[:, s["image"]]), 2)
        tactile = self.unpatchify(self.patch_out(x[:, s["tactile"]]), 2) if cfg.tactile else None
        state = self.state_out(x[:, s["state"]])[:, 0]
        if self.action_out is None:
            frame = self.unpatchify(self.patch_out(x[:, s["action"]]), 1).reshape(x.shape[0], -1)
            action = frame[:, : action_len * cfg.action_dim].view(x.shape[0], action_len, cfg.action_dim)
        else:
            action = self.action_out(x[:, s["action"]])[:, :action_len]
        return Targets(action, image, tactile, state)

    def forward(self, y: Targets, c_noise: Tensor, ctx: Context) -> Targets:
        if y.action.shape[1] != self.cfg.horizon:
            raise ValueError(f"action chunk of {y.action.shape[1]} steps, the model's horizon is {self.cfg.horizon}")
        x, cond, text = self.embed(y, c_noise, ctx)
        return self.head(self.run_blocks(x, cond, text, ctx.gate), cond, y.action.shape[1])
