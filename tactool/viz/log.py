"""An EpisodeView into a Rerun recording: columns sent once per entity, and the blueprint.

Timelines: frame_index (sequence) and timestamp (seconds). Every per-frame entity is sent with
send_columns, one call per entity; videos go in as one AssetVideo plus a column of VideoFrameReference.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tactool.core.phases import PHASE_NAMES
from tactool.viz.content import EncodedFrames, EpisodeView, VideoAsset

PLOTS = {"observation.state": "plots/state", "action": "plots/action", "teleop.spacemouse": "plots/spacemouse",
         "sync.skew_ms": "plots/sync_skew_ms", "observation.contact.delta": "plots/delta"}


def _plot_path(key: str) -> str:
    return PLOTS.get(key, "plots/" + key.replace(".", "_"))


def log_episode(rec: Any, view: EpisodeView) -> None:
    import rerun as rr

    n = view.length
    frames = np.arange(n, dtype=np.int64)
    times = [rr.TimeColumn("frame_index", sequence=frames), rr.TimeColumn("timestamp", duration=frames / view.fps)]
    rec.log("task", rr.TextDocument(view.task), static=True)
    rec.log("episode", rr.TextDocument(view.meta_text, media_type=rr.MediaType.MARKDOWN), static=True)
    for name, img in {**view.images, **view.diffs}.items():
        if isinstance(img, VideoAsset):
            asset = rr.AssetVideo(contents=img.mp4, media_type="video/mp4")
            rec.log(name, asset, static=True)
            ts = asset.read_frame_timestamps_nanos()
            if len(ts) != n:
                raise ValueError(f"{name}: the video has {len(ts)} frames, the episode {n}")
            rec.send_columns(name, indexes=times, columns=rr.VideoFrameReference.columns_nanos(ts))
        else:
            assert isinstance(img, EncodedFrames)
            if len(img.blobs) != n:
                raise ValueError(f"{name}: {len(img.blobs)} images, the episode has {n} frames")
            rec.send_columns(name, indexes=times, columns=rr.EncodedImage.columns(
                blob=img.blobs, media_type=[img.media_type] * n))
    for key, s in view.series.items():
        path = _plot_path(key)
        rec.log(path, rr.SeriesLines(names=s.names), static=True)
        rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=s.values))
    if view.rho is not None and view.gate is not None:
        rec.log("plots/rho", rr.SeriesLines(names=["rho"], colors=[[31, 119, 180]]), static=True)
        rec.send_columns("plots/rho", indexes=times, columns=rr.Scalars.columns(scalars=view.rho))
        rec.log("plots/gate/g", rr.SeriesLines(names=["g"], colors=[[214, 39, 40]], widths=[2.0]), static=True)
        rec.send_columns("plots/gate/g", indexes=times, columns=rr.Scalars.columns(scalars=view.gate))
        for label, value in (("on", view.gate_on), ("off", view.gate_off)):
            path = f"plots/gate/threshold_{label}"
            rec.log(path, rr.SeriesLines(names=[f"contact {label} ({value:g})"], colors=[[150, 150, 150]],
                                         widths=[0.5]), static=True)
            rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=np.full(n, value)))
        if view.phase is not None:
            # a bar above the gate while in contact (NaN elsewhere breaks the line), and one log line per change
            bar = np.where(view.phase == 1, 1.04, np.nan)
            rec.log("plots/gate/contact", rr.SeriesLines(names=["contact"], colors=[[44, 160, 44]], widths=[6.0]),
                    static=True)
            rec.send_columns("plots/gate/contact", indexes=times, columns=rr.Scalars.columns(scalars=bar))
            change = np.flatnonzero(np.diff(np.concatenate(([-1], view.phase.astype(np.int64)))))
            if len(change):
                rec.send_columns("events/phase", indexes=[
                    rr.TimeColumn("frame_index", sequence=change),
                    rr.TimeColumn("timestamp", duration=change / view.fps)],
                    columns=rr.TextLog.columns(text=[f"{PHASE_NAMES[view.phase[i]]} from frame {i}" for i in change]))


def blueprint(view: EpisodeView) -> Any:
    """Cameras on top, the tactile views with their differences in the middle, plots below."""
    import rerun.blueprint as rrb

    cams = [rrb.Spatial2DView(origin=n, name=n.split("/", 1)[1]) for n in view.images if n.startswith("cameras/")]
    tact = [rrb.Spatial2DView(origin=n, name=n.split("/", 1)[1])
            for n in sorted({*view.images, *view.diffs}) if n.startswith("tactile/")]
    others = [rrb.Spatial2DView(origin=n) for n in view.images if not n.startswith(("cameras/", "tactile/"))]
    plots: list[Any] = []
    if view.gate is not None:
        plots.append(rrb.TimeSeriesView(origin="plots/gate", name="gate g",
                                        axis_y=rrb.ScalarAxis(range=(0.0, 1.08), zoom_lock=True)))
        plots.append(rrb.TimeSeriesView(origin="plots/rho", name="rho"))
    tabs = [rrb.TimeSeriesView(origin=_plot_path(k), name=k) for k in view.series]
    rows: list[Any] = []
    if cams or others:
        rows.append(rrb.Horizontal(*cams, *others))
    if tact:
        rows.append(rrb.Horizontal(*tact))
    rows.append(rrb.Horizontal(rrb.Vertical(*plots) if plots else rrb.TextDocumentView(origin="task"),
                               rrb.Tabs(*tabs) if tabs else rrb.TextDocumentView(origin="episode"),
                               rrb.Tabs(rrb.TextDocumentView(origin="episode", name="episode"),
                                        rrb.TextLogView(origin="events", name="phases"),
                                        rrb.TextDocumentView(origin="task", name="task")),
                               column_shares=[2, 2, 1]))
    return rrb.Blueprint(rrb.Vertical(*rows, row_shares=[3, 3, 4][-len(rows):]), rrb.TimePanel(expanded=False),
                         collapse_panels=True)
