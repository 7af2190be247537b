"""Contact-aware self-attention (CASA) backends at the Dream-Tac size, in one run.

Times tactool.model.attention's backends on one self-attention call of (batch, heads, tokens, dim) =
(1, 16, 2352, 128) by default, with the last quarter of the tokens tactile and a gate of 0.6:

  - none:              SDPA without bias, the baseline every ratio is taken against;
  - dense:             the (B, 1, N, N) bias as SDPA's attn_mask;
  - flashbias:         the rank-one bias as an extra q/k channel, q~, k~ and v zero-padded to d+8;
  - flashbias-concat:  the same channel concatenated to q and k only (head dim d+1, v left at d), as the
                       FlashBias appendix reads; kept here as the baseline the padding is measured against;
  - flex:              flex_attention with a score_mod (compiled once, before the clock starts);
  - eager:             the written-out softmax(q k^T / sqrt(d) + bias) v reference;
  - auto:              whatever resolve_backend('auto', ...) picks for the device and dtype (printed).

Forward only under no_grad by default; `--backward` times forward + backward of a random upstream gradient,
as in training. Every backend is warmed up first, then the repeats run round-robin across backends, so load
from other processes lands on all of them alike; the table gives the median ms, the ratio to 'none', and the
largest output difference from eager (with the bias; 'none' against eager without it). On cuda each call is
bracketed by torch.cuda.synchronize. Target (printed, not asserted): auto within 1.15x of 'none' on CPU.

usage: python benchmarks/attention.py [--device cpu|cuda] [--dtype fp32|bf16|fp16] [--tokens 2352] [--heads 16]
                                      [--dim 128] [--batch 1] [--repeats 5] [--backward]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from tactool.model.attention import casa_attention, resolve_backend

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
TARGET = 1.15


def _flashbias_concat(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, tactile: torch.Tensor,
                      gate: torch.Tensor, alpha: float) -> torch.Tensor:
    """The unpadded FlashBias form: one extra channel on q and k, v untouched."""
    d = q.shape[-1]
    root = torch.sqrt(alpha * gate.float())[:, None]
    u = (root * ~tactile).to(q.dtype)[:, None, :, None].expand(*q.shape[:3], 1)
    w = (root * tactile).to(q.dtype)[:, None, :, None].expand(*q.shape[:3], 1)
    return F.scaled_dot_product_attention(torch.cat([q / math.sqrt(d), u], -1), torch.cat([k, w], -1), v, scale=1.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--dtype", choices=tuple(DTYPES), default=None, help="default fp32 on cpu, bf16 on cuda")
    ap.add_argument("--tokens", type=int, default=2352)
    ap.add_argument("--heads", type=int, default=16)
    ap.add_argument("--dim", type=int, default=128)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per backend (median reported)")
    ap.add_argument("--alpha", type=float, default=2.0)
    ap.add_argument("--backward", action="store_true", help="time forward + backward, as in training")
    args = ap.parse_args()
    device = torch.device(args.device)
    dtype = DTYPES[args.dtype or ("bf16" if device.type == "cuda" else "fp32")]
    b, h, n, d = args.batch, args.heads, args.tokens, args.dim

    gen = torch.Generator().manual_seed(0)
    q, k, v, upstream = (torch.randn(b, h, n, d, generator=gen).to(device, dtype) for _ in range(4))
    for t in (q, k, v):
        t.requires_grad_(args.backward)
    tactile = torch.zeros(b, n, dtype=torch.bool, device=device)
    tactile[:, n - n // 4:] = True
    gate = torch.full((b,), 0.6, device=device)
    alpha = args.alpha
    auto = resolve_backend("auto", device, dtype, n)

    def backend(name: str) -> Callable[[], torch.Tensor]:
        return lambda: casa_attention(q, k, v, tactile, gate, alpha, backend=name)

    calls: dict[str, Callable[[], torch.Tensor]] = {name: backend(name) for name in ("none", "dense", "flashbias")}
    calls["flashbias-concat"] = lambda: _flashbias_concat(q, k, v, tactile, gate, alpha)
    calls |= {name: backend(name) for name in ("flex", "eager", "auto")}

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    def step(fn: Callable[[], torch.Tensor]) -> torch.Tensor:
        if not args.backward:
            with torch.no_grad():
                return fn()
        for t in (q, k, v):
            t.grad = None
        out = fn()
        out.backward(upstream)
        return out.detach()

    with torch.no_grad():
        ref = casa_attention(q, k, v, tactile, gate, alpha, backend="eager")
        ref_plain = casa_attention(q, k, v, None, None, backend="eager")
    diffs: dict[str, float] = {}
    t0 = time.perf_counter()
    for name, fn in calls.items():  # warm-up: allocations, and flex's compile
        out = step(fn)
        diffs[name] = ((ref_plain if name == "none" else ref).float() - out.float()).abs().max().item()
    sync()
    warm_s = time.perf_counter() - t0
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(args.repeats):
        for name, fn in calls.items():
            sync()
            t0 = time.perf_counter()
            step(fn)
            sync()
            times[name].append((time.perf_counter() - t0) * 1e3)

    where = torch.cuda.get_device_name(device) if device.type == "cuda" else (
        f"cpu, {torch.get_num_threads()} torch threads ({os.cpu_count()} cores)")
    print(f"CASA attention {'forward+backward' if args.backward else 'forward'}: batch {b}, {h} heads x {d}, "
          f"{n} tokens ({n // 4} tactile), {str(dtype).removeprefix('torch.')}, {where}, torch {torch.__version__}")
    print(f"median of {args.repeats} (warm-up incl. flex compile {warm_s:.1f} s); auto picks '{auto}'")
    base = statistics.median(times["none"])
    print(f"  {'backend':17s} {'ms':>9s} {'x none':>7s} {'max|diff| vs eager':>19s}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"  {name:17s} {med:9.1f} {med / base:7.2f} {diffs[name]:19.2e}")
    ratio = statistics.median(times["auto"]) / base
    if device.type == "cpu":
        verdict = "met" if ratio <= TARGET else "MISSED"
        print(f"target: auto within {TARGET:.2f}x of 'none' on CPU: {ratio:.2f}x, {verdict}")


if __name__ == "__main__":
    main()
