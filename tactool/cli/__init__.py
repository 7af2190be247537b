"""The `tactool` command line: one typer app, one module per command group.

Heavy libraries (lerobot, torch, cv2) are imported inside the commands so that `tactool --help` is instant.
"""

from __future__ import annotations

import os
import sys
import traceback

import typer

from tactool.cli import convert as convert_cmd
from tactool.cli import curate as curate_cmd
from tactool.cli import demo as demo_cmd
from tactool.cli import evaluate as eval_cmd
from tactool.cli import experiment as experiment_cmd
from tactool.cli import export as export_cmd
from tactool.cli import gate as gate_cmd
from tactool.cli import inspect as inspect_cmd
from tactool.cli import latent as latent_cmd
from tactool.cli import push as push_cmd
from tactool.cli import record as record_cmd
from tactool.cli import stats as stats_cmd
from tactool.cli import synth as synth_cmd
from tactool.cli import train as train_cmd
from tactool.cli import validate as validate_cmd
from tactool.cli import view as view_cmd

app = typer.Typer(
    name="tactool",
    help="Visuo-tactile teleop logs -> LeRobot v3.0 datasets with the Dream-Tac contact gate.\n\n"
         "Start with `tactool demo`, then `tactool convert LOGS... --out DATASET`, `tactool inspect` and "
         "`tactool stats DATASET --out REPORT`.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("synth")(synth_cmd.synth)
app.command("record")(record_cmd.record)
app.command("convert")(convert_cmd.convert)
app.add_typer(convert_cmd.cluster_app, name="cluster")
app.command("inspect")(inspect_cmd.inspect)
app.add_typer(gate_cmd.app, name="gate")
app.command("stats")(stats_cmd.stats)
app.add_typer(curate_cmd.app, name="curate")
app.command("view")(view_cmd.view)
app.add_typer(latent_cmd.app, name="latent")
app.command("tsne")(latent_cmd.tsne)
app.command("train")(train_cmd.train)
app.command("infer")(eval_cmd.infer)
app.command("eval")(eval_cmd.evaluate)
app.command("calibrate-cache")(eval_cmd.calibrate_cache)
app.add_typer(experiment_cmd.app, name="experiment")
app.add_typer(export_cmd.app, name="export")
app.command("demo")(demo_cmd.demo)
app.command("validate")(validate_cmd.validate)
app.command("push")(push_cmd.push)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        import tactool

        try:
            lerobot = version("lerobot")
        except PackageNotFoundError:
            lerobot = "not installed"
        typer.echo(f"tactool {tactool.__version__} (lerobot {lerobot}, Python {sys.version.split()[0]})")
        raise typer.Exit()


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors (before or after the "
                                     "command)."),
          version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print tactool's version (and lerobot's) and exit.")) -> None:
    if debug:
        os.environ["TACTOOL_DEBUG"] = "1"


def main() -> None:
    """Exit status (tactool.errors.EXIT_CODES, README's table): 2 for a malformed command line (typer prints the
    usage: a bad choice or number, flags that contradict each other; commands raise
    tactool.cli.common.usage_error), 1 for data that cannot be used (a TactoolError, printed as one line: a log
    or dataset that cannot be read or fails its checks, a refused overwrite), 3 when a conversion rejected some
    logs and wrote the rest, 130 after Ctrl-C."""
    from tactool.errors import EXIT_INTERRUPTED, TactoolError, one_line

    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tactool never reaches a model hub
    args = sys.argv[1:]
    if "--debug" in args:  # before the command or after it
        os.environ["TACTOOL_DEBUG"] = "1"
        args = [a for a in args if a != "--debug"]
    try:
        app(args=args)
    except TactoolError as err:
        if os.environ.get("TACTOOL_DEBUG"):
            traceback.print_exc()
        from rich.markup import escape

        from tactool.cli.common import err_console

        err_console.print(f"[red]error:[/red] {escape(one_line(str(err), 2000))}")
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        sys.exit(EXIT_INTERRUPTED)
