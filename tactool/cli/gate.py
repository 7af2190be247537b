"""`tactool gate`: recompute the contact gate on a dataset (the default command), `codec-error`, `calibrate`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from typer.core import TyperGroup

from tactool.cli.common import (
    EpisodesOpt,
    InPlaceOpt,
    JsonOpt,
    NewDatasetOpt,
    OverwriteOpt,
    QuietOpt,
    RepoIdOpt,
    RootOpt,
    console,
    dataset_arg,
    err_console,
    index_list,
    out_or_in_place,
    print_json,
    progress_bar,
    usage_error,
)

LEFT_HELP = "Left tactile feature (default: the contract's observation.tactile.left)."
RIGHT_HELP = "Right tactile feature (default: the contract's observation.tactile.right)."
TACTILE_HELP = ("A tactile feature to compute rho from (repeatable; rho is the max over them). Default: every "
                "observation.tactile.* feature, else the camera features whose name says tactile (tactile, gel, "
                "digit, xense, sensor_<serial>, ...).")


class _DefaultApply(TyperGroup):
    """`tactool gate DATASET ...` runs `tactool gate apply DATASET ...`."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["apply", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(cls=_DefaultApply, no_args_is_help=True, add_completion=False, help=(
    "The contact gate of a dataset: recompute it, measure codec error, calibrate m and s.\n\n"
    "  tactool gate DATASET --out NEW      recompute delta/rho/gate (same as `tactool gate apply`)\n\n"
    "  tactool gate codec-error DATASET    rho from decoded video against rho on the raw frames\n\n"
    "  tactool gate calibrate DATASET      m and s from the data's quiescent frames"))


def _params(params_file: Path | None, **given: float | None) -> tuple[Any, dict[str, Any] | None]:
    from dataclasses import replace

    from tactool.contact.params_file import load_params_file, validate
    from tactool.core.gate import GateParams
    from tactool.errors import TactoolError

    base, cal = (GateParams(), None) if params_file is None else load_params_file(params_file)
    explicit = {k: v for k, v in given.items() if v is not None}
    p = replace(base, **explicit)
    if explicit:
        options = ["--" + k.replace("_", "-") for k in explicit]
        try:
            validate(p, "/".join(options))
        except TactoolError as err:  # only the values given on the command line can be at fault
            raise usage_error(str(err)) from err
        if cal is not None and {"m", "s"} & set(explicit):
            cal = {**cal, "overridden": sorted(explicit)}
    return p, cal


