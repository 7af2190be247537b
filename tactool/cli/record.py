"""`tactool record`: record the rig (or the simulated rig) into one MCAP file per episode."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape

from tactool.choices import Compression, SynthTaskOrMixed
from tactool.cli.common import JsonOpt, err_console, print_json, usage_error


class LiveUi:
    """A rich table of the streams (rate over the last second, count, drops) redrawn 4 times a second,
    warnings and episode summaries printed above it."""

    def __init__(self, console: Console | None = None) -> None:
        from rich.live import Live

        self.live = Live(console=console or err_console, refresh_per_second=4, transient=True)
        self.live.start()
        self._status = ""
        self._last = 0.0

    def status(self, text: str) -> None:
        self._status = text
        self.live.update(f"[bold]{escape(text)}[/bold]")

    def warn(self, text: str) -> None:
        self.live.console.print(f"[yellow]warning[/yellow] {escape(text)}")

    def rows(self, title: str, rows: list[dict[str, Any]]) -> None:
        from rich.table import Table

        if time.monotonic() - self._last < 0.25:
            return
        self._last = time.monotonic()
        table = Table(title=f"{escape(self._status)} · {escape(title)}", title_justify="left")
        for col in ("topic", "Hz", "nominal", "messages", "dropped", ""):
            table.add_column(col, justify="left" if col == "topic" else "right")
        for r in rows:
            nominal = "on change" if r["nominal_hz"] is None else f"{r['nominal_hz']:g}"
            flag = "[red]stalled[/red]" if r["stalled"] else ""
            table.add_row(r["topic"], str(r["rate_hz"]), nominal, str(r["count"]), str(r["dropped"]), flag)
        self.live.update(table)

    def episode(self, result: Any) -> None:
        _print_episode(self.live.console.print, result)

    def close(self) -> None:
        self.live.stop()


class PlainUi:
    """Lines on stderr: warnings and one summary per episode (no live table); `quiet` keeps the warnings."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def status(self, text: str) -> None:
        if not self.quiet:
            err_console.print(escape(text))

    def warn(self, text: str) -> None:
        err_console.print(f"[yellow]warning[/yellow] {escape(text)}")

    def rows(self, title: str, rows: list[dict[str, Any]]) -> None:
        return None

    def episode(self, result: Any) -> None:
        if not self.quiet:
            _print_episode(err_console.print, result)

    def close(self) -> None:
        return None


def _print_episode(out: Any, r: Any) -> None:
    c = r.check
    colour = {"ok": "green", "warning": "yellow", "error": "red"}[c["status"]]
    verdict = "kept" if r.kept else "discarded"
    outcome = {True: ", success", False: ", failure", None: ""}[r.success]
    contact = {True: "contact seen", False: "no contact", None: "no tactile"}[c["contact"]]
    out(f"episode {r.index} {verdict}{outcome}: [{colour}]{c['status']}[/{colour}], {c['seconds']:.1f} s, "
        f"{contact} -> {escape(str(r.path))}")
    for line in c["problems"]:
        out(f"  [red]problem[/red] {escape(line)}")
    for line in c["warnings"]:
        out(f"  [yellow]warning[/yellow] {escape(line)}")


