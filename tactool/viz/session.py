"""Where recordings go: a .rrd file, the native viewer, or a gRPC server with the web viewer."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, Literal

from tactool.errors import TactoolError
from tactool.files import atomic_path
from tactool.viz.content import EpisodeView
from tactool.viz.log import blueprint, log_episode

Sink = Literal["save", "spawn", "serve"]
APP_ID = "tactool"


def default_sink() -> Sink:
    """Spawn the native viewer where there is a display, else save a file."""
    if sys.platform == "darwin" or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return "spawn"
    return "save"


def rrd_paths(path: Path, episodes: list[int]) -> list[Path]:
    """One file for one episode; for several, PATH_STEM-episode_N.rrd beside PATH (one recording each)."""
    if len(episodes) == 1:
        return [path]
    return [path.with_name(f"{path.stem}-episode_{k}.rrd") for k in episodes]


def _recording(view: EpisodeView, index: int) -> Any:
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=f"{view.title}#{index}")
    rec.send_recording_name(view.title)
    return rec


def save(views: list[EpisodeView], paths: list[Path]) -> list[Path]:
    """Write each view to its .rrd (through a temporary name, so a failure leaves no partial file)."""
    out = []
    for i, (view, path) in enumerate(zip(views, paths, strict=True)):
        with atomic_path(path) as tmp:
            rec = _recording(view, i)
            rec.save(tmp, default_blueprint=blueprint(view))
            try:
                log_episode(rec, view)
                rec.flush()
            finally:
                rec.disconnect()
        out.append(path)
    return out


def spawn(views: list[EpisodeView], port: int = 9876) -> None:
    for i, view in enumerate(views):
        rec = _recording(view, i)
        rec.spawn(port=port, default_blueprint=blueprint(view))
        log_episode(rec, view)
        rec.flush()


def serve(views: list[EpisodeView], host: str = "127.0.0.1", port: int = 9876, web_port: int = 9090,
          open_browser: bool = False) -> tuple[str, str, list[Any]]:
    """Host a gRPC server on host:port holding every recording, and the web viewer on web_port.
    Returns (grpc uri, web viewer url, the recordings: keep them alive while serving)."""
    import rerun as rr

    recs = []
    uri = ""
    for i, view in enumerate(views):
        rec = _recording(view, i)
        if i == 0:
            uri = _grpc_server(rec, host, port, blueprint(view))
        else:
            rec.set_sinks(rr.GrpcSink(uri), default_blueprint=blueprint(view))
        log_episode(rec, view)
        rec.flush()
        recs.append(rec)
    rr.serve_web_viewer(web_port=web_port, open_browser=open_browser, connect_to=uri)
    return uri, f"http://{'localhost' if host in ('127.0.0.1', '0.0.0.0') else host}:{web_port}/?url={uri}", recs


def _grpc_server(rec: Any, host: str, port: int, default_blueprint: Any) -> str:
    """Serve `rec` over gRPC on host:port; its URI. rerun before GrpcServerSink (0.33, the version lerobot[viz]
    0.6 allows) can only bind every interface, so a narrower --host is refused rather than silently widened."""
    import rerun as rr

    if hasattr(rr, "GrpcServerSink"):
        sink = rr.GrpcServerSink(bind_ip=host, port=port)
        rec.set_sinks(sink, default_blueprint=default_blueprint)
        return str(sink.uri)
    if host != "0.0.0.0":
        raise TactoolError(f"--serve --host {host}: rerun-sdk {rr.__version__} serves on every interface only; "
                           "pass --host 0.0.0.0 to accept that, or use rerun-sdk >= 0.41 (lerobot[viz] 0.6 pins "
                           "< 0.34), or save a recording with --save")
    return str(rec.serve_grpc(grpc_port=port, default_blueprint=default_blueprint))
