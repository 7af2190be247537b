"""Serving recordings to the web viewer until the user stops it (`tactool view --serve`)."""

from __future__ import annotations

import time
from collections.abc import Callable

from tactool.viz import session
from tactool.viz.content import EpisodeView


def serve_forever(views: list[EpisodeView], ready: Callable[[str, str], None], *, host: str = "127.0.0.1",
                  port: int = 9876, web_port: int = 9090) -> None:
    """Host the recordings (gRPC on host:port, the web viewer on web_port), call ready(grpc uri, viewer url)
    once they can be opened, and serve until Ctrl-C."""
    uri, url, recordings = session.serve(views, host=host, port=port, web_port=web_port)
    ready(uri, url)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        del recordings  # kept until now: the server holds the data only while its recordings live
