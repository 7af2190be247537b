"""`tactool inspect`: a log (topics, rates, mapping) or a dataset (episodes, features, gate)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from tactool.cli.common import JsonOpt, console, print_json, usage_error


def inspect(
    path: Path = typer.Argument(..., help="A log (bag, MCAP, folder) or a LeRobot dataset folder."),
    as_json: JsonOpt = False,
    suggest_mapping: Path | None = typer.Option(None, "--suggest-mapping",
                                                help="Write a starter mapping file for this log (YAML)."),
) -> None:
    """Show what a log or a dataset holds.

    Examples:

      tactool inspect logs/episode_000000.mcap

      tactool inspect logs/run.bag --suggest-mapping rig.yaml

      tactool inspect datasets/peel --json
    """
    from tactool.dataset.reader import is_dataset, summarize
    from tactool.errors import TactoolError

    if not path.exists():
        raise TactoolError(f"{path}: no such file or folder")
    if is_dataset(path):
        if suggest_mapping is not None:
            raise usage_error(f"{path} is a dataset; a starter mapping is made from a log", "--suggest-mapping")
        summary = summarize(path)
        print_json(summary) if as_json else show_dataset(summary)
        return
    from tactool.inspect_log import inspect_log

    report = inspect_log(path)
    if suggest_mapping is not None:
        import yaml

        from tactool import mapping as mapping_mod
        from tactool.files import write_text  # numpy: not for `tactool --help`
        from tactool.sources import open_log

        with open_log(path) as src:
            starter = mapping_mod.suggest(src.topics(), path)
        write_text(suggest_mapping, yaml.safe_dump(starter, sort_keys=False))
        report["suggested_mapping_file"] = str(suggest_mapping)
    print_json(report) if as_json else _show_log(report)


def _show_log(r: dict[str, Any]) -> None:
    console.print(f"[bold]{escape(str(r.get('path')))}[/bold]  {r.get('format')}  {r.get('duration_s', 0):.2f} s  "
                  f"{r.get('size_bytes', 0) / 1e6:.1f} MB")
    t = Table("topic", "type", "count", "rate Hz")
    for tp in r.get("topics", []):
        rate = tp.get("rate_hz")
        t.add_row(escape(tp["name"]), tp["msgtype"], str(tp["count"]), "" if rate is None else f"{rate:.1f}")
    console.print(t)
    mp = r.get("mapping")
    if isinstance(mp, dict) and (mp.get("roles") or mp.get("cameras") or mp.get("tactile")):
        m = Table("stream", "topic", title="mapping")
        for name, topic in (mp.get("cameras") or {}).items():
            m.add_row(f"observation.images.{name}", topic)
        for name, topic in (mp.get("tactile") or {}).items():
            m.add_row(f"observation.tactile.{name}", topic)
        for role, topic in (mp.get("roles") or {}).items():
            m.add_row(role, topic)
        console.print(m)
    if r.get("left_out"):
        lo = Table("topic", "type", "why", title="not converted")
        for x in r["left_out"]:
            lo.add_row(escape(x["topic"]), x["msgtype"], escape(x["why"]))
        console.print(lo)
    if r.get("mapping_error"):
        console.print(f"[yellow]mapping:[/yellow] {escape(str(r['mapping_error']))}")
    if r.get("suggested_mapping_file"):
        console.print(f"starter mapping written to {r['suggested_mapping_file']}")


def show_dataset(s: dict[str, Any]) -> None:
    console.print(f"[bold]{escape(s['path'])}[/bold]  LeRobot {s['codebase_version']}  robot {s['robot_type']}  "
                  f"{s['fps']} fps")
    console.print(f"{s['episodes']} episodes, {s['frames']} frames, {s['duration_s']:.1f} s")
    t = Table("feature", "dtype", "shape")
    for k, f in s["features"].items():
        t.add_row(k, str(f["dtype"]), str(tuple(f["shape"]) if f["shape"] else ""))
    console.print(t)
    if s["tasks"]:
        console.print("tasks: " + escape("; ".join(s["tasks"])))
    g = s.get("gate")
    if g:
        console.print(f"gate: rho median {g['rho_median']:.2e}, p90 {g['rho_p90']:.2e}, mean {g['rho_mean']:.2e}; "
                      f"g mean {g['gate_mean']:.2f}, g > 0.5 on {100 * g['gate_above_0.5']:.0f}% of frames")
