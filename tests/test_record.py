"""`tactool record` on the simulated rig: what it writes converts, validates and holds exactly the simulated
messages; stalls are reported; a killed recorder leaves a readable file; keys and buttons control episodes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.cli.record import PlainUi
from tactool.messages.records import TOPIC_JOY, TOPIC_TAC_L, Record
from tactool.record.control import Control, Event
from tactool.record.recorder import Recorder, RecordOptions
from tactool.record.rig import RigError, load_rig, sim_rig
from tactool.sources.mcap import McapSource
from tactool.synth import SynthConfig, write_logs
from tactool.synth.stream import device_streams
from tactool.synth.trajectory import build_script

runner = CliRunner()
CFG = SynthConfig(episodes=2, seconds=2.0, task="play-mahjong", scale=0.1, seed=3)


def _raw(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """(log time, sequence, CDR bytes) of every message, by topic."""
    out: dict[str, list[tuple[int, int, bytes]]] = {}
    with McapSource(path) as src:
        for m in src.raw_messages():
            out.setdefault(m.topic, []).append((m.log_time_ns, m.sequence, m.data))
    return {k: sorted(v) for k, v in out.items()}


@pytest.mark.slow
def test_unpaced_recording_holds_exactly_the_synthetic_messages_and_converts(tmp_path: Path) -> None:
    from tactool.convert import ConvertOptions, convert
    from tactool.validate import validate

    rig = sim_rig(CFG, paced=False)
    results = Recorder(rig, RecordOptions(out=tmp_path / "rec", episodes=2, operator="ana"), Control(),
                       PlainUi(quiet=True)).run()
    assert [r.kept for r in results] == [True, True]
    assert all(r.check["status"] == "ok" and r.check["contact"] for r in results), [r.check for r in results]
    synth = write_logs(tmp_path / "synth", CFG)
    recorded = sorted((tmp_path / "rec").glob("episode_*.mcap"))
    assert [p.name for p in recorded] == [p.name for p in synth]
    for rec_path, synth_path in zip(recorded, synth, strict=True):
        got, want = _raw(rec_path), _raw(synth_path)
        assert got.keys() == want.keys()
        for topic in want:
            assert got[topic] == want[topic], topic  # same times, counters and bytes, message for message
    a = convert(recorded, tmp_path / "ds_rec", ConvertOptions())
    b = convert(synth, tmp_path / "ds_synth", ConvertOptions())
    assert a.rejected == [] and b.rejected == [] and a.out is not None and b.out is not None
    import pandas as pd

    for name in ("data/chunk-000/file-000.parquet",):
        pd.testing.assert_frame_equal(pd.read_parquet(a.out / name), pd.read_parquet(b.out / name))
    report = validate(a.out)
    assert report.errors == [], report.errors
    meta = json.loads((a.out / "meta/tactool/episodes/episode_000000.json").read_text())
    assert meta["operator"] == "ana"
    lines = [json.loads(x) for x in (tmp_path / "rec/recording.jsonl").read_text().splitlines()]
    assert [x["episode"] for x in lines] == [0, 1] and all(x["kept"] for x in lines)


def test_cli_records_in_real_time_with_host_receive_times_and_device_stamps(tmp_path: Path) -> None:
    t_before = time.time_ns()
    res = runner.invoke(app, ["record", "--sim", "--num-episodes", "1", "--seconds", "1.5", "--sim-scale", "0.1",
                              "--sim-task", "play-mahjong", "--seed", "3", "--out", str(tmp_path / "rec"),
                              "--preview-save", str(tmp_path / "preview.rrd"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "preview.rrd").stream().collect().stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.to_record_batch().num_rows
    assert 8 <= rows["/xense/left/rectify"] <= 16 and 8 <= rows["/camera_wrist/color/image_raw"] <= 16, rows
    assert rows["/robot/gripper_width"] > 30
    ep = doc["episodes"][0]
    assert ep["kept"] and ep["check"]["status"] in ("ok", "warning")
    rates = {t: s["rate_hz"] for t, s in ep["check"]["streams"].items() if s["nominal_hz"] == 30.0}
    assert all(25 < r < 35 for r in rates.values()), rates
    # The frames are the simulated device's own, pixel for pixel, by its frame counter.
    script = build_script(SynthConfig(episodes=1, seconds=1.5, task="play-mahjong", scale=0.1, seed=3), 0)
    want = {r.seq: r for r in device_streams(script, 0.1, False, 0.0)["tactile_left"]}
    with McapSource(Path(ep["file"])) as src:
        msgs = list(src.messages([TOPIC_TAC_L]))
    assert len(msgs) > 30
    for m in msgs:
        w = want[m.msg.header.seq] if hasattr(m.msg.header, "seq") else None
        seq = m.index if w is None else m.msg.header.seq
        frame = np.frombuffer(bytes(m.msg.data), np.uint8).reshape(m.msg.height, m.msg.width, 3)
        np.testing.assert_array_equal(frame, want[seq].data)
        # log time: the host's receive time, during the run; the stamp: the device's clock on the host's
        assert t_before < m.log_time_ns < time.time_ns()
        stamp = m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
        assert abs(stamp - m.log_time_ns) < 50_000_000


def test_stalled_stream_is_reported_live_and_in_the_check(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("version: 1\nsim: {scale: 0.1, task: play-mahjong}\ndevices:\n"
                   "  - {driver: sim, role: third_person}\n"
                   "  - {driver: sim, role: tactile_left, options: {stall_at: 0.6, stall_for: 0.8}}\n"
                   "  - {driver: sim, role: robot}\n")
    res = runner.invoke(app, ["record", "--rig", str(rig), "--num-episodes", "1", "--seconds", "2.2",
                              "--out", str(tmp_path / "rec"), "--json"])
    assert res.exit_code == 0, res.output
    check = json.loads(res.stdout)["episodes"][0]["check"]
    assert check["status"] == "warning"
    stalls = check["streams"][TOPIC_TAC_L]["stalls"]
    assert len(stalls) == 1 and 0.5 < stalls[0]["at_s"] < 0.75 and 0.7 < stalls[0]["seconds"] < 1.0, stalls
    assert check["streams"][TOPIC_TAC_L]["dropped"] >= 20
    assert any("stalled" in w and TOPIC_TAC_L in w for w in check["warnings"])
    assert f"{TOPIC_TAC_L} stalled: no message" in res.stderr  # said the moment it happened
    assert check["streams"]["/camera_third/color/image_raw"]["stalls"] == []


@pytest.mark.slow
def test_killed_recorder_leaves_a_readable_file_up_to_the_last_chunk(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    cmd = [sys.executable, "-m", "tactool", "record", "--sim", "--num-episodes", "1", "--seconds", "30",
           "--sim-scale", "0.1", "--chunk-mib", "0.05", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    part = out / "episode_000000.mcap.part"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not part.exists() or part.stat().st_size < 1_500_000):
        time.sleep(0.1)
    killed_ns = time.time_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert part.stat().st_size >= 1_500_000
    from tactool.sources.salvage import salvage

    report = salvage(part, tmp_path / "repaired")
    # lost: at most the chunk in progress, and never more than the flush interval (1 s) of messages
    assert report.last_log_time_ns is not None and killed_ns - report.last_log_time_ns < 1.0e9
    with McapSource(tmp_path / "repaired" / part.name) as src:
        topics = {t.name: t.count for t in src.topics()}
    assert topics[TOPIC_TAC_L] > 20 and topics["/franka_state_controller/franka_states"] > 40, topics
    res = runner.invoke(app, ["convert", str(part), "--salvage", "--out", str(tmp_path / "ds"), "--quiet"])
    assert res.exit_code == 0, res.output
    # A new session in the same folder says what was interrupted and numbers on after it.
    res = runner.invoke(app, ["record", "--sim", "--num-episodes", "1", "--seconds", "0.6", "--sim-scale", "0.1",
                              "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert "interrupted recording" in res.stderr and str(part) in res.stderr.replace("\n", "")
    assert json.loads(res.stdout)["episodes"][0]["file"].endswith("episode_000001.mcap")


def test_keys_start_keep_mark_and_discard(tmp_path: Path) -> None:
    """Each key goes in once the recorder says it waits for it (its status lines on stderr), so a slow start
    on a loaded machine can neither bunch the keys together nor leave an episode without messages."""
    import queue
    import threading

    out = tmp_path / "rec"
    cmd = [sys.executable, "-m", "tactool", "record", "--sim", "--seconds", "20", "--sim-scale", "0.1",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdin, stderr = proc.stdin, proc.stderr
    assert stdin is not None and stderr is not None  # for the type checker: PIPE
    lines: queue.Queue[str] = queue.Queue()
    seen: list[str] = []
    def pump() -> None:
        for line in stderr:
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()

    def wait_for(prefix: str) -> None:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                continue
            seen.append(line)
            if line.startswith(prefix):
                return
        raise AssertionError(f"no {prefix!r} line within 90 s; stderr so far:\n{''.join(seen)}")

    def key(k: str) -> None:
        stdin.write(k + "\n")
        stdin.flush()

    try:
        wait_for("ready")
        key("s")  # start
        wait_for("recording episode 0")
        time.sleep(2.0)  # messages arrive
        key("s")  # stop and keep
        wait_for("ready")
        key("y")  # success, for the episode just kept
        key("s")  # start
        wait_for("recording episode 1")
        time.sleep(0.5)
        key("d")  # stop and discard
        wait_for("ready")
        key("q")
        proc.communicate(timeout=60)
    finally:
        proc.kill()  # never left running by a failure
    assert proc.returncode == 0, "".join(seen)
    eps = [json.loads(line) for line in (out / "recording.jsonl").read_text().splitlines()]
    assert [(e["kept"], e["success"]) for e in eps] == [(True, True), (False, None)]
    assert eps[0]["check"]["status"] != "error", eps[0]["check"]
    assert (out / "episode_000000.mcap").is_file()
    assert (out / "discarded/episode_000001.mcap.discarded").is_file()
    with McapSource(out / "episode_000000.mcap") as src:
        assert src.episode == {"success": True}


def test_spacemouse_buttons_act_on_their_press() -> None:
    c = Control(spacemouse={"start_stop": 0, "discard": 1})

    def joy(*buttons: int) -> Record:
        return Record(TOPIC_JOY, "joy", 0, 0, 0, "", (np.zeros(6), np.array(buttons, np.int32)))

    for b in [(0, 0), (1, 0), (1, 0), (0, 0), (0, 1), (0, 1), (1, 1)]:
        c.observe(joy(*b))
    assert [c.next(), c.next(), c.next(), c.next()] == [Event.TOGGLE, Event.DISCARD, Event.TOGGLE, None]
    unmapped = Control()
    unmapped.observe(joy(1, 1))
    assert unmapped.next() is None


@pytest.mark.parametrize(("devices", "message"), [
    ("  - {driver: webcam, role: wrist}\n", "devices[0]: unknown driver 'webcam'"),
    ("  - {driver: sim, role: elbow}\n", "devices[0]: unknown role 'elbow'"),
    ("  - {driver: sim, role: wrist}\n  - {driver: sim, role: wrist}\n", "devices[1]: role wrist is already"),
    ("  - {driver: sim, role: wrist}\n  - {driver: realsense, role: third_person}\n", "cannot be mixed"),
    ("", "non-empty `devices:` list"),
])
def test_rig_file_errors_name_the_file_and_entry(tmp_path: Path, devices: str, message: str) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("version: 1\ndevices:\n" + devices)
    with pytest.raises(RigError, match=r"rig\.yaml") as err:
        load_rig(rig)
    assert message in str(err.value)
    res = runner.invoke(app, ["record", "--rig", str(rig), "--out", str(tmp_path / "o"), "--num-episodes", "1",
                              "--seconds", "1"])
    assert res.exit_code == 1 and message in str(res.exception)


def test_cli_refuses_unclear_requests(tmp_path: Path) -> None:
    for args, message in [([], "--rig RIG.yaml or --sim"), (["--sim", "--num-episodes", "2"], "needs --seconds"),
                          (["--sim", "--compression", "brotli"], "'brotli' is not one of")]:
        res = runner.invoke(app, ["record", "--out", str(tmp_path / "o"), *args])
        assert res.exit_code == 2 and message in res.output, res.output  # usage errors
    if sys.platform != "darwin":  # no display: the viewer cannot open, the file can be written instead
        res = runner.invoke(app, ["record", "--out", str(tmp_path / "o"), "--sim", "--preview", "--num-episodes", "1",
                                  "--seconds", "1"], env={"DISPLAY": None, "WAYLAND_DISPLAY": None})
        assert res.exit_code == 1 and "needs a display" in str(res.exception) and "--preview-save" in str(
            res.exception), res.output
    assert not (tmp_path / "o").exists()


def test_live_table_shows_rates_drops_and_stalls() -> None:
    from io import StringIO

    from rich.console import Console

    from tactool.cli.record import LiveUi

    buf = StringIO()
    ui = LiveUi(Console(file=buf, force_terminal=True, width=120))
    ui.status("recording episode 0")
    ui.rows("episode 0", [{"topic": TOPIC_TAC_L, "rate_hz": 0, "nominal_hz": 30.0, "count": 12, "dropped": 3,
                           "stalled": True},
                          {"topic": TOPIC_JOY, "rate_hz": 4, "nominal_hz": None, "count": 9, "dropped": 0,
                           "stalled": False}])
    ui.live.refresh()
    ui.warn(f"{TOPIC_TAC_L} stalled: no message for 0.30 s")
    ui.close()
    out = buf.getvalue()
    assert TOPIC_TAC_L in out and "stalled" in out and "on change" in out and "recording episode 0" in out


def test_a_burst_of_keys_is_taken_one_event_at_a_time(tmp_path: Path) -> None:
    """Keys that arrive together (a pipe, a busy machine) each act in turn; none is lost with the one before."""
    import threading

    control = Control()
    for ev in (Event.TOGGLE, Event.TOGGLE, Event.SUCCESS, Event.TOGGLE, Event.DISCARD, Event.QUIT):
        control.push(ev)
    rig = sim_rig(SynthConfig(episodes=1, seconds=30.0, scale=0.1), paced=True)
    out: list[list[tuple[bool, bool | None]]] = []
    t = threading.Thread(target=lambda: out.append([(r.kept, r.success) for r in Recorder(
        rig, RecordOptions(out=tmp_path / "rec"), control, PlainUi(quiet=True)).run()]))
    t.start()
    t.join(60)
    assert not t.is_alive(), "the recorder did not quit"
    assert out == [[(True, True), (False, None)]]


def test_a_disk_that_refuses_stops_the_recording_and_leaves_the_part(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from tactool.record import mcapfile

    write = mcapfile.EpisodeFile.write
    calls = {"n": 0}

    def failing(self: mcapfile.EpisodeFile, rec: Record) -> None:
        calls["n"] += 1
        if calls["n"] > 60:
            raise OSError(28, "No space left on device")
        write(self, rec)

    monkeypatch.setattr(mcapfile.EpisodeFile, "write", failing)
    rig = sim_rig(CFG, paced=False)
    results = Recorder(rig, RecordOptions(out=tmp_path / "rec", episodes=2), Control(), PlainUi(quiet=True)).run()
    assert len(results) == 1  # the second episode is not started on a full disk
    check = results[0].check
    assert check["status"] == "error" and any("No space left" in p and "episode_000000.mcap.part" in p
                                              for p in check["problems"]), check["problems"]
    assert results[0].path == tmp_path / "rec/episode_000000.mcap.part" and results[0].path.is_file()
    assert not (tmp_path / "rec/episode_000000.mcap").exists()
    line = json.loads((tmp_path / "rec/recording.jsonl").read_text())
    assert line["file"].endswith(".mcap.part") and line["check"]["status"] == "error"


def test_simulated_rig_refuses_another_rig() -> None:
    """The simulated devices are the standard rig's: asked for another rig, it says so instead of replaying
    the standard one under the other's name."""
    with pytest.raises(ValueError, match=r"robot='arm6' is not simulated"):
        sim_rig(SynthConfig(robot="arm6"))
