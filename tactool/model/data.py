"""Training samples from a tactool LeRobot dataset, served from latents held in memory.

Every image stream is encoded once per dataset and encoder through the latent cache (tactool.latent), so
the training loop never decodes video. At frame t a sample holds the context (latents of both cameras and,
with tactile, both fingertips; observation.state; the task; g_t from observation.contact.gate) and the
targets: the action chunk a_t..a_{t+H-1} (padded with the last action and masked past the episode end),
the latents and the state at t+H (the last frame where t+H is past the end).

State and action are normalised to zero mean and unit variance with the dataset's meta/stats.json (the
end-effector rotation relative to the mean orientation first, see Normalizer); latents per view and channel
with statistics of the training episodes. Both are stored with the model.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from tactool.errors import DatasetError
from tactool.model.config import WamConfig

F32 = npt.NDArray[np.float32]

VIEW_KEYS: dict[str, str] = {"third_person": "observation.images.third_person", "wrist": "observation.images.wrist",
                             "left": "observation.tactile.left", "right": "observation.tactile.right"}
STATE, ACTION, GATE = "observation.state", "action", "observation.contact.gate"
MIN_STD = 1e-3  # a constant dimension (a gripper never used) must not blow up


def dataset_schema(root: Path, views: Sequence[str]) -> dict[str, Any]:
    """What a model trained on this dataset depends on: fps, the features it reads (dtype, shape, names)
    and the tasks. A run refuses a dataset whose schema differs."""
    from tactool.dataset.reader import info, manifest, tasks

    inf = info(root)
    feats = inf.get("features", {})
    keys = [VIEW_KEYS[v] for v in views] + [STATE, ACTION]
    missing = [k for k in keys if k not in feats]
    if missing:
        raise DatasetError(f"{root}: the model needs feature {', '.join(missing)}")
    out = {k: {"dtype": feats[k].get("dtype"), "shape": list(feats[k].get("shape") or []),
               "names": feats[k].get("names")} for k in keys}
    for k in (VIEW_KEYS[v] for v in views):  # image sizes do not matter: every frame is resized
        out[k] = {"dtype": "image", "shape": [3], "names": None}
    gate = (manifest(root) or {}).get("gate") or {}
    return {"fps": inf.get("fps"), "features": out, "tasks": tasks(root),
            "gate": {"params": gate.get("params", {}), "resolution": gate.get("resolution", "raw")}}


def schema_differences(trained: dict[str, Any], got: dict[str, Any]) -> list[str]:
    diffs: list[str] = []
    if trained.get("fps") != got.get("fps"):
        diffs.append(f"fps {got.get('fps')} (trained on {trained.get('fps')})")
    tf, gf = trained.get("features", {}), got.get("features", {})
    for k in tf:
        if k not in gf:
            diffs.append(f"no feature {k}")
        elif tf[k] != gf[k]:
            diffs.append(f"{k} is {gf[k]['dtype']} {gf[k]['shape']} {gf[k]['names']} (trained on "
                         f"{tf[k]['dtype']} {tf[k]['shape']} {tf[k]['names']})")
    unknown = [t for t in got.get("tasks", []) if t not in trained.get("tasks", [])]
    if unknown:
        diffs.append(f"tasks not seen in training: {', '.join(map(repr, unknown))}")
    return diffs


def check_schema(trained: dict[str, Any], got: dict[str, Any], root: Path | str, what: str) -> None:
    diffs = schema_differences(trained, got)
    if diffs:
        raise DatasetError(f"{root}: does not match the dataset {what} was trained on: " + "; ".join(diffs))


ROTATION_NAMES = ("ee_rx", "ee_ry", "ee_rz")  # a rotation vector among state / action names


def rotation_start(names: Sequence[str]) -> int | None:
    """Where the end-effector rotation vector starts in `names`, None if it is not there."""
    names = list(names)
    for i in range(len(names) - 2):
        if tuple(names[i:i + 3]) == ROTATION_NAMES:
            return i
    return None


@dataclass
class Normalizer:
    """Zero mean, unit variance. The end-effector rotation vector is first expressed relative to a reference
    orientation (the mean of the training states): a Panda pointing down sits near a rotation of pi, where
    the rotation vector's sign flips between equal poses, so raw components are bimodal and cannot be
    regressed. Relative to the reference they are small and continuous; unaction maps them back."""

    state_mean: F32
    state_std: F32
    action_mean: F32
    action_std: F32
    latent_mean: F32  # (V, C)
    latent_std: F32
    rot_ref: F32 | None = None  # reference orientation, a rotation vector
    state_rot: int | None = None  # index of ee_rx in the state / the action
    action_rot: int | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: np.asarray(getattr(self, k)).tolist() for k in
                               ("state_mean", "state_std", "action_mean", "action_std", "latent_mean", "latent_std")}
        if self.rot_ref is not None:
            out.update(rot_ref=np.asarray(self.rot_ref).tolist(), state_rot=self.state_rot, action_rot=self.action_rot)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalizer:
        def arr(k: str) -> F32:
            return np.asarray(d[k], np.float32)

        def idx(k: str) -> int | None:
            return None if d.get(k) is None else int(d[k])

        return cls(arr("state_mean"), arr("state_std"), arr("action_mean"), arr("action_std"), arr("latent_mean"),
                   arr("latent_std"), None if d.get("rot_ref") is None else arr("rot_ref"), idx("state_rot"),
                   idx("action_rot"))

    def _relative(self, x: npt.ArrayLike, at: int | None) -> npt.NDArray[np.float64]:
        out = np.array(x, np.float64)
        if at is not None and self.rot_ref is not None:
            from scipy.spatial.transform import Rotation

            r = out[..., at:at + 3]
            rel = Rotation.from_rotvec(self.rot_ref).inv() * Rotation.from_rotvec(r.reshape(-1, 3))
            out[..., at:at + 3] = rel.as_rotvec().reshape(r.shape)
        return out

    def _absolute(self, x: npt.NDArray[np.float64], at: int | None) -> npt.NDArray[np.float64]:
        if at is not None and self.rot_ref is not None:
            from scipy.spatial.transform import Rotation

            r = x[..., at:at + 3]
            ab = Rotation.from_rotvec(self.rot_ref) * Rotation.from_rotvec(r.reshape(-1, 3))
            x[..., at:at + 3] = ab.as_rotvec().reshape(r.shape)
        return x

    def state(self, x: npt.ArrayLike) -> F32:
        return ((self._relative(x, self.state_rot) - self.state_mean) / self.state_std).astype(np.float32)

    def unstate(self, x: npt.ArrayLike) -> F32:
        raw = np.asarray(x, np.float64) * self.state_std + self.state_mean
        return self._absolute(raw, self.state_rot).astype(np.float32)

    def action(self, x: npt.ArrayLike) -> F32:
        return ((self._relative(x, self.action_rot) - self.action_mean) / self.action_std).astype(np.float32)

    def unaction(self, x: npt.ArrayLike) -> F32:
        """Normalised actions -> the dataset's units (a rotation vector equal, as a rotation, to the recorded one)."""
        raw = np.asarray(x, np.float64) * self.action_std + self.action_mean
        return self._absolute(raw, self.action_rot).astype(np.float32)

    def latents(self, x: F32) -> F32:
        """(..., V, C, h, w) -> normalised per view and channel."""
        return ((x - self.latent_mean[..., None, None]) / self.latent_std[..., None, None]).astype(np.float32)

    def unlatents(self, z: F32, views: slice) -> F32:
        """(..., v, C, h, w) normalised latents of the views `views` -> the encoder's own scale."""
        mean, std = self.latent_mean[views][..., None, None], self.latent_std[views][..., None, None]
        return (z * std + mean).astype(np.float32)