def record(
    out: Path = typer.Option(..., "--out", "-o", help="Folder for the episode files (created; episodes already "
                             "there are kept and numbering goes on after them)."),
    task: str = typer.Option(None, "--task", "-t", help="Task text stored with every episode (the simulated "
                             "rig's own task text otherwise)."),
    operator: str = typer.Option(None, "--operator", help="Who teleoperates; stored with every episode."),
    rig_file: Path = typer.Option(None, "--rig", help="Rig file: the devices and their roles (docs/RECORD.md)."),
    sim: bool = typer.Option(False, "--sim", help="Record the simulated rig (synthetic devices in real time)."),
    episodes: int = typer.Option(None, "--num-episodes", "-n", min=1, help="Record this many episodes of --seconds "
                                 "each with no person at the controls."),
    seconds: float = typer.Option(None, "--seconds", "-s", min=0.5, help="Length of each episode with "
                                  "--num-episodes; otherwise the longest an episode may run."),
    sim_task: Annotated[SynthTaskOrMixed, typer.Option("--sim-task", help="The simulated rig's task (as tactool "
                                                       "synth --task).")] = "peel-cucumber",
    sim_scale: float = typer.Option(0.25, "--sim-scale", min=0.05, max=1.0, help="The simulated images' "
                                    "resolution factor (1.0 = 640x480 cameras)."),
    seed: int = typer.Option(0, "--seed", help="The simulated rig's random seed."),
    preview: bool = typer.Option(False, "--preview", help="Show the recording live in the Rerun viewer."),
    preview_save: Path = typer.Option(None, "--preview-save", help="Save the live preview to this .rrd file."),
    chunk_mib: float = typer.Option(1.0, "--chunk-mib", min=0.01, help="MCAP chunk size: a crash loses at most "
                                    "the chunk in progress (and at most --flush-s seconds)."),
    flush_s: float = typer.Option(1.0, "--flush-s", min=0.05, help="Longest time between flushes."),
    compression: Annotated[Compression, typer.Option("--compression", help="Compression of each MCAP "
                                                     "chunk.")] = "none",
    as_json: JsonOpt = False,
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No live table; warnings only."),
) -> None:
    """Record episodes from the rig into one MCAP file each (ROS2 messages; `tactool convert OUT` reads them).

    Each message keeps the device's timestamp (header stamp) and the host receive time (log time). While
    recording, the streams' rates and drops are shown live and a stalled stream is reported at once;
    after each episode a quick check (every stream present, rates, dropped frames, contact seen) is
    printed and stored in the file and in OUT/recording.jsonl.

    Keys: space/s start, or stop and keep; d stop and discard; y/n success/failure; q quit.

    Examples:

      tactool record --sim --num-episodes 3 --seconds 10 --out day1/

      tactool record --rig rig.yaml --task "peel the cucumber" --operator alice --out day1/

      tactool record --sim --preview --out try/    # then space to start, space to stop

      tactool convert day1/ --out day1_dataset
    """
    if sim == (rig_file is not None):
        raise usage_error("give either --rig RIG.yaml or --sim", "--rig", "--sim")
    if episodes is not None and seconds is None:
        raise usage_error("--num-episodes needs --seconds (how long each episode runs)", "--seconds")
    if preview and preview_save is not None:
        raise usage_error("give --preview or --preview-save, not both", "--preview", "--preview-save")

    from tactool.errors import TactoolError
    from tactool.record.control import Control, keyboard
    from tactool.record.recorder import Recorder, RecordOptions
    from tactool.record.rig import load_rig, sim_rig
    from tactool.synth import SynthConfig
    from tactool.viz.session import default_sink

    if preview and default_sink() != "spawn":
        raise TactoolError("--preview opens the Rerun viewer, which needs a display (DISPLAY and WAYLAND_DISPLAY "
                           "are unset); use --preview-save FILE.rrd and open the file with `rerun FILE.rrd`")
    if out.exists() and not out.is_dir():
        raise TactoolError(f"{out}: exists and is not a folder")
    length = seconds if seconds is not None else 600.0
    cfg = SynthConfig(episodes=episodes or 1, seconds=length, task=sim_task, seed=seed, scale=sim_scale)
    try:
        cfg.validate()
    except ValueError as err:
        raise TactoolError(f"simulated rig: {err}") from err
    rig = sim_rig(cfg) if sim else load_rig(rig_file, cfg)
    opts = RecordOptions(out=out, task=task, operator=operator, episodes=episodes, seconds=seconds,
                         chunk_bytes=int(chunk_mib * 2**20), flush_s=flush_s, compression=compression,
                         preview="spawn" if preview else None if preview_save is None else str(preview_save))
    control = Control(None if episodes is not None else keyboard(), (rig.control or {}).get("spacemouse"))
    ui: LiveUi | PlainUi = PlainUi(quiet or as_json) if quiet or as_json or not err_console.is_terminal else LiveUi()
    try:
        results = Recorder(rig, opts, control, ui).run()
    finally:
        control.close()
        ui.close()
    if as_json:
        print_json({"out": str(out), "episodes": [r.to_json() for r in results]})
    if any(r.kept and r.check["status"] == "error" for r in results):  # a kept episode misses a stream
        raise typer.Exit(1)
