"""Live preview of what is being recorded in the Rerun viewer (or saved as an .rrd), at most 10 frames a
second per camera so that the preview never holds the writer back, and the gripper width as a time series."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tactool.messages.records import TOPIC_GRIPPER, Record

MAX_HZ = 10.0


class Preview:
    def __init__(self, sink: str) -> None:
        import rerun as rr

        self._rr = rr
        self.rec = rr.RecordingStream("tactool", recording_id="tactool-record")
        self.rec.send_recording_name("tactool record")
        if sink == "spawn":
            self.rec.spawn()
        else:
            Path(sink).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(sink)
        self._last: dict[str, int] = {}

    def log(self, rec: Record) -> None:
        rr = self._rr
        if rec.kind in ("image", "jpeg"):
            if rec.log_ns - self._last.get(rec.topic, -(1 << 62)) < 1e9 / MAX_HZ:
                return
            self._last[rec.topic] = rec.log_ns
            self.rec.set_time("host_time", timestamp=rec.log_ns * 1e-9)
            image: Any
            if rec.kind == "jpeg":
                image = rr.EncodedImage(contents=rec.data, media_type="image/jpeg")
            else:
                image = rr.Image(rec.data, color_model="BGR" if rec.encoding == "bgr8" else "RGB")
            self.rec.log(rec.topic.strip("/"), image)
        elif rec.topic == TOPIC_GRIPPER:
            self.rec.set_time("host_time", timestamp=rec.log_ns * 1e-9)
            self.rec.log("robot/gripper_width", rr.Scalars(float(np.sum(rec.data.position))))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
