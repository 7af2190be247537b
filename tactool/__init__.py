"""tactool: visuo-tactile teleop logs -> LeRobot v3.0 datasets with the Dream-Tac contact gate."""

__version__ = "0.1.0"
