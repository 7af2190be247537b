"""Contact-aware self-attention: every backend against the written-out reference, and the bias's structure."""

from __future__ import annotations

import pytest
import torch

from tactool.model.attention import BACKENDS, casa_attention, casa_bias, resolve_backend

B, H, N, D = 3, 2, 37, 16
BIASED = [b for b in BACKENDS if b not in ("eager", "none")]


def _slow_flex(backends: list[str]) -> list[object]:
    """The backends as parameters, flex marked slow: it compiles its kernels on first use (half a minute to
    over a minute on a CPU)."""
    return [pytest.param(b, marks=pytest.mark.slow) if b == "flex" else b for b in backends]


def _inputs(seed: int, n: int = N, d: int = D) -> tuple[torch.Tensor, ...]:
    """q, k, v (requiring grad), a mask whose rows are random / all tactile / no tactile, a gate per sample."""
    gen = torch.Generator().manual_seed(seed)
    q, k, v = (torch.randn(B, H, n, d, generator=gen).requires_grad_() for _ in range(3))
    tactile = torch.rand(B, n, generator=gen) < 0.4
    tactile[0, 0], tactile[0, 1] = True, False  # row 0 holds both kinds whatever the draw
    tactile[1] = True
    tactile[2] = False
    gate = 0.15 + 0.85 * torch.rand(B, generator=gen)
    return q, k, v, tactile, gate


def _run(backend: str, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, tactile: torch.Tensor | None,
         gate: torch.Tensor | None, alpha: float, upstream: torch.Tensor) -> list[torch.Tensor]:
    for t in (q, k, v):
        t.grad = None
    out = casa_attention(q, k, v, tactile, gate, alpha=alpha, backend=backend)
    out.backward(upstream)
    assert q.grad is not None and k.grad is not None and v.grad is not None
    return [out.detach(), q.grad.clone(), k.grad.clone(), v.grad.clone()]


def _assert_matches_eager(backend: str, seed: int, n: int, d: int) -> None:
    q, k, v, tactile, gate = _inputs(seed, n, d)
    alpha = 0.0 if backend == "none" else 2.0
    upstream = torch.randn(B, H, n, d, generator=torch.Generator().manual_seed(seed + 100))
    ref = _run("eager", q, k, v, tactile, gate, alpha, upstream)
    got = _run(backend, q, k, v, tactile, gate, 2.0, upstream)  # 'none' ignores the bias itself
    for name, r, g in zip(("out", "dq", "dk", "dv"), ref, got, strict=True):
        assert g.shape == r.shape
        assert (g - r).abs().max().item() <= 1e-5, f"{backend} {name}"


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("backend", _slow_flex(list(BACKENDS[1:])))
def test_backend_matches_eager(backend: str, seed: int) -> None:
    _assert_matches_eager(backend, seed, N, D)


@pytest.mark.parametrize("backend", ["dense", "flashbias"])
def test_backend_matches_eager_head_dim_128(backend: str) -> None:
    _assert_matches_eager(backend, 7, 64, 128)


def test_reference_bias_changes_output() -> None:
    """Guards the comparisons above: with the bias on, the reference differs from plain attention."""
    q, k, v, tactile, gate = _inputs(0)
    with torch.no_grad():
        biased = casa_attention(q, k, v, tactile, gate, backend="eager")
        plain = casa_attention(q, k, v, None, None, backend="eager")
    assert (biased - plain).abs().max().item() > 1e-2


def test_casa_bias_entries() -> None:
    gen = torch.Generator().manual_seed(3)
    tactile = torch.rand(2, 9, generator=gen) < 0.5
    tactile[0, 0], tactile[0, 1] = True, False
    gate = torch.tensor([0.3, 0.9])
    bias = casa_bias(tactile, gate, alpha=2.0)
    assert bias.shape == (2, 1, 9, 9) and bias.dtype == torch.float32
    for b in range(2):
        for i in range(9):
            for j in range(9):
                want = 2.0 * gate[b].item() if (not tactile[b, i] and tactile[b, j]) else 0.0
                assert bias[b, 0, i, j].item() == pytest.approx(want), (b, i, j)
    assert casa_bias(tactile, gate, 2.0, torch.bfloat16).dtype == torch.bfloat16


