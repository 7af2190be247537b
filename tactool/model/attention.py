"""Contact-aware self-attention (CASA, Dream-Tac Eq. casa_logit) with interchangeable backends.

    logit_ij = q_i . k_j / sqrt(d) + alpha * g * (1 - M_i) * M_j

M marks tactile tokens and g is the per-sample contact gate, so only non-tactile queries attending to tactile
keys get the bias. Every backend computes the same logits; they differ in how the bias reaches the kernel:

  eager      written-out softmax(q k^T / sqrt(d) + bias) v: the reference the others are tested against;
  none       plain SDPA with no bias (the tactile-tokens-without-bias ablation);
  dense      the (B, 1, N, N) bias as SDPA's attn_mask;
  flashbias  the rank-one bias folded into an extra q/k channel (the paper's FlashBias appendix);
  flex       flex_attention with a score_mod, compiled on first use.

The gate is data-derived (frame-to-frame tactile change), so it is treated as a constant: no backend
propagates a gradient into it or into the mask.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.nn.attention.flex_attention import flex_attention

BACKENDS: tuple[str, ...] = ("eager", "none", "dense", "flashbias", "flex")

# FlashBias pads q~/k~/v to this multiple: q/k at d+1 (129 for d=128) against v at d takes SDPA off its fused
# kernel (CPU forward 1.55x slower than padded, benchmarks/attention.py); d+8 everywhere keeps it there, and
# zero channels leave logits and outputs unchanged.
_PAD_MULTIPLE = 8

# Per-sample dense bias size (N * N elements) above which 'auto' on CPU prefers flashbias, which never
# materialises the bias: 2**26 elements is 256 MiB in fp32 (N > 8192), against 5.5M at the Dream-Tac N=2352.
_DENSE_MAX_ELEMENTS = 1 << 26


def casa_bias(tactile: Tensor, gate: Tensor, alpha: float, dtype: torch.dtype | None = None) -> Tensor:
    """(B, N) bool, (B,) float -> (B, 1, N, N) additive bias alpha*g*(1-M_i)*M_j."""
    _check_mask_gate(tactile, gate)
    scaled = (alpha * gate.detach()).to(dtype or gate.dtype)
    hit = ~tactile[:, None, :, None] & tactile[:, None, None, :]  # non-tactile query i, tactile key j
    return torch.where(hit, scaled[:, None, None, None], torch.zeros((), dtype=scaled.dtype, device=scaled.device))


def resolve_backend(backend: str, device: torch.device | str, dtype: torch.dtype, n_tokens: int | None = None) -> str:
    """'auto' -> a concrete backend for this device/dtype; anything else validated (ValueError naming the choices)."""
    if backend != "auto":
        if backend not in BACKENDS:
            raise ValueError(f"unknown attention backend {backend!r}; choose one of {', '.join(('auto', *BACKENDS))}")
        return backend
    if torch.device(device).type == "cuda":
        # A dense attn_mask rules out SDPA's flash kernel (it falls back to mem-efficient and reads an N x N
        # bias); the padded low-rank form keeps flash at head dim d+8 (136 for d=128, within flash's 256).
        # Not measured in this repository: benchmarks/attention.py --device cuda measures it.
        return "flashbias"
    # CPU, benchmarks/attention.py at the Dream-Tac size (1 x 16 heads x 2352 tokens x 128, 2 cores), median
    # time as a ratio to SDPA without bias (603 ms forward, 4362 ms forward+backward in fp32):
    #   fp32 forward           dense 1.05, flashbias 1.09, flashbias unpadded 1.69, flex 3.34, eager 1.80
    #   fp32 forward+backward  dense 1.03, flashbias 1.09, flashbias unpadded 1.07, flex 1.95, eager 1.09
    #   bf16 forward           dense 1.02, flashbias 1.10, flashbias unpadded 1.79, flex 4.91, eager 1.70
    # The CPU flash kernel takes an attn_mask at little cost, while flashbias pays for 8 more channels in
    # q k^T and in P v; so dense, unless the bias itself would be large.
    if n_tokens is not None and n_tokens * n_tokens > _DENSE_MAX_ELEMENTS:
        return "flashbias"
    return "dense"


def casa_attention(q: Tensor, k: Tensor, v: Tensor, tactile: Tensor | None, gate: Tensor | None,
                   alpha: float = 2.0, backend: str = "auto") -> Tensor:
    """q, k, v: (B, H, N, d). tactile (B, N) bool, gate (B,) float. Returns (B, H, N, d).
    When tactile or gate is None, or alpha == 0, or backend == 'none': plain SDPA, no bias.
    'eager' is the exception: it always runs the written-out reference, with or without the bias."""
    _check_qkv(q, k, v)
    if (tactile is None) != (gate is None):
        raise ValueError("tactile and gate must be given together (or both None for no bias)")
    if tactile is not None and gate is not None:
        _check_mask_gate(tactile, gate, batch=q.shape[0], n_tokens=q.shape[2], device=q.device)
    name = resolve_backend(backend, q.device, q.dtype, q.shape[2])
    if tactile is None or gate is None or alpha == 0:
        return _eager(q, k, v, None) if name == "eager" else F.scaled_dot_product_attention(q, k, v)
    if name == "eager":
        return _eager(q, k, v, casa_bias(tactile, gate, alpha))
    if name == "none":
        return F.scaled_dot_product_attention(q, k, v)
    if name == "dense":
        return F.scaled_dot_product_attention(q, k, v, attn_mask=casa_bias(tactile, gate, alpha, q.dtype))
    if name == "flashbias":
        return _flashbias(q, k, v, tactile, gate, alpha)
    return _flex(q, k, v, tactile, gate, alpha)


def _check_qkv(q: Tensor, k: Tensor, v: Tensor) -> None:
    if q.dim() != 4:
        raise ValueError(f"q must be (B, H, N, d), got shape {tuple(q.shape)}")
    if k.shape != q.shape or v.shape != q.shape:
        raise ValueError(f"q, k, v must have the same shape, got {tuple(q.shape)}, {tuple(k.shape)}, {tuple(v.shape)}")
    if not q.dtype.is_floating_point or k.dtype != q.dtype or v.dtype != q.dtype:
        raise ValueError(f"q, k, v must share one floating dtype, got {q.dtype}, {k.dtype}, {v.dtype}")
    if k.device != q.device or v.device != q.device:
        raise ValueError(f"q, k, v must be on one device, got {q.device}, {k.device}, {v.device}")


def _check_mask_gate(tactile: Tensor, gate: Tensor, batch: int | None = None, n_tokens: int | None = None,
                     device: torch.device | None = None) -> None:
    if tactile.dtype != torch.bool or tactile.dim() != 2:
        raise ValueError(f"tactile must be a (B, N) bool mask, got {tactile.dtype} of shape {tuple(tactile.shape)}")
    if not gate.dtype.is_floating_point or gate.shape != (tactile.shape[0],):
        raise ValueError(f"gate must be a (B,) float tensor with B={tactile.shape[0]}, "
                         f"got {gate.dtype} of shape {tuple(gate.shape)}")
    if batch is not None and tuple(tactile.shape) != (batch, n_tokens):
        raise ValueError(f"tactile must be (B, N) = ({batch}, {n_tokens}) to match q, got {tuple(tactile.shape)}")
    if device is not None and (tactile.device != device or gate.device != device):
        raise ValueError(f"tactile and gate must be on {device}, got {tactile.device} and {gate.device}")


def _eager(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None) -> Tensor:
    acc = torch.promote_types(q.dtype, torch.float32)  # bf16/fp16 softmax in fp32; fp64 stays fp64
    logits = (q.to(acc) @ k.to(acc).transpose(-2, -1)) / math.sqrt(q.shape[-1])
    if bias is not None:
        logits = logits + bias.to(acc)
    return (logits.softmax(dim=-1) @ v.to(acc)).to(q.dtype)


def _flashbias(q: Tensor, k: Tensor, v: Tensor, tactile: Tensor, gate: Tensor, alpha: float) -> Tensor:
    if alpha < 0:
        raise ValueError(f"flashbias needs alpha >= 0 (it takes sqrt(alpha * gate)), got {alpha}")
    # Checking the gate's values syncs the host with the device, once per layer; on accelerators that would
    # stall training, so there a negative gate shows up as NaN (sqrt) instead of an error.
    if gate.device.type == "cpu" and bool((gate < 0).any()):
        raise ValueError(f"flashbias needs gate >= 0 (it takes sqrt(alpha * gate)), got min {gate.min().item()}")
    b, h, n, d = q.shape
    root = torch.sqrt(alpha * gate.detach().to(torch.float32))[:, None]  # (B, 1)
    u = (root * ~tactile).to(q.dtype)[:, None, :, None].expand(b, h, n, 1)  # query side: non-tactile rows
    w = (root * tactile).to(q.dtype)[:, None, :, None].expand(b, h, n, 1)  # key side: tactile columns
    width = -(-(d + 1) // _PAD_MULTIPLE) * _PAD_MULTIPLE
    zeros = q.new_zeros(b, h, n, width - d - 1)
    qt = torch.cat([q / math.sqrt(d), u, zeros], dim=-1)
    kt = torch.cat([k, w, zeros], dim=-1)
    vt = F.pad(v, (0, width - d))
    return F.scaled_dot_product_attention(qt, kt, vt, scale=1.0)[..., :d]


def _flex_body(q: Tensor, k: Tensor, v: Tensor, tactile: Tensor, scaled_gate: Tensor) -> Tensor:
    # alpha arrives folded into scaled_gate, a tensor: a Python float would be specialised into the graph
    # and every new alpha would recompile.
    def score_mod(score: Tensor, b: Tensor, h: Tensor, q_idx: Tensor, kv_idx: Tensor) -> Tensor:
        hit = ~tactile[b, q_idx] & tactile[b, kv_idx]
        return torch.where(hit, score + scaled_gate[b].to(score.dtype), score)

    out = flex_attention(q, k, v, score_mod=score_mod)
    assert isinstance(out, Tensor)  # no lse or aux requested
    return out


@functools.cache
def _compiled_flex() -> Callable[..., Tensor]:
    # Uncompiled flex_attention warns that it materialises the full score matrix and runs unfused, so it is
    # always compiled; the first call of each shape compiles (7-30 s on CPU). Static shapes because in torch
    # 2.11 the CPU flex template emits C++ that does not compile for a second dynamic-shape graph (undeclared
    # cur_kvSplitSize<n>); past dynamo's recompile limit (8 shapes) calls fall back to uncompiled flex.
    return torch.compile(_flex_body, dynamic=False)


class _FlexForwardDenseBackward(torch.autograd.Function):
    """CPU flex: PyTorch 2.11 has no CPU flex backward (eager or compiled; it raises NotImplementedError
    whenever q, k or v requires grad), so the forward runs the compiled flex kernel on detached inputs and the
    backward recomputes the same logits through dense-bias SDPA, whose gradients are exact."""

    @staticmethod
    def forward(ctx: Any, q: Tensor, k: Tensor, v: Tensor, tactile: Tensor, scaled_gate: Tensor) -> Tensor:
        ctx.save_for_backward(q, k, v, tactile, scaled_gate)
        return _compiled_flex()(q.detach(), k.detach(), v.detach(), tactile, scaled_gate)

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        q, k, v, tactile, scaled_gate = ctx.saved_tensors
        with torch.enable_grad():
            q, k, v = (t.detach().requires_grad_() for t in (q, k, v))
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=casa_bias(tactile, scaled_gate, 1.0, q.dtype))
            grads = torch.autograd.grad(out, (q, k, v), grad_out)
        return (*grads, None, None)


def _flex(q: Tensor, k: Tensor, v: Tensor, tactile: Tensor, gate: Tensor, alpha: float) -> Tensor:
    scaled_gate = (alpha * gate.detach()).to(torch.float32)
    if q.device.type == "cpu":
        # Always through the Function, so the compiled kernel always runs with grad off: one graph per shape
        # instead of one per grad mode.
        out = _FlexForwardDenseBackward.apply(q, k, v, tactile, scaled_gate)
        assert isinstance(out, Tensor)
        return out
    return _compiled_flex()(q, k, v, tactile, scaled_gate)
