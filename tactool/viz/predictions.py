"""Open-loop predictions of `tactool infer` laid over an episode view: the predicted action (chunk step 1)
beside the recorded one, the future-latent errors, and the predicted future tactile frames where the
encoder could decode them. Reads the predictions parquet only; the model is not imported."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tactool.errors import TactoolError
from tactool.viz.content import EncodedFrames, EpisodeView, Series


def add_predictions(view: EpisodeView, path: Path, episode: int) -> None:
    import json

    import pyarrow.parquet as pq

    p = path / "predictions.parquet" if path.is_dir() else path
    try:
        table = pq.read_table(p)
        meta = json.loads((table.schema.metadata or {})[b"tactool.predictions"])
    except (OSError, KeyError, ValueError) as err:
        raise TactoolError(f"{p}: not a predictions file of `tactool infer` ({err})") from err
    if int(meta["episode"]) != episode:
        raise TactoolError(f"{p}: predictions are of episode {meta['episode']}, not {episode}")
    cols = table.to_pydict()
    n, a = view.length, int(meta["action_dim"])
    frames = np.asarray(cols["frame_index"], np.int64)
    if len(frames) and (frames.min() < 0 or frames.max() >= n):
        raise TactoolError(f"{p}: frame indices up to {frames.max()} for an episode of {n} frames")
    names = [str(x) for x in meta["action_names"]]
    both = np.full((n, 2 * a), np.nan)
    pred = np.asarray(cols["action_pred"], np.float64).reshape(len(frames), -1, a)
    true = np.asarray(cols["action_true"], np.float64).reshape(len(frames), -1, a)
    both[frames, :a], both[frames, a:] = pred[:, 0], true[:, 0]
    labels = [f"{x} predicted" for x in names] + [f"{x} recorded" for x in names]
    view.series["prediction.action"] = Series(both, labels)
    mse = np.full((n, 2), np.nan)
    mse[frames, 0] = np.asarray(cols["future_image_mse"], np.float64)
    mse[frames, 1] = np.asarray(cols["future_tactile_mse"], np.float64)
    view.series["prediction.future_latent_mse"] = Series(mse, ["cameras at t+H", "tactile at t+H"])
    for side in ("left", "right"):
        blobs = cols.get(f"future_tactile_{side}_jpeg")
        if not blobs:
            continue
        # every frame shows the latest prediction made at or before it (the first before any)
        latest = np.searchsorted(frames, np.arange(n), side="right") - 1
        view.images[f"prediction/tactile_{side}_at_t+H"] = EncodedFrames([blobs[max(0, int(i))] for i in latest],
                                                                          "image/jpeg")
