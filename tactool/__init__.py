"""tactool: visuo-tactile teleop logs -> LeRobot v3.0 datasets with the Dream-Tac contact gate."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tactool")  # pyproject.toml is the one source
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
