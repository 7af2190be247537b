from __future__ import annotations

import numpy as np
import pytest

from tactool.core.gate import GateParams, GateState, deltas, frame_delta, gate, rho_from_deltas


def _ref_delta(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(b.astype(np.int16) - a.astype(np.int16)).mean() / 255.0)


def test_frame_delta_matches_int16_reference() -> None:
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (70, 40, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (70, 40, 3), dtype=np.uint8)
    assert frame_delta(a, b) == pytest.approx(_ref_delta(a, b), rel=1e-12)
    assert frame_delta(a, a) == 0.0
    full = np.full_like(a, 255)
    assert frame_delta(np.zeros_like(a), full) == pytest.approx(1.0)


def test_gate_known_values() -> None:
    p = GateParams()
    assert gate(0.002)[()] == pytest.approx(0.15 + 0.85 * 0.5)
    assert gate(1.0)[()] == pytest.approx(1.0)
    assert gate(0.0)[()] == pytest.approx(0.15 + 0.85 / (1 + np.exp(8 / 1.001)))
    # clipping at z = +-30 keeps the extremes finite and bounded
    assert gate(-10.0)[()] == pytest.approx(p.g_min + (p.g_max - p.g_min) / (1 + np.exp(30)))
    r = np.linspace(0, 0.02, 200)
    g = gate(r)
    assert np.all(np.diff(g) >= 0) and g.min() >= p.g_min and g.max() <= p.g_max


def test_gate_state_online_equals_batch() -> None:
    rng = np.random.default_rng(1)
    left = rng.integers(0, 256, (6, 20, 10, 3), dtype=np.uint8)
    right = rng.integers(100, 110, (6, 20, 10, 3), dtype=np.uint8)
    st = GateState()
    out = np.array([st.step(left[t], right[t]) for t in range(6)])
    rho = rho_from_deltas(deltas(left), deltas(right))
    assert out[0, 2] == 0.0  # rho_0 = 0
    np.testing.assert_allclose(out[:, 2], rho, rtol=1e-12)
    np.testing.assert_allclose(out[:, 3], gate(rho), rtol=1e-12)


def test_gate_state_resize_and_missing_side() -> None:
    rng = np.random.default_rng(2)
    a = rng.integers(0, 256, (700, 400, 3), dtype=np.uint8)
    st = GateState(resize=224)
    st.step(a, None)
    dl, dr, rho, _ = st.step(a[::-1].copy(), None)
    assert dr == 0.0 and rho == dl > 0


def test_frame_delta_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="shape"):
        frame_delta(np.zeros((2, 2, 3), np.uint8), np.zeros((3, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        frame_delta(np.zeros((2, 2, 3), np.float32), np.zeros((2, 2, 3), np.float32))
