"""Inference: samplers, the diffusion-step cache, TactilePolicy with its online gate, tactool eval / infer
and the predictions in the viewer."""

from __future__ import annotations

import itertools
import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch.utils.data import default_collate

from tactool.model import checkpoint as ck
from tactool.model.cache_schedule import calibrate
from tactool.model.config import make_config
from tactool.model.data import WamDataset
from tactool.model.evaluate import EvalOptions, evaluate, load_eval_data, make_cache
from tactool.model.policy import ObservationError, TactilePolicy
from tactool.model.sample import SampleOptions, StepCache, karras_sigmas, noise_like, sample
from tactool.model.train import EncoderSpec, TrainOptions, to_model, train
from tests.helpers import run_tactool


@pytest.fixture(scope="module")
def run(small_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("inference") / "run"
    train(small_dataset, out, make_config("vt-wam-bias", text_encoder="learned"), EncoderSpec("pixels", side=16),
          TrainOptions(steps=30, batch=8, lr=1e-3, save_every=30))
    return out


@pytest.fixture(scope="module")
def batch(run: Path, small_dataset: Path) -> tuple[Any, Any]:
    r = ck.open_run(run)
    data = load_eval_data(r, small_dataset, [0, 1])
    ds = WamDataset(data, r.model_config.horizon)
    b = default_collate([ds[i] for i in range(0, len(ds), 25)])
    return ck.load_model(r), to_model(b, "cpu")[1]


class Counting:
    """Counts the model's block passes by wrapping run_blocks."""

    def __init__(self, model: Any) -> None:
        self.n = 0
        self.orig = model.net.run_blocks
        model.net.run_blocks = self

    def __call__(self, *a: Any, **kw: Any) -> Any:
        self.n += 1
        return self.orig(*a, **kw)


def test_karras_schedule() -> None:
    s = karras_sigmas(SampleOptions(steps=10))
    assert len(s) == 11 and s[0] == pytest.approx(80.0) and s[9] == pytest.approx(0.01) and s[10] == 0
    assert torch.all(s[1:] < s[:-1])


def test_uncached_sampler_is_euler_over_the_denoiser(batch: tuple[Any, Any]) -> None:
    """The sampler embeds the context once per sample; that must not change what the denoiser computes."""
    model, ctx = batch
    opts = SampleOptions(steps=4, seed=2)
    noise = noise_like(model, ctx.state.shape[0], torch.Generator().manual_seed(2))
    sig = karras_sigmas(opts).tolist()
    y = noise.map(lambda t: t * sig[0])
    with torch.no_grad():
        for s, s_next in itertools.pairwise(sig):
            d = model(y, torch.full((ctx.state.shape[0],), s), ctx)
            def euler(a: torch.Tensor, o: torch.Tensor, s: float = s, s_next: float = s_next) -> torch.Tensor:
                return a + (s_next - s) * (a - o) / s

            y = y.zip(d, euler)
    got = sample(model, ctx, opts, noise=noise)
    torch.testing.assert_close(got.action, y.action, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(got.image, y.image, rtol=1e-5, atol=1e-5)


def test_adaptive_threshold_zero_equals_no_cache(batch: tuple[Any, Any]) -> None:
    model, ctx = batch
    plain = sample(model, ctx, SampleOptions(seed=3))
    cache = StepCache("adaptive", threshold=0.0)
    cached = sample(model, ctx, SampleOptions(seed=3), cache)
    assert cache.block_runs == 10
    assert torch.equal(plain.action, cached.action) and torch.equal(plain.image, cached.image)


@pytest.mark.parametrize(("sampler", "calls"), [("euler", 10), ("heun", 19)])
def test_fixed_schedule_runs_exactly_the_planned_calls(batch: tuple[Any, Any], sampler: str, calls: int) -> None:
    model, ctx = batch
    counter = Counting(model)
    try:
        cache = StepCache.paper()
        sample(model, ctx, SampleOptions(sampler=sampler), cache)
        assert counter.n == 2 and cache.computed == [1, 3] and cache.calls == calls
        counter.n = 0
        sample(model, ctx, SampleOptions(sampler=sampler), StepCache())
        assert counter.n == calls
        counter.n = 0
        mask = [i % 3 == 0 for i in range(calls)]
        cache = StepCache("mask", mask=mask)
        sample(model, ctx, SampleOptions(sampler=sampler), cache)
        assert counter.n == sum(mask) and cache.computed == [i + 1 for i, m in enumerate(mask) if m]
        with pytest.raises(ValueError, match="mask has 3 entries"):
            sample(model, ctx, SampleOptions(sampler=sampler), StepCache("mask", mask=[True, False, False]))
    finally:
        model.net.run_blocks = counter.orig


def test_first_order_cache_extrapolates_the_residual(batch: tuple[Any, Any]) -> None:
    """order 1: a cached call adds the last residual plus its slope in c_noise from the last two full calls."""
    model, ctx = batch
    net = model.net
    ys = [noise_like(model, ctx.state.shape[0], torch.Generator().manual_seed(i)) for i in range(3)]
    us = [torch.full((ctx.state.shape[0],), u) for u in (1.0, 0.5, -0.25)]
    cache = StepCache("mask", mask=(True, True, False), order=1)
    with torch.no_grad():
        got = [cache.forward(net, y, u, ctx) for y, u in zip(ys, us, strict=True)][-1]
        res = []
        for y, u in zip(ys[:2], us[:2], strict=True):
            x, cond, text = net.embed(y, u, ctx)
            res.append(net.run_blocks(x, cond, text, ctx.gate) - x)
        x, cond, text = net.embed(ys[2], us[2], ctx)
        want = net.head(x + res[1] + (res[1] - res[0]) / (0.5 - 1.0) * (-0.25 - 0.5), cond, model.cfg.horizon)
        plain = StepCache("mask", mask=(True, True, False))
        reused = [plain.forward(net, y, u, ctx) for y, u in zip(ys, us, strict=True)][-1]
    assert cache.block_runs == 2 and cache.computed == [1, 2]
    torch.testing.assert_close(got.action, want.action, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(got.action, reused.action)
    with pytest.raises(ValueError, match="order"):
        StepCache(order=2)


def test_cache_is_reset_for_every_sample(batch: tuple[Any, Any]) -> None:
    model, ctx = batch
    cache = StepCache.paper()
    a = sample(model, ctx, SampleOptions(seed=1), cache)
    b = sample(model, ctx, SampleOptions(seed=1), cache)
    assert torch.equal(a.action, b.action) and cache.block_runs == 2
    c = sample(model, ctx, SampleOptions(seed=1), StepCache())
    assert not torch.equal(a.action, c.action)  # the cache does change the result a little
    assert (a.action - c.action).abs().max() < 0.5


def test_adaptive_skips_with_a_large_threshold(batch: tuple[Any, Any]) -> None:
    model, ctx = batch
    cache = StepCache("adaptive", threshold=1e9)
    sample(model, ctx, SampleOptions(), cache)
    assert cache.computed == [1]


def test_policy_online_gate_equals_the_dataset_gate(run: Path, lossless_dataset: Path) -> None:
    """Frames stored losslessly: the policy's gate, from its own tactile history, is the ingest gate."""
    from tactool.dataset.frames import episode_frames
    from tactool.dataset.reader import episodes_table, read_columns

    policy = TactilePolicy.from_run(run, sample_options=SampleOptions(steps=2))
    ep = episodes_table(lossless_dataset)[1]
    keys = ["observation.images.third_person", "observation.images.wrist", "observation.tactile.left",
            "observation.tactile.right"]
    streams = {k: episode_frames(lossless_dataset, k, ep) for k in keys}
    cols = read_columns(lossless_dataset, ["observation.state", "observation.contact.gate"], [1])
    task = str(ep["tasks"][0])
    recorded = cols["observation.contact.gate"].reshape(-1)
    n = int(np.argmax(recorded)) + 2  # up to the episode's strongest tactile change
    gates = []
    for t in range(n):
        obs = {k: next(s) for k, s in streams.items()} | {"observation.state": cols["observation.state"][t],
                                                          "task": task}
        p = policy.predict(obs)
        gates.append(p.gate)
        if t == 0:
            assert p.rho == 0.0 and p.action.shape == (20, 7) and p.future_image.shape == (2, 3, 16, 16)
            assert p.future_tactile is not None and p.future_state.shape == (14,)
            assert np.isfinite(p.action).all()
    assert np.allclose(gates, recorded[:n], atol=1e-6)
    assert max(gates) > 0.5  # the contact onset is in these frames
    policy.reset()
    obs = {k: next(s) for k, s in streams.items()} | {"observation.state": cols["observation.state"][n],
                                                      "task": task}
    assert policy.predict(obs).rho == 0.0


def test_policy_validates_observations(run: Path) -> None:
    policy = TactilePolicy.from_run(run, sample_options=SampleOptions(steps=1))
    frame = np.zeros((48, 64, 3), np.uint8)
    good = {"observation.images.third_person": frame, "observation.images.wrist": frame,
            "observation.tactile.left": frame, "observation.tactile.right": frame,
            "observation.state": np.zeros(14, np.float32), "task": policy.tasks[0]}
    assert policy.predict(good).action.shape == (20, 7)
    for change, msg in ((("observation.tactile.left", None), "observation.tactile.left"),
                        (("observation.images.wrist", frame.astype(np.float32)), "uint8"),
                        (("observation.state", np.zeros(13)), "14 finite values"),
                        (("observation.state", np.full(14, np.nan)), "14 finite values"),
                        (("task", "fly to the moon"), "not trained on")):
        bad = dict(good)
        if change[1] is None:
            del bad[change[0]]
        else:
            bad[change[0]] = change[1]
        with pytest.raises(ObservationError, match=msg):
            policy.predict(bad)


def _direct_mse(model: Any, data: Any, ds: WamDataset, picks: list[int], batch: int, opts: SampleOptions,
                cache: Any) -> tuple[float, float]:
    """Action MSE over the chunk and at step 1 of the samples at `picks`, computed here from the samples: batches
    of `batch`, the batch at b0 drawn with seed opts.seed + b0, the rotation as the rotation error's vector."""
    num = den = 0.0
    step1: list[float] = []
    for b0 in range(0, len(picks), batch):
        bt = default_collate([ds[i] for i in picks[b0:b0 + batch]])
        _, ctx, _ = to_model(bt, "cpu")
        y = sample(model, ctx, opts, cache(), noise_like(model, len(ctx.state),
                                                         torch.Generator().manual_seed(opts.seed + b0)))
        pred = data.norm.unaction(y.action.numpy()).astype(np.float64)
        true = data.norm.unaction(bt["action"].numpy()).astype(np.float64)
        sq = (pred - true) ** 2
        rot_err = Rotation.from_rotvec(true[..., 3:6].reshape(-1, 3)).inv() * Rotation.from_rotvec(
            pred[..., 3:6].reshape(-1, 3))
        sq[..., 3:6] = (rot_err.as_rotvec() ** 2).reshape(sq[..., 3:6].shape)
        m = bt["action_mask"].numpy()
        num += float((sq * m[..., None]).sum())
        den += float(m.sum()) * 7
        step1.extend(sq[:, 0].mean(axis=1).tolist())
    return num / den, float(np.mean(step1))


def test_eval_matches_a_direct_computation(run: Path, small_dataset: Path) -> None:
    res = evaluate(run, small_dataset, [2], EvalOptions(every=10, batch=4, latency_samples=1,
                                                        sample=SampleOptions(steps=3, seed=5)))
    r = ck.open_run(run)
    model = ck.load_model(r)
    data = load_eval_data(r, small_dataset, [2])
    ds = WamDataset(data, 20)
    picks = list(range(0, len(ds), 10))
    assert res["samples"] == len(picks) and res["episodes"] == [2] and res["episode_source"] == "given"

    direct, step1 = _direct_mse(model, data, ds, picks, 4, SampleOptions(steps=3, seed=5), StepCache)
    got = res["results"]["none"]
    assert got["action_mse"] == pytest.approx(direct, rel=1e-4)
    assert got["action_mse_step1"] == pytest.approx(step1, rel=1e-4)
    assert set(got["action_mse_per_dim"]) == set(data.action_names)
    assert res["results"]["paper"]["block_runs_per_chunk"] == 2 and got["block_runs_per_chunk"] == 3
    assert got["latency_ms"] > 0 and set(got["future_latent_mse"]) == {"image", "tactile", "state"}
    assert set(got["action_mse_by_phase"]) <= {"approach", "contact", "release"} and got["action_mse_by_phase"]


@pytest.mark.slow
def test_calibrated_cache_is_the_fewest_full_calls_within_tolerance(run: Path, small_dataset: Path) -> None:
    opts = SampleOptions(steps=4, seed=3)  # 4 denoiser calls: call 1 full, then 1 or 2 of calls 2..4
    cal = calibrate(run, small_dataset, [2, 3], tolerance=0.05, every=7, sample=opts)
    two = [f"{kind}:1/{c}" for c in (2, 3, 4) for kind in ("fixed", "taylor")]
    three = [f"{kind}:1/{a}/{b}" for a, b in ((2, 3), (2, 4), (3, 4)) for kind in ("fixed", "taylor")]
    specs = [spec for spec, _ in cal.tried]
    within = [t for t in cal.tried[:6] if t[1] <= 0.05]
    assert specs == (two if within else two + three)
    ok = within or [t for t in cal.tried[6:] if t[1] <= 0.05]
    assert cal.met == bool(ok)
    assert cal.chosen == min(ok or cal.tried, key=lambda t: t[1])[0]
    assert cal.episodes == [2, 3] and cal.best_per_size()[0] == min(cal.tried[:6], key=lambda t: t[1])

    # the errors, computed here on the same contexts (every 7th, one batch)
    r = ck.open_run(run)
    model, data = ck.load_model(r), load_eval_data(r, small_dataset, [2, 3])
    ds = WamDataset(data, r.model_config.horizon)
    picks = list(range(0, len(ds), 7))
    assert cal.contexts == len(picks)
    base = _direct_mse(model, data, ds, picks, len(picks), opts, StepCache)[0]
    assert cal.base_mse == pytest.approx(base, rel=1e-4)
    mse = _direct_mse(model, data, ds, picks, len(picks), opts, lambda: make_cache(cal.chosen))[0]
    assert dict(cal.tried)[cal.chosen] == pytest.approx(mse / base - 1, rel=1e-3, abs=1e-6)

    # from the command line: a loose tolerance stops at two full calls; no calibration episodes is refused
    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return run_tactool("calibrate-cache", str(run), str(small_dataset), *args)

    p = cli("--episodes", "2,3", "--steps", "4", "--seed", "3", "--every", "7", "--tolerance", "1000", "--json",
            "--quiet")
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert list(got["tried"]) == two and got["met"] and got["episodes"] == [2, 3]
    assert got["chosen"] == min(cal.tried[:6], key=lambda t: t[1])[0]
    assert got["tried"] == pytest.approx(dict(cal.tried[:6]), rel=1e-6)
    p = cli("--steps", "2")
    assert p.returncode == 1 and "no `calib` split" in p.stderr and "--episodes" in p.stderr, p.stderr


@pytest.mark.slow
def test_infer_and_view_predictions_cli(run: Path, small_dataset: Path, tmp_path: Path) -> None:
    p = run_tactool("infer", str(run), str(small_dataset), "--episode", "1", "--out", str(tmp_path / "inf"),
                    "--every", "4", "--steps", "2", "--json", "--quiet")
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    from tactool.model.infer import read_predictions

    meta, cols = read_predictions(tmp_path / "inf")
    assert meta["episode"] == 1 and len(cols["frame_index"]) == rep["frames"] and cols["frame_index"][:2] == [0, 4]
    assert len(cols["action_pred"][0]) == 20 * 7
    p = run_tactool("view", str(small_dataset), "-e", "1", "--predictions", str(tmp_path / "inf"), "--save",
                    str(tmp_path / "p.rrd"), "--no-diff", "--quiet")
    assert p.returncode == 0, p.stderr
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "p.rrd").stream().collect().stream():
        if not chunk.is_static:
            rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.to_record_batch().num_rows
    n = int(meta["frames"])
    assert rows.get("/plots/prediction_action", 0) >= n, rows
    assert rows.get("/plots/prediction_future_latent_mse", 0) >= n, rows
    p = run_tactool("view", str(small_dataset), "-e", "2", "--predictions", str(tmp_path / "inf"), "--save",
                    str(tmp_path / "q.rrd"), "--quiet")
    assert p.returncode == 1 and "episode 1, not 2" in p.stderr
    p = run_tactool("eval", str(run), str(small_dataset), "--episodes", "3", "--every", "20", "--steps", "2",
                    "--json", "--quiet")
    assert p.returncode == 0, p.stderr
    ev = json.loads(p.stdout)
    assert set(ev["results"]) == {"none", "paper"} and ev["episodes"] == [3]