@app.command("apply")
def apply(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="LeRobot v3.0 dataset folder. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    tactile: list[str] | None = typer.Option(None, "--tactile", help=TACTILE_HELP),
    left: str | None = typer.Option(None, "--left", help=LEFT_HELP),
    right: str | None = typer.Option(None, "--right", help=RIGHT_HELP),
    params_file: Path | None = typer.Option(None, "--params", help="Gate parameters file (`gate calibrate "
                                            "--write`); options below override it."),
    m: float | None = typer.Option(None, "--m", help="Sigmoid centre m [default: 0.002, the paper's]."),
    s: float | None = typer.Option(None, "--s", help="Scale s [default: 0.001]."),
    k: float | None = typer.Option(None, "--k", help="Slope k [default: 4]."),
    eps: float | None = typer.Option(None, "--eps", help="eps [default: 1e-6]."),
    g_min: float | None = typer.Option(None, "--g-min", help="Lower gate bound [default: 0.15]."),
    g_max: float | None = typer.Option(None, "--g-max", help="Upper gate bound [default: 1.0]."),
    resize: int | None = typer.Option(None, "--resize", min=8, help="Compute rho on frames resized to N x N "
                                      "(the authors' code uses 224); default: the stored frames."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Add or recompute observation.contact.delta/rho/gate (and the contact phases) of a dataset.

    Works on any LeRobot v3.0 dataset, also one tactool did not write. Frames stored as video are decoded,
    so the codec's noise becomes part of rho (the manifest says so). Nothing else in the dataset changes.

    Examples:

      tactool gate ds --out ds-gated

      tactool gate ds --out ds-224 --resize 224

      tactool gate ds --in-place --params gelsight.json

      tactool gate other_ds --out other_gated --left observation.images.gel_l --right observation.images.gel_r

      tactool gate xense_ds --out gated --tactile observation.images.sensor_OG000344 \
        --tactile observation.images.sensor_OG000345
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from tactool.contact.recompute import RegateOptions, recompute
    from tactool.contact.views import resolve_views
    from tactool.dataset.meta import info

    out_or_in_place(out, in_place)
    params, cal = _params(params_file, m=m, s=s, k=k, eps=eps, g_min=g_min, g_max=g_max)
    views = resolve_views(dataset, info(dataset)["features"], tactile or (), left, right)
    opts = RegateOptions(views=views, params=params, resize=resize, calibration=cal, in_place=in_place,
                         overwrite=overwrite)
    with progress_bar(quiet or as_json) as bar:
        task = bar.add_task(f"gate {dataset.name}", total=None)
        res = recompute(dataset, out, opts, lambda done, total: bar.update(task, completed=done, total=total))
    warning = operating_point_warning(res.rho_median, params, dataset)
    summary = {"out": str(res.out), "backup": None if res.backup is None else str(res.backup),
               "views": views, "warnings": [warning] if warning else [],
               "episodes": res.episodes, "frames": res.frames, "storage": res.storage,
               "codec_noise": res.codec_noise, "rho_median": res.rho_median, "gate_mean": res.gate_mean,
               "params": params.to_dict(), "seconds": round(res.seconds, 2)}
    if as_json:
        print_json(summary)
        return
    console.print(f"wrote {escape(str(res.out))}: gate of {res.episodes} episode(s), {res.frames} frames in "
                  f"{res.seconds:.1f} s (rho median {res.rho_median:.3g}, mean g {res.gate_mean:.3f})")
    if res.backup is not None:
        console.print(f"the original is kept at {escape(str(res.backup))}")
    if res.codec_noise:
        err_console.print("[yellow]note:[/yellow] rho was computed from decoded video: the codec's noise is part "
                          "of it (measure it with `tactool gate codec-error`)")
    if warning:
        err_console.print(f"[yellow]warning:[/yellow] {escape(warning)}")


OFF_POINT = 10.0  # a median rho this many times below or above m leaves the gate at one of its bounds


def operating_point_warning(rho_median: float, params: Any, dataset: Path) -> str | None:
    """A warning when the recomputed rho sits far from the gate's operating point (its midpoint m): g then
    stays near g_min (or g_max) nearly everywhere and the constants do not fit this data."""
    m = float(params.m)
    if m <= 0 or rho_median <= 0:
        return None if rho_median > 0 else ("rho is 0 on every frame (t >= 1): the tactile frames never change; "
                                            "check the tactile features (--tactile)")
    ratio = rho_median / m
    if 1 / OFF_POINT <= ratio <= OFF_POINT:
        return None
    side = f"{1 / ratio:.0f}x below" if ratio < 1 else f"{ratio:.0f}x above"
    bound = "g_min" if ratio < 1 else "g_max"
    return (f"rho median {rho_median:.3g} is {side} the gate's midpoint m = {m:g}: g sits near {bound} almost "
            f"everywhere; fit m and s to this dataset with `tactool gate calibrate {dataset}`")


@app.command("codec-error")
def codec_error_cmd(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="Dataset whose tactile frames are stored as video. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    reference: Path | None = typer.Option(None, "--reference", "-r", help="A lossless copy of the dataset "
                                          "(--tactile-storage image); default: its source logs."),
    tactile: list[str] | None = typer.Option(None, "--tactile", help=TACTILE_HELP),
    left: str | None = typer.Option(None, "--left", help=LEFT_HELP),
    right: str | None = typer.Option(None, "--right", help=RIGHT_HELP),
    params_file: Path | None = typer.Option(None, "--params", help="Gate parameters file; default: the "
                                            "dataset's (its manifest), else the paper's."),
    resize: int | None = typer.Option(None, "--resize", min=8, help="Compare on frames resized to N x N."),
    episodes: EpisodesOpt = None,
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """How far rho from the stored (decoded) frames lies from rho on the raw frames.

    Prints the per-frame error distribution and the share of frames whose gate moves by more than 0.05.

    Examples:

      tactool gate codec-error ds

      tactool gate codec-error ds --reference ds-lossless --json
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from tactool.contact.codec_error import codec_error
    from tactool.contact.params_file import load_params_file
    from tactool.contact.views import resolve_views
    from tactool.dataset.meta import info
    from tactool.stats.gatestats import gate_params
    from tactool.stats.run import finite

    chosen = index_list(episodes)
    params = load_params_file(params_file)[0] if params_file else gate_params(dataset)[0]
    with progress_bar(quiet or as_json) as bar:
        task = bar.add_task(f"codec-error {dataset.name}", total=None)
        views = resolve_views(dataset, info(dataset)["features"], tactile or (), left, right)
        rep = codec_error(dataset, views, params, resize, reference, chosen,
                          lambda done, total: bar.update(task, completed=done, total=total))
    if as_json:
        print_json(finite(rep))
        return
    e, raw = rep["abs_error"], rep["rho_raw"]
    codec = rep["codec"] or {}
    console.print(f"{escape(str(rep['dataset']))} against {escape(str(rep['reference']))}: "
                  f"{rep['frames']} frames (t >= 1), "
                  f"storage {', '.join(sorted(set(rep['storage'].values())))}"
                  + (f", {codec.get('codec')} {codec.get('pix_fmt')} crf {codec.get('crf')}" if codec else ""))
    console.print(f"  rho raw:      median {raw['median']:.3e}  p90 {raw['p90']:.3e}")
    console.print(f"  rho decoded:  median {rep['rho_decoded']['median']:.3e}  p90 {rep['rho_decoded']['p90']:.3e}")
    console.print(f"  |error|:      median {e['median']:.3e}  p90 {e['p90']:.3e}  p99 {e['p99']:.3e}  "
                  f"max {e['max']:.3e}")
    console.print(f"  gate moved by more than {rep['gate_move_threshold']} on {rep['gate_moved_share']:.1%} of "
                  f"frames (median |dg| {rep['gate_abs_change']['median']:.3f})")


@app.command("calibrate")
def calibrate_cmd(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="Dataset with observation.contact.rho (run `tactool gate` first "
                                   "on one that lacks it). Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    rest: list[str] = typer.Option([], "--rest", help="Frames at rest, EPISODE:FIRST-LAST (repeatable); "
                                   "default: a robust rule finds them."),
    n_sigma: float = typer.Option(2.0, "--n-sigma", min=0.0, help="m = rest median + N sigma."),
    write: Path | None = typer.Option(None, "--write", help="Write the calibrated parameters to this "
                                      "file, for `tactool gate --params` and `tactool convert --gate-params`."),
    plot: Path | None = typer.Option(None, "--plot", help="Save the gate curves (paper vs calibrated) here "
                                     "(.png, .svg or .pdf)."),
    as_json: JsonOpt = False,
) -> None:
    """Estimate m and s from the data's quiescent frames and compare them with the paper's constants.

    m = median + N sigma of rho at rest, s = sigma (sigma = 1.4826 MAD). Shows the share of frames with
    g > 0.5 under both parameter sets.

    Examples:

      tactool gate calibrate ds --write gelsight.json --plot curves.png

      tactool gate calibrate ds --rest 0:0-60 --rest 3:0-45

      tactool convert logs/ --out ds2 --gate-params gelsight.json
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from tactool.contact.calibrate import RestSpec, calibrate
    from tactool.contact.params_file import write_params_file
    from tactool.core.gate import GateParams
    from tactool.errors import TactoolError
    from tactool.plotting import FORMATS
    from tactool.stats.gatestats import load_episodes
    from tactool.stats.run import finite

    try:
        specs = [RestSpec.parse(x) for x in rest]
    except ValueError as err:
        raise usage_error(str(err)) from err
    if plot is not None and plot.suffix.lstrip(".") not in FORMATS:
        raise usage_error(f"{plot}: use a .png, .svg or .pdf name", "--plot")
    try:
        eps = load_episodes(dataset)
        rep = calibrate({e.episode_index: e.rho for e in eps}, specs or None, n_sigma=n_sigma)
    except ValueError as err:
        raise TactoolError(f"{dataset}: {err}") from err
    rep["dataset"] = str(dataset)
    cal = {**rep["calibration"], "dataset": str(dataset)}
    params = GateParams.from_dict(rep["params"])
    if write is not None:
        write_params_file(write, params, cal)
        rep["written"] = str(write)
    if plot is not None:
        import numpy as np

        from tactool.stats import figures

        rho = np.concatenate([e.rho[1:] for e in eps])
        figures.gate_curve(rho, params, plot.with_suffix(""), (plot.suffix.lstrip("."),),
                           others=[("paper", GateParams())], title="calibrated vs paper")
        rep["plot"] = str(plot)
    if as_json:
        print_json(finite(rep))
        return
    pp, cp = rep["paper"], rep["params"]
    c, a = rep["calibration"], rep["above_half"]
    console.print(f"{escape(str(dataset))}: {c['rest_frames']} of {c['frames']} frames at rest ({c['method']})")
    console.print(f"  rest noise floor: median {c['rest_rho_median']:.3e}, sigma {c['rest_rho_sigma']:.3e}")
    console.print(f"  {'':12}{'m':>12}{'s':>12}{'g>0.5 all':>12}{'at rest':>10}{'active':>10}")
    for name, p, sh in (("paper", pp, a["paper"]), ("calibrated", cp, a["calibrated"])):
        console.print(f"  {name:12}{p['m']:>12.3e}{p['s']:>12.3e}{sh['all']:>12.1%}{sh['rest']:>10.1%}"
                      f"{sh['active']:>10.1%}")
    if write is not None:
        w = escape(str(write))
        console.print(f"wrote {w}: use it with `tactool gate {escape(str(dataset))} --params {w} --out ...` or "
                      f"`tactool convert ... --gate-params {w}`")
    if plot is not None:
        console.print(f"gate curves: {escape(str(plot))}")
