"""`tactool infer`: open-loop predictions of a run over one episode, written as predictions.parquet.

One row per evaluated frame t: the predicted and the recorded action chunk (H x A, the dataset's units,
flattened), the chunk mask, the errors of the predicted future latents at t+H, g_t; with an encoder that
decodes, the predicted future tactile frames (left, right) as JPEG. `tactool view DATASET --episode N
--predictions DIR/predictions.parquet` shows them next to the recording.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import default_collate

from tactool.errors import TactoolError
from tactool.files import atomic_path
from tactool.model import checkpoint as ck
from tactool.model.data import WamDataset
from tactool.model.evaluate import action_errors, load_eval_data, make_cache, predict_batch
from tactool.model.sample import SampleOptions
from tactool.model.train import resolve_device

PREDICTIONS = "predictions.parquet"
META_KEY = b"tactool.predictions"


def infer_episode(run_path: Path | str, dataset: Path | str, episode: int, out: Path | str, *, every: int = 1,
                  cache: str = "none", opts: SampleOptions = SampleOptions(), batch: int = 32, device: str = "auto",
                  progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tactool.viz.content import encode

    try:
        mode = make_cache(cache)
    except ValueError as err:
        raise TactoolError(str(err)) from err
    run = ck.open_run(run_path)
    dev = resolve_device(device)
    data = load_eval_data(run, Path(dataset), [episode], dev)
    model = ck.load_model(run, dev)
    ds = WamDataset(data, run.model_config.horizon)
    picks = list(range(0, len(ds), max(1, every)))
    decoder = None
    enc = run.config["encoder"]
    if enc["name"] != "pixels":
        from tactool.model.train import EncoderSpec

        e = EncoderSpec.from_config(enc).make("cpu")
        decoder = e if getattr(e, "can_decode", False) else None
    h, a = run.model_config.horizon, run.model_config.action_dim
    rows: dict[str, list[Any]] = {k: [] for k in ("frame_index", "action_pred", "action_true", "action_mask",
                                                  "future_image_mse", "future_tactile_mse", "gate")}
    if decoder is not None and run.model_config.tactile:
        rows["future_tactile_left_jpeg"], rows["future_tactile_right_jpeg"] = [], []
    norm = data.norm
    all_pred, all_true, all_mask = [], [], []
    for b0 in range(0, len(picks), batch):
        idx = picks[b0:b0 + batch]
        bt = default_collate([ds[i] for i in idx])
        y = predict_batch(model, bt, opts, mode, opts.seed + b0, dev)
        pred = norm.unaction(y.action.cpu().numpy())
        true = norm.unaction(bt["action"].numpy())
        all_pred.append(pred)
        all_true.append(true)
        all_mask.append(bt["action_mask"].numpy())
        img_err = ((y.image.cpu() - bt["future_image"]) ** 2).flatten(1).mean(1).tolist()
        tac_err = ((y.tactile.cpu() - bt["future_tactile"]) ** 2).flatten(1).mean(1).tolist() \
            if y.tactile is not None else [float("nan")] * len(idx)
        for j, i in enumerate(idx):
            rows["frame_index"].append(ds.index[i][1])
            rows["action_pred"].append(pred[j].reshape(-1).tolist())
            rows["action_true"].append(true[j].reshape(-1).tolist())
            rows["action_mask"].append(bt["action_mask"][j].tolist())
            rows["future_image_mse"].append(img_err[j])
            rows["future_tactile_mse"].append(tac_err[j])
            rows["gate"].append(float(bt["gate"][j]))
        if "future_tactile_left_jpeg" in rows and y.tactile is not None and decoder is not None:
            tac = y.tactile.cpu().numpy()
            z = norm.unlatents(tac, slice(2, 4))  # (B, 2, C, h, w)
            for side, vi in (("left", 0), ("right", 1)):
                rows[f"future_tactile_{side}_jpeg"].extend(encode(f) for f in decoder.decode(z[:, vi]))
        if progress is not None:
            progress(min(b0 + batch, len(picks)), len(picks))
    summary = action_errors(np.concatenate(all_pred), np.concatenate(all_true), np.concatenate(all_mask),
                            data.action_names)
    meta = {"run": str(run.path), "dataset": str(dataset), "episode": episode, "horizon": h, "action_dim": a,
            "action_names": data.action_names, "every": every, "cache": cache, "sampler": opts.sampler,
            "steps": opts.steps, "frames": len(picks), "summary": summary}
    table = pa.table(rows).replace_schema_metadata({META_KEY: json.dumps(meta).encode()})
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / PREDICTIONS) as tmp:
        pq.write_table(table, tmp)
    return {**meta, "out": str(out_dir / PREDICTIONS)}


def read_predictions(path: Path | str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metadata, columns) of a predictions.parquet (a folder holding one is accepted too)."""
    import pyarrow.parquet as pq

    p = Path(path)
    if p.is_dir():
        p = p / PREDICTIONS
    try:
        table = pq.read_table(p)
        meta = json.loads((table.schema.metadata or {})[META_KEY])
    except (OSError, KeyError, ValueError) as err:
        raise TactoolError(f"{p}: not a predictions file of `tactool infer` ({err})") from err
    return meta, table.to_pydict()