@pytest.mark.parametrize("backend", _slow_flex(["eager", "dense", "flashbias", "flex"]))
def test_bias_moves_only_non_tactile_queries_onto_tactile_keys(backend: str) -> None:
    q, k, v, tactile, gate = _inputs(4)
    # v's first channel marks tactile keys, so that channel of the output is each query's attention mass on them
    v = v.detach().clone()
    v[..., 0] = tactile[:, None, :].float()
    with torch.no_grad():
        biased = casa_attention(q, k, v, tactile, gate, backend=backend)
        plain = casa_attention(q, k, v, tactile, gate, alpha=0.0, backend="eager")
    query_tactile = tactile[:, None, :].expand(B, H, N)
    diff = (biased - plain).abs().amax(dim=-1)  # (B, H, N)
    assert diff[query_tactile].max().item() <= 1e-6  # tactile queries: untouched
    assert diff[2].max().item() <= 1e-6  # no tactile keys in sample 2: nothing to bias
    mixed = ~query_tactile[0]  # sample 0 has tactile and non-tactile keys
    assert (biased[0, ..., 0][mixed] > plain[0, ..., 0][mixed] + 1e-3).all()


def test_gate_scales_bias_and_zero_alpha_is_no_bias() -> None:
    q, k, v, tactile, gate = _inputs(5)
    assert torch.allclose(casa_bias(tactile, 2 * gate, 1.5), 2 * casa_bias(tactile, gate, 1.5))
    assert torch.allclose(casa_bias(tactile, gate, 3.0), 1.5 * casa_bias(tactile, gate, 2.0))
    assert casa_bias(tactile, gate, 0.0).abs().max().item() == 0.0
    assert casa_bias(tactile, gate, 2.0)[0].amax().item() == pytest.approx(2.0 * gate[0].item())
    with torch.no_grad():
        plain = casa_attention(q, k, v, None, None, backend="eager")
        for backend in BACKENDS:
            zero = casa_attention(q, k, v, tactile, gate, alpha=0.0, backend=backend)
            assert (zero - plain).abs().max().item() <= 1e-5, backend
        # a zero gate on sample 0 removes its bias and only its bias
        gated = casa_attention(q, k, v, tactile, gate * torch.tensor([0.0, 1.0, 1.0]), backend="dense")
        biased = casa_attention(q, k, v, tactile, gate, backend="dense")
    assert (gated[0] - plain[0]).abs().max().item() <= 1e-5
    assert (gated[0] - biased[0]).abs().max().item() > 1e-2
    assert (gated[1:] - biased[1:]).abs().max().item() <= 1e-6


def test_resolve_backend() -> None:
    assert resolve_backend("auto", "cpu", torch.float32) in BACKENDS
    assert resolve_backend("auto", torch.device("cpu"), torch.float32, n_tokens=2352) in BACKENDS
    assert resolve_backend("auto", "cuda", torch.bfloat16) == "flashbias"
    for name in BACKENDS:
        assert resolve_backend(name, "cpu", torch.float32) == name
    with pytest.raises(ValueError, match="flashy") as err:
        resolve_backend("flashy", "cpu", torch.float32)
    for name in (*BACKENDS, "auto"):
        assert name in str(err.value)
    q, k, v, tactile, gate = _inputs(0)
    with pytest.raises(ValueError, match="unknown attention backend"):
        casa_attention(q, k, v, tactile, gate, backend="sparse")


def test_flashbias_rejects_negative_alpha_and_gate() -> None:
    q, k, v, tactile, gate = _inputs(0)
    with pytest.raises(ValueError, match="alpha >= 0"):
        casa_attention(q, k, v, tactile, gate, alpha=-1.0, backend="flashbias")
    with pytest.raises(ValueError, match="gate >= 0"):
        casa_attention(q, k, v, tactile, -gate, backend="flashbias")


def test_shape_and_dtype_checks() -> None:
    q, k, v, tactile, gate = _inputs(0)
    bad = [
        ((q, k[:, :, :-1], v, tactile, gate), "same shape"),
        ((q[0], k[0], v[0], tactile, gate), r"\(B, H, N, d\)"),
        ((q, k.double(), v, tactile, gate), "dtype"),
        ((q, k, v, tactile.float(), gate), "bool"),
        ((q, k, v, tactile[:, :-1], gate), "to match q"),
        ((q, k, v, tactile, gate[:-1]), "gate"),
        ((q, k, v, tactile, None), "together"),
    ]
    for args, message in bad:
        with pytest.raises(ValueError, match=message):
            casa_attention(*args, backend="dense")
