"""Field checks shared by the decoders: a malformed message gives a MessageError naming the field, never a
TypeError or OverflowError from deep inside numpy.

Message objects come from rosbags, mcap_ros2 or tactool's own records; their fields are read by name, so any
of them may be missing or of an unexpected type in a damaged or foreign log.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.errors import MessageError

__all__ = ["MessageError"]

INT64_MAX = 2**63 - 1


def show(value: Any) -> str:
    """A short description of an unexpected value for an error message (never the whole image buffer)."""
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


def get(msg: Any, name: str, what: str) -> Any:
    """`msg.name`, required."""
    try:
        return getattr(msg, name)
    except AttributeError:
        raise MessageError(f"{what} has no field {name!r}") from None


def integer(value: Any, what: str) -> int:
    """An integer field (Python or numpy int; bool, float and text are not integers)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise MessageError(f"{what} is {show(value)}, expected an integer")
    return int(value)


def number(value: Any, what: str) -> float:
    """A scalar numeric field as float; NaN/inf pass (callers decide), text and huge ints do not."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise MessageError(f"{what} is {show(value)}, expected a number")
    try:
        return float(value)
    except OverflowError:  # an int beyond float range
        raise MessageError(f"{what} is {show(value)}, beyond the range of a float") from None


def numeric_array(value: Any, what: str) -> npt.NDArray[Any]:
    """A flat array of a sequence of numbers (bool, int or float; not text, None or nested ragged lists)."""
    if isinstance(value, str | bytes | bytearray | memoryview | dict):
        raise MessageError(f"{what} is {show(value)}, expected a sequence of numbers")
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError, OverflowError) as err:  # numpy's answer to ragged or mixed sequences
        raise MessageError(f"{what} is not a sequence of numbers ({err})") from None
    if arr.ndim == 0:
        raise MessageError(f"{what} is {show(value)}, expected a sequence of numbers")
    if arr.dtype.kind not in "biuf":  # object (None, huge ints), text, complex, ...
        raise MessageError(f"{what} holds {arr.dtype} values, expected numbers")
    return arr.reshape(-1)
