"""`tactool export`: a dataset out to the Dream-Tac authors' HDF5 layout or to tactool's folder format."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape

from tactool.cli.common import JsonOpt, OverwriteOpt, QuietOpt, console, count_bar, print_json, usage_error

app = typer.Typer(help="Export a dataset to other layouts: `dreamtac` (the authors' HDF5 episodes) or `folder` "
                       "(tactool's folder format, which `tactool convert` reads back).",
                  no_args_is_help=True)


def _report(summary: dict[str, Any], as_json: bool, what: str) -> None:
    if as_json:
        print_json(summary)
        return
    console.print(f"wrote {len(summary['episodes'])} {what}, {summary['frames']} frames, "
                  f"{summary['bytes'] / 1e6:.1f} MB to {escape(summary['out'])} in {summary['seconds']:.1f} s")


@app.command("dreamtac")
def dreamtac(
    dataset: Path = typer.Argument(..., help="LeRobot v3.0 dataset folder."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for episode_NNNNNN.hdf5 files (created)."),
    episodes: str | None = typer.Option(None, "--episodes", help="Episode indices and ranges, e.g. 0,2,5-7 "
                                        "(default: all)."),
    quality: int = typer.Option(95, "--quality", min=1, max=100, help="JPEG quality of the frames."),
    cameras: str | None = typer.Option(None, "--cameras", help="Camera names in the file, ROLE=NAME pairs over the "
                                       "defaults third_person=cam_high, wrist=cam_front, "
                                       "tactile_left=tactile_rectify_left, tactile_right=tactile_rectify_right."),
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """One HDF5 file per episode in the Dream-Tac authors' layout (tactool/schemas/dreamtac-hdf5.md).

    Frames are decoded from the dataset and JPEG-encoded; /puppet/joint, /puppet/gripper and /puppet/pose
    come from observation.state, /action from action, and tactool's extras (contact rho, gate, SpaceMouse)
    sit beside them where the authors' loader does not look. `tactool convert` reads the files back.

    Examples:

      tactool export dreamtac ds --out ds-hdf5

      tactool export dreamtac ds --out ep0 --episodes 0 --quality 90

      tactool export dreamtac ds --out h5 --cameras wrist=cam_left_wrist --overwrite --json
    """
    from tactool.errors import TactoolError
    from tactool.interop.common import parse_episodes
    from tactool.interop.dreamtac import export_dreamtac, parse_cameras

    try:
        chosen = parse_episodes(episodes)
        names = parse_cameras(cameras)
    except TactoolError as err:  # both read only the option's text
        raise usage_error(str(err)) from err
    with count_bar(quiet or as_json, "dreamtac") as update:
        res = export_dreamtac(dataset, out, episodes=chosen, quality=quality, cameras=names, overwrite=overwrite,
                              progress=update)
    _report({**res.to_dict(), "quality": quality, "cameras": names}, as_json, "HDF5 file(s)")


@app.command("folder")
def folder(
    dataset: Path = typer.Argument(..., help="LeRobot v3.0 dataset folder."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for one episode_NNNNNN/ folder per episode (created)."),
    episodes: str | None = typer.Option(None, "--episodes", help="Episode indices and ranges, e.g. 0,2,5-7 "
                                        "(default: all)."),
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """One folder per episode in tactool's folder format (tactool/schemas/folder-format.md), for people without ROS.

    Frames are PNG files (lossless: converting the folders back gives the pixels the dataset holds), with
    robot_state.csv (joints, gripper width, end-effector transform), episode.json, and spacemouse.csv where
    the dataset's gripper action came from the SpaceMouse buttons (gripper_close), so that converting the
    folders back derives the same action.

    Examples:

      tactool export folder ds --out ds-folders

      tactool export folder ds --out two --episodes 3,4 --json

      tactool export folder ds --out f && tactool convert f --out ds-again
    """
    from tactool.errors import TactoolError
    from tactool.interop.common import parse_episodes
    from tactool.interop.folder import export_folder

    try:
        chosen = parse_episodes(episodes)
    except TactoolError as err:  # reads only the option's text
        raise usage_error(str(err)) from err
    with count_bar(quiet or as_json, "folder") as update:
        res = export_folder(dataset, out, episodes=chosen, overwrite=overwrite, progress=update)
    _report(res.to_dict(), as_json, "episode folder(s)")
