"""Logs -> one LeRobot dataset, one episode per log: the options (`options`), one log into one finished
shard (`onelog`, shared with the worker processes of tactool.convert.pool), and the run over all logs
(`batch`)."""

from tactool.convert.batch import convert
from tactool.convert.options import ConvertOptions, ConvertResult, Progress

__all__ = ["ConvertOptions", "ConvertResult", "Progress", "convert"]
