"""`tactool view`: recordings read back with the rerun SDK itself."""

from __future__ import annotations

import io
import json
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.dataset.reader import episodes_table, read_columns
from tactool.viz.content import from_dataset, from_log
from tactool.viz.session import save
from tests.helpers import free_port, imdecode

runner = CliRunner()


def _read(path: Path) -> tuple[dict[str, pa.Table], list[Any]]:
    """entity path -> its temporal rows (one table), and the file's blueprint stores."""
    try:
        from rerun.chunk import RrdReader  # rerun >= 0.41
    except ImportError:
        from rerun.experimental import RrdReader  # type: ignore[no-redef]  # rerun 0.33 to 0.40 (lerobot[viz])

    reader = RrdReader(path)
    parts: dict[str, list[pa.RecordBatch]] = {}
    static: dict[str, list[pa.RecordBatch]] = {}
    for chunk in reader.stream().collect().stream():
        (static if chunk.is_static else parts).setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    def table(batches: list[pa.RecordBatch]) -> pa.Table:
        return pa.concat_tables([pa.Table.from_batches([b]) for b in batches], promote_options="permissive")

    tables = {k: table(v).sort_by("frame_index") for k, v in parts.items()}
    tables.update({f"static:{k}": table(v) for k, v in static.items()})
    return tables, reader.blueprints()


def _col(table: pa.Table, suffix: str) -> pa.ChunkedArray:
    name = next(n for n in table.column_names if n.endswith(suffix))
    return table.column(name)


def _blobs(table: pa.Table, suffix: str) -> list[bytes]:
    """Blob components (list<list<uint8>>, one blob per row) as bytes."""
    out = []
    for chunk in _col(table, suffix).chunks:
        for i in range(len(chunk)):
            out.append(chunk[i].values.flatten().to_numpy(zero_copy_only=False).tobytes())
    return out


def _scalars(table: pa.Table) -> np.ndarray:
    return np.array(_col(table, "Scalars:scalars").to_pylist(), dtype=np.float64)


def test_dataset_episode_round_trip(small_dataset: Path, tmp_path: Path) -> None:
    ep = episodes_table(small_dataset)[2]
    n = int(ep["length"])
    path = save([from_dataset(small_dataset, 2)], [tmp_path / "e.rrd"])[0]
    tables, blueprints = _read(path)
    assert blueprints, "no blueprint in the recording"
    cols = read_columns(small_dataset, ["observation.state", "action", "teleop.spacemouse",
                                        "observation.contact.rho", "observation.contact.gate"], [2])
    for entity, key in (("/plots/state", "observation.state"), ("/plots/action", "action"),
                        ("/plots/spacemouse", "teleop.spacemouse"), ("/plots/rho", "observation.contact.rho"),
                        ("/plots/gate/g", "observation.contact.gate")):
        t = tables[entity]
        assert t.num_rows == n, entity  # one row per frame
        assert t.column("frame_index").to_pylist() == list(range(n))
        got = _scalars(t).reshape(n, -1)
        np.testing.assert_array_equal(got, cols[key].reshape(n, -1).astype(np.float32), err_msg=entity)
    names = _col(tables["static:/plots/state"], "SeriesLines:names").to_pylist()[0]
    assert names[:3] == ["joint_1", "joint_2", "joint_3"] and "ee_rz" in names
    # video referenced, not re-encoded: the asset is the episode's AV1 stream, one reference per frame
    for cam in ("/cameras/third_person", "/cameras/wrist", "/tactile/left", "/tactile/right"):
        assert tables[cam].num_rows == n
        blob = _blobs(tables[f"static:{cam}"], "AssetVideo:blob")[0]
        with av.open(io.BytesIO(blob), "r") as c:
            assert c.streams.video[0].codec_context.name in ("libdav1d", "av1", "libaom-av1")
            assert sum(1 for _ in c.demux(c.streams.video[0]) if _.size) == n
    for diff in ("/tactile/left_diff", "/tactile/right_diff"):
        assert tables[diff].num_rows == n
    assert "usb" in _col(tables["static:/task"], "TextDocument:text").to_pylist()[0][0]
    assert "episode_index" in _col(tables["static:/episode"], "TextDocument:text").to_pylist()[0][0]
    phases = [x[0] for x in _col(tables["/events/phase"], "TextLog:text").to_pylist()]
    assert phases[0].startswith("approach from frame 0") and any(p.startswith("contact") for p in phases)


