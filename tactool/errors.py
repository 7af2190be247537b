"""One small error tree. Every message names the file, and the topic / index / time where they apply."""

from __future__ import annotations

from pathlib import Path

MAX_REASON = 400

# Exit status of every command (README, "Exit status"; tactool.cli.main maps the errors to them).
EXIT_OK = 0
EXIT_ERROR = 1  # data that cannot be used: one `error:` line, nothing written (or checks that failed)
EXIT_USAGE = 2  # a malformed or contradictory command line: the usage is printed
EXIT_PARTIAL = 3  # some logs were rejected (each listed), the others converted and the dataset written
EXIT_INTERRUPTED = 130  # Ctrl-C: finished episodes are kept for --resume
EXIT_CODES = {EXIT_OK: "success", EXIT_ERROR: "error (data that cannot be used, or failed checks)",
              EXIT_USAGE: "malformed command line", EXIT_PARTIAL: "some logs rejected, the rest converted",
              EXIT_INTERRUPTED: "interrupted (Ctrl-C)"}


def one_line(text: str, limit: int = MAX_REASON) -> str:
    """Third-party messages can span lines (a whole message definition); errors are shown as one line."""
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


class TactoolError(Exception):
    """Base of every error tactool raises on purpose; the CLI prints its message as one line."""

    exit_code = 1


class SourceError(TactoolError):
    """A log cannot be opened or read."""

    def __init__(self, path: Path | str, reason: str, *, topic: str | None = None,
                 index: int | None = None, time_ns: int | None = None) -> None:
        self.path = Path(path)
        reason = one_line(reason)
        self.reason = reason
        self.topic = topic
        self.index = index
        self.time_ns = time_ns
        where = [str(path)]
        if topic is not None:
            where.append(f"topic {topic}")
        if index is not None:
            where.append(f"message {index}")
        if time_ns is not None:
            where.append(f"t={time_ns / 1e9:.3f}s")
        super().__init__(f"{', '.join(where)}: {reason}")


class MessageError(TactoolError, ValueError):
    """A message's fields cannot be decoded. The decoders do not know the file, topic or index; callers add
    them (a DecodeError in ingest). Also a ValueError, which is what those callers have always caught."""

    def __init__(self, reason: str) -> None:
        super().__init__(one_line(reason))


class DecodeError(SourceError):
    """A message cannot be turned into an array."""


class MappingError(TactoolError):
    """Topics cannot be mapped to roles, or a mapping file is invalid."""


class SyncError(TactoolError):
    """Streams cannot be put on a common grid."""


class DatasetError(TactoolError):
    """A dataset cannot be written, read or is not what it claims to be."""


class Interrupted(TactoolError):
    """The run was stopped (Ctrl-C); what was finished is kept for --resume."""

    exit_code = 130  # what a shell reports for SIGINT
