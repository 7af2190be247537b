"""Small helpers shared by the sources."""

from __future__ import annotations


def describe(err: BaseException) -> str:
    """An exception as one line, its type included (third-party messages are often bare, e.g. KeyError: 3)."""
    name = type(err).__name__
    if name == "error":  # struct.error, zlib.error, ...: the bare name says nothing
        name = f"{type(err).__module__}.{name}"
    text = str(err).strip()
    return f"{name}: {text}" if text else name
