from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tactool.core.kinematics import Q_HOME, matrix_from_rotvec, panda_fk, pose_vector, rotation_from_matrix
from tactool.core.sync import (
    NS,
    SyncSettings,
    choose_times,
    hold,
    interpolate,
    interpolate_rotations,
    make_grid,
    nearest,
    unwrapped_rotvecs,
)


def test_grid_spans_common_interval() -> None:
    g = make_grid([NS // 10, 0], [2 * NS, 3 * NS], SyncSettings())
    assert g[0] == NS // 10
    assert g[-1] <= 2 * NS and 2 * NS - g[-1] < NS / 30
    assert np.all(np.diff(g) > 0)
    assert len(make_grid([5], [4], SyncSettings())) == 0
    # streams stamped on the grid's own (floored) instants keep their last frame
    for n in (2, 4, 117):
        last = (n - 1) * NS // 30
        assert len(make_grid([0], [last], SyncSettings())) == n
        assert len(make_grid([0], [last - 1], SyncSettings())) == n - 1


def test_nearest_counts_drops_duplicates_and_gaps() -> None:
    s = SyncSettings()
    grid = make_grid([0], [NS], s)
    t = grid.copy() + 1_000_000  # 1 ms late
    t = np.delete(t, [10, 11, 12])  # three dropped frames
    r = nearest(t, grid, s)
    assert r.dropped == 3
    assert r.duplicated >= 2  # frames 10..12 reuse neighbours
    assert [k for k, _ in r.gaps] == [10, 11, 12]  # each > 25 ms from its nearest frame
    assert np.abs(r.skew_ns).max() <= 67_000_000  # the middle of the hole is two periods away
    assert r.msg_index[0] == 0 and r.msg_index[-1] == len(t) - 1


def test_nearest_handles_out_of_order() -> None:
    s = SyncSettings()
    grid = make_grid([0], [NS // 3], s)
    t = grid.copy()
    t[[3, 4]] = t[[4, 3]]
    r = nearest(t, grid, s)
    assert r.out_of_order == 1
    assert r.msg_index[3] == 4 and r.msg_index[4] == 3


def test_choose_times() -> None:
    s = SyncSettings()
    log = np.arange(5, dtype=np.int64) * 33_000_000 + 10**18
    assert choose_times(log, log - 2_000_000, s).source == "header"
    zeros = log.copy()
    zeros[2] = 0
    assert choose_times(log, zeros, s).source == "log"
    assert choose_times(log, log - 10 * NS, s).source == "log"
    assert choose_times(log, log - 2_000_000, SyncSettings(stamp_policy="log")).source == "log"
    with pytest.raises(ValueError, match="unset"):
        choose_times(log, zeros, SyncSettings(stamp_policy="header"))


def test_interpolate_and_hold() -> None:
    t = np.array([0, 10, 20], dtype=np.int64)
    v = np.array([[0.0], [1.0], [3.0]])
    g = np.array([-5, 5, 15, 25], dtype=np.int64)
    np.testing.assert_allclose(interpolate(t, v, g)[:, 0], [0, 0.5, 2, 3])
    np.testing.assert_allclose(hold(t, v, g, np.array([-1.0]))[:, 0], [-1, 0, 1, 3])


def test_fk_home_and_rotations() -> None:
    t = panda_fk(Q_HOME)
    np.testing.assert_allclose(t[:3, 3], [0.3069, 0.0, 0.4869], atol=2e-4)
    v = pose_vector(t)
    assert v.shape == (6,)
    np.testing.assert_allclose(Rotation.from_rotvec(v[3:]).as_matrix(), t[:3, :3], atol=1e-12)
    rng = np.random.default_rng(0)
    rv = rng.normal(size=(20, 3))
    rv *= rng.uniform(0, np.pi, (20, 1)) / np.linalg.norm(rv, axis=1, keepdims=True)
    mats = np.stack([matrix_from_rotvec(x) for x in rv])
    np.testing.assert_allclose(mats, Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    rot = rotation_from_matrix(mats)
    np.testing.assert_allclose(rot.as_matrix(), mats, atol=1e-9)
    # scalar-last, the hemisphere of w >= 0
    np.testing.assert_allclose(rot.as_quat(), Rotation.from_rotvec(rv).as_quat(canonical=True), atol=1e-9)


def test_slerp_midpoint_hold_and_short_way() -> None:
    rot = Rotation.from_rotvec([[0, 0, 0.0], [0, 0, 1.0]])
    out = unwrapped_rotvecs(interpolate_rotations(np.array([0, 10]), rot, np.array([-5, 5, 10, 15])))
    np.testing.assert_allclose(out, np.array([[0, 0, 0], [0, 0, 0.5], [0, 0, 1], [0, 0, 1]]), atol=1e-12)
    # the same rotations from quaternions of opposite signs (x, y, z, w): slerp still takes the short way
    q = Rotation.from_quat([[0, 0, 0, 1.0], -Rotation.from_rotvec([0, 0, 1.0]).as_quat()])
    mid = interpolate_rotations(np.array([0, 10]), q, np.array([5]))
    np.testing.assert_allclose(mid.as_rotvec()[0], [0, 0, 0.5], atol=1e-12)
    # unsorted times; a repeated stamp starts its segment from the later sample
    t = np.array([20, 0, 10, 10])
    r = Rotation.from_rotvec([[0, 0, 0.4], [0, 0, 0.0], [0, 0, 0.1], [0, 0, 0.2]])
    got = interpolate_rotations(t, r, np.array([5, 10, 15])).as_rotvec()[:, 2]
    np.testing.assert_allclose(got, [0.05, 0.2, 0.3], atol=1e-12)
    one = interpolate_rotations(np.array([3]), r[:1], np.array([0, 5]))
    np.testing.assert_allclose(one.as_rotvec(), [[0, 0, 0.4]] * 2, atol=1e-12)


def test_unwrap_near_pi() -> None:
    # rotations about x near pi: the unwrapped vectors stay continuous instead of flipping sign
    angles = np.linspace(np.pi - 0.05, np.pi + 0.05, 11)
    rv = unwrapped_rotvecs(rotation_from_matrix(np.stack([matrix_from_rotvec([a, 0, 0]) for a in angles])))
    assert np.abs(np.diff(rv, axis=0)).max() < 0.02
    np.testing.assert_allclose(rv[:, 0], angles, atol=1e-9)
    # the identity has no axis: the next vector is taken as it comes
    rv = unwrapped_rotvecs(Rotation.from_rotvec([[0, 0, 0.0], [0, 0, 3.0], [0, 0, -3.0]]))
    np.testing.assert_allclose(rv[:, 2], [0.0, 3.0, 2 * np.pi - 3.0], atol=1e-12)