def test_lossless_images_are_logged_as_stored(lossless_dataset: Path, tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    path = save([from_dataset(lossless_dataset, 1, diffs=False)], [tmp_path / "l.rrd"])[0]
    tables, _ = _read(path)
    assert "/tactile/left_diff" not in tables
    data = pq.read_table(sorted((lossless_dataset / "data").rglob("*.parquet"))[0],
                         columns=["episode_index", "frame_index", "observation.tactile.left"]).to_pylist()
    stored = [r["observation.tactile.left"]["bytes"] for r in sorted(data, key=lambda r: r["frame_index"])
              if r["episode_index"] == 1]
    logged = _blobs(tables["/tactile/left"], "EncodedImage:blob")
    assert logged == stored  # the PNGs as stored: no decode, no re-encode


def test_raw_log_matches_conversion(small_logs: list[Path], small_dataset: Path, tmp_path: Path) -> None:
    """A log viewed before conversion shows the same numbers conversion stores."""
    view = from_log(small_logs[1])
    path = save([view], [tmp_path / "log.rrd"])[0]
    tables, blueprints = _read(path)
    cols = read_columns(small_dataset, ["observation.contact.rho", "observation.state"], [1])
    n = len(cols["frame_index"])
    assert blueprints and tables["/plots/rho"].num_rows == n
    np.testing.assert_allclose(_scalars(tables["/plots/rho"]).reshape(-1), cols["observation.contact.rho"], rtol=1e-6)
    np.testing.assert_array_equal(_scalars(tables["/plots/state"]).reshape(n, -1),
                                  cols["observation.state"].astype(np.float32))
    assert tables["/cameras/wrist"].num_rows == n and tables["/plots/sync_skew_ms"].num_rows == n


def test_cli_view(small_dataset: Path, tmp_path: Path) -> None:
    r = runner.invoke(app, ["view", str(small_dataset), "-e", "0,3", "--save", str(tmp_path / "v.rrd"),
                            "--json", "--no-diff"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["files"] == [str(tmp_path / "v-episode_0.rrd"), str(tmp_path / "v-episode_3.rrd")]
    assert all(Path(f).stat().st_size > 10_000 for f in out["files"])
    r = runner.invoke(app, ["view", str(small_dataset), "-e", "9", "--save", str(tmp_path / "x.rrd")])
    assert r.exit_code == 1 and "no episode 9" in str(r.exception) and not (tmp_path / "x.rrd").exists()
    r = runner.invoke(app, ["view", str(small_dataset), "--save", str(tmp_path / "y.rrd"), "--serve"])
    assert r.exit_code == 2 and "choose one" in r.output  # a usage error


def test_serve_binds_localhost(small_dataset: Path) -> None:
    import rerun as rr

    port, web = free_port(), free_port()
    cmd = [sys.executable, "-m", "tactool", "view", str(small_dataset), "--serve", "--port", str(port),
           "--web-port", str(web), "--no-diff", "--json"]
    if not hasattr(rr, "GrpcServerSink"):  # rerun 0.33 (lerobot[viz]'s) binds every interface or nothing
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert done.returncode != 0 and "--host 0.0.0.0" in done.stderr and "Traceback" not in done.stderr
        cmd += ["--host", "0.0.0.0"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        line = ""
        assert p.stdout is not None
        while time.time() < deadline and "}" not in line:
            line += p.stdout.readline()
        info = json.loads(line)
        assert info["grpc"].startswith("rerun+http://") and str(port) in info["grpc"]
        assert f":{web}/" in info["url"]
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
    finally:
        p.terminate()
        p.wait(timeout=30)


def test_unplayable_codec_falls_back_to_frames(small_dataset: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Where the viewer cannot play the stored codec, frames are decoded and sent as JPEG images."""

    from tactool.dataset.frames import episode_frames
    from tactool.viz import content

    monkeypatch.setattr(content, "VIEWER_CODECS", set())
    path = save([from_dataset(small_dataset, 0, diffs=False)], [tmp_path / "f.rrd"])[0]
    tables, _ = _read(path)
    assert "static:/cameras/wrist" not in tables  # no AssetVideo
    blobs = _blobs(tables["/cameras/wrist"], "EncodedImage:blob")
    frames = list(episode_frames(small_dataset, "observation.images.wrist", episodes_table(small_dataset)[0]))
    assert len(blobs) == len(frames)
    shown = imdecode(blobs[10])[..., ::-1]
    assert np.abs(shown.astype(int) - frames[10]).mean() < 3  # the same frame, through JPEG
