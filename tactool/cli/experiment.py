"""`tactool experiment ablation`: the paper's ablation on the synthetic task where touch decides the motion."""

from __future__ import annotations

from pathlib import Path

import typer

from tactool.cli.common import JsonOpt, QuietOpt, console, err_console, print_json, usage_error

app = typer.Typer(help="Experiments with the world action model.", no_args_is_help=True)


@app.command("ablation")
def ablation(
    out: Path = typer.Option(Path("ablation"), "--out", "-o", help="Folder for the dataset, the runs, "
                             "results.json and table.md (a dataset already there is reused)."),
    steps: int = typer.Option(1500, "--steps", min=1, help="Training steps per variant."),
    train_episodes: int = typer.Option(24, "--train-episodes", min=1),
    val_episodes: int = typer.Option(8, "--val-episodes", min=1),
    seconds: float = typer.Option(6.0, "--seconds", min=2.0),
    batch: int = typer.Option(16, "--batch", min=1),
    seeds: str = typer.Option("0,1,2", "--seeds", help="Training seeds (comma-separated); the table gives mean "
                              "and standard deviation over them."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Train visual-wam, vt-wam and vt-wam-bias (tiny, CPU, three seeds) on synthetic play-mahjong whose
    motion depends on a cue only the tactile sensors see, and compare their open-loop action errors on
    held-out episodes (about 30 minutes on 2 cores with the defaults; finished runs are reused).

    Examples:

      tactool experiment ablation --out ablation

      tactool experiment ablation --out quick --steps 200 --train-episodes 6 --val-episodes 2 --seeds 0
    """
    from tactool.model.experiment import AblationOptions, run_ablation, table

    try:
        chosen = tuple(int(x) for x in seeds.split(",") if x.strip())
    except ValueError as err:
        raise usage_error(f"{seeds!r}: give integers separated by commas, e.g. 0,1,2", "--seeds") from err
    opts = AblationOptions(train_episodes=train_episodes, val_episodes=val_episodes, seconds=seconds, steps=steps,
                           batch=batch, seeds=chosen)
    res = run_ablation(out, opts, log=(lambda s: None) if quiet or as_json else (lambda s: err_console.print(s)))
    if as_json:
        print_json(res)
    else:
        console.print(table(res["rows"]))