def fit_normalizer(root: Path, states: list[F32], actions: list[F32], latents: list[F32],
                   state_names: Sequence[str], action_names: Sequence[str]) -> Normalizer:
    """Statistics of the training episodes: meta/stats.json for state and action, except the rotation
    dimensions, which are measured here relative to the mean orientation; latents per view and channel."""
    from scipy.spatial.transform import Rotation

    sm, ss = _stats(root, STATE)
    am, as_ = _stats(root, ACTION)
    allz = np.concatenate(latents)  # (N, V, C, h, w)
    lm = allz.mean(axis=(0, 3, 4)).astype(np.float32)
    ls = np.maximum(allz.std(axis=(0, 3, 4)), MIN_STD).astype(np.float32)
    si, ai = rotation_start(state_names), rotation_start(action_names)
    if si is None:
        return Normalizer(sm, ss, am, as_, lm, ls)
    state = np.concatenate(states).astype(np.float64)
    ref = Rotation.from_rotvec(state[:, si:si + 3]).mean().as_rotvec().astype(np.float32)
    norm = Normalizer(sm, ss, am, as_, lm, ls, ref, si, ai)
    for at, arrs, mean, std in ((si, states, sm, ss), (ai, actions, am, as_)):
        if at is not None:
            rel = norm._relative(np.concatenate(arrs), at)[:, at:at + 3]
            mean[at:at + 3] = rel.mean(axis=0)
            std[at:at + 3] = np.maximum(rel.std(axis=0), MIN_STD)
    return norm


