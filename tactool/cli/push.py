"""`tactool push DATASET --repo-id USER/NAME`: the dataset to the Hugging Face Hub, with its dataset card."""

from __future__ import annotations

import sys
from contextlib import nullcontext
from pathlib import Path

import typer
from rich.markup import escape

from tactool.cli.common import JsonOpt, console, err_console, print_json, usage_error


def push(
    dataset: Path = typer.Argument(..., help="LeRobot v3.0 dataset folder (tactool's, or any)."),
    repo_id: str = typer.Option(..., "--repo-id", help="Dataset repository on the Hub: USER/NAME or ORG/NAME "
                                "(created if missing)."),
    private: bool = typer.Option(False, "--private", help="Create the repository private (default: public, or "
                                 "the organisation's default)."),
    tags: str | None = typer.Option(None, "--tags", help="More card tags, comma-separated (LeRobot, tactile, "
                                    "visuo-tactile and tactool are always there)."),
    branch: str | None = typer.Option(None, "--branch", help="Push to this branch (created if missing); "
                                      "default: main."),
    license_: str = typer.Option("apache-2.0", "--license", help="License identifier of the card (one the Hub "
                                 "knows, e.g. apache-2.0, cc-by-4.0, mit)."),
    codec_error: Path | None = typer.Option(None, "--codec-error", help="Show these codec-error numbers on the "
                                            "card: the output of `tactool gate codec-error DATASET --json`."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the card and the files that would be uploaded, "
                                 "with their sizes; nothing reaches the network."),
    as_json: JsonOpt = False,
) -> None:
    """Upload a dataset to the Hugging Face Hub with lerobot's push_to_hub, meta/tactool/ included.

    The card (README.md) is lerobot's, with a description built from the dataset's metadata and statistics.
    The only command that goes online: it needs a write token (`hf auth login`, or HF_TOKEN).

    Examples:

      tactool push datasets/peel --repo-id you/peel --dry-run

      tactool push datasets/peel --repo-id you/peel --private --tags franka,peeling

      tactool gate codec-error datasets/peel --json > codec.json

      tactool push datasets/peel --repo-id you/peel --codec-error codec.json
    """
    from tactool.dataset.location import check_repo_id
    from tactool.interop.hub import PushOptions, make_plan
    from tactool.interop.hub import push as push_dataset

    try:
        check_repo_id(repo_id)
    except ValueError as err:
        raise usage_error(str(err), "--repo-id") from err
    extra = tuple(t.strip() for t in (tags or "").split(",") if t.strip())
    opts = PushOptions(repo_id=repo_id, private=private, tags=extra, branch=branch or None, license=license_,
                       codec_error=codec_error)
    if dry_run:
        with nullcontext() if as_json else err_console.status("reading the dataset"):
            plan = make_plan(dataset, opts)
        if as_json:
            print_json({**plan.to_dict(), "dry_run": True})
            return
        sys.stdout.write(plan.card.rstrip("\n") + "\n\n")
        total = sum(f.bytes for f in plan.files)
        console.print(f"[bold]dry run[/bold]: {len(plan.files)} files, {total / 1e6:.1f} MB would go to "
                      f"{escape(repo_id)}{f' (branch {escape(branch)})' if branch else ''}, then the card above as "
                      "README.md:")
        for f in plan.files:
            console.print(f"  {f.bytes:>12,}  {escape(f.path)}")
        return
    with nullcontext() if as_json else err_console.status(f"pushing {escape(str(dataset))} to {escape(repo_id)}"):
        summary = push_dataset(dataset, opts)
    if as_json:
        print_json(summary)
        return
    console.print(f"{escape(str(dataset))} -> {escape(summary['url'])}: {summary['files']} files, "
                  f"{summary['bytes'] / 1e6:.1f} MB and the card, in {summary['seconds']:.1f} s")