@dataclass
class Episode:
    index: int
    latents: F32  # (T, V, C, h, w), normalised
    state: F32  # (T, S), normalised
    action: F32  # (T, A), normalised
    gate: F32  # (T,)
    task: int


@dataclass
class WamData:
    """The arrays of a dataset, ready to be sampled, plus what must travel with a model trained on them."""

    root: Path
    episodes: list[Episode]
    norm: Normalizer
    schema: dict[str, Any]
    encoder_key: str
    latent_shape: tuple[int, int, int]
    views: tuple[str, ...]
    state_names: list[str] = field(default_factory=list)
    action_names: list[str] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return sum(len(e.state) for e in self.episodes)


def _stats(root: Path, key: str) -> tuple[F32, F32]:
    p = root / "meta" / "stats.json"
    try:
        s = json.loads(p.read_text())[key]
        mean, std = np.asarray(s["mean"], np.float32), np.asarray(s["std"], np.float32)
    except (OSError, ValueError, KeyError) as err:
        raise DatasetError(f"{p}: no mean/std for {key} ({err})") from err
    return mean, np.maximum(std, MIN_STD).astype(np.float32)


def _names(schema: dict[str, Any], key: str, n: int) -> list[str]:
    names = schema["features"][key].get("names")
    return [str(x) for x in names] if isinstance(names, list) and len(names) == n else [f"{key}_{i}" for i in range(n)]


def load_data(root: Path | str, encoder: Any, cfg: WamConfig, *, episodes: Sequence[int] | None = None,
              norm: Normalizer | None = None, cache: Any = True,
              progress: Callable[[int, int], None] | None = None) -> WamData:
    """Encode (or read from the cache) every view of the episodes asked and gather state, action, gate and
    task per episode. `norm` given (a trained model's) is used as is; otherwise it is computed here."""
    from tactool.dataset.reader import read_columns
    from tactool.latent.encode import encode_dataset

    root = Path(root)
    views = cfg.views
    schema = dataset_schema(root, views)
    need_gate = cfg.bias
    cols = [STATE, ACTION] + ([GATE] if need_gate or GATE in _feature_keys(root) else [])
    if need_gate and GATE not in _feature_keys(root):
        raise DatasetError(f"{root}: no {GATE} feature; the CASA bias needs the contact gate "
                           "(convert with tactool, or train visual-wam / vt-wam)")
    table = encode_dataset(root, encoder, sides=views, keys={v: VIEW_KEYS[v] for v in views}, episodes=episodes,
                           cache=cache, progress=progress)
    data = read_columns(root, [*cols, "task_index"], list(episodes) if episodes is not None else None)
    eps = np.unique(data["episode_index"])
    raw: list[tuple[int, F32, F32, F32, F32, int]] = []
    for ep in eps.tolist():
        rows = data["episode_index"] == ep
        n = int(rows.sum())
        lat = np.empty((n, len(views), *table.latent_shape), np.float32)
        for vi, v in enumerate(views):
            sel = (table.episode_index == ep) & (table.side == v)
            fi = table.frame_index[sel]
            if len(fi) != n or np.any(fi != np.arange(n)):
                raise DatasetError(f"{root}: episode {ep} has {n} rows but {len(fi)} {VIEW_KEYS[v]} frames")
            lat[:, vi] = table.latents[sel]
        gate = data[GATE][rows].reshape(n).astype(np.float32) if GATE in data else np.zeros(n, np.float32)
        state = data[STATE][rows].reshape(n, -1).astype(np.float32)
        action = data[ACTION][rows].reshape(n, -1).astype(np.float32)
        for name, arr in (("state", state), ("action", action), ("gate", gate)):
            bad = ~np.isfinite(arr)
            if bad.any():
                frame = int(np.argwhere(bad)[0][0])
                raise DatasetError(f"{root}: episode {ep} frame {frame}: non-finite {name}")
        raw.append((int(ep), lat, state, action, gate, int(data["task_index"][rows][0])))
    if not raw:
        raise DatasetError(f"{root}: no episodes to train on")
    state_names, action_names = _names(schema, STATE, raw[0][2].shape[1]), _names(schema, ACTION, raw[0][3].shape[1])
    if norm is None:
        norm = fit_normalizer(root, [r[2] for r in raw], [r[3] for r in raw], [r[1] for r in raw],
                              state_names, action_names)
    episodes_out = [Episode(ep, norm.latents(lat), norm.state(st), norm.action(ac), g, task)
                    for ep, lat, st, ac, g, task in raw]
    c, h, w = table.latent_shape
    return WamData(root, episodes_out, norm, schema, table.encoder_key, (int(c), int(h), int(w)), tuple(views),
                   state_names, action_names)


def _feature_keys(root: Path) -> set[str]:
    from tactool.dataset.reader import info

    return set(info(root).get("features", {}))


class WamDataset(torch.utils.data.Dataset[dict[str, torch.Tensor]]):
    """One sample per frame of every episode; __getitem__ only slices arrays already in memory."""

    def __init__(self, data: WamData, horizon: int) -> None:
        self.data, self.horizon = data, int(horizon)
        self.index = [(e, t) for e, ep in enumerate(data.episodes) for t in range(len(ep.state))]
        self.tactile = len(data.views) == 4

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        e, t = self.index[i]
        ep = self.data.episodes[e]
        n, h = len(ep.state), self.horizon
        steps = np.arange(t, t + h)
        mask = steps < n
        fut = min(t + h, n - 1)
        out = {"context": torch.from_numpy(ep.latents[t]),  # (V, C, h, w)
               "state": torch.from_numpy(ep.state[t]),
               "task": torch.tensor(ep.task, dtype=torch.long),
               "gate": torch.tensor(ep.gate[t], dtype=torch.float32),
               "action": torch.from_numpy(ep.action[np.minimum(steps, n - 1)]),  # (H, A)
               "action_mask": torch.from_numpy(mask.astype(np.float32)),
               "future_image": torch.from_numpy(ep.latents[fut, :2]),  # (2, C, h, w)
               "future_state": torch.from_numpy(ep.state[fut])}
        if self.tactile:
            out["future_tactile"] = torch.from_numpy(ep.latents[fut, 2:4])
        return out
