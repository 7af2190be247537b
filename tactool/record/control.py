"""Episode control: the keyboard and, where the rig file maps them, the SpaceMouse buttons.

Keys (one key each, no Enter needed on a terminal; one per line when stdin is a pipe):
  space or s  start an episode / stop it and keep it
  d           stop and discard (the file moves to discarded/, nothing is deleted)
  y / n       mark the episode in progress, or the one just kept, a success / a failure
  q           stop (keeping the episode in progress) and quit
The SpaceMouse buttons named in the rig file's `control.spacemouse` (`start_stop`, `discard`) act on their
press like space and d.
"""

from __future__ import annotations

import enum
import queue
import sys
import threading
from collections.abc import Callable
from typing import IO, Any

from tactool.messages.records import TOPIC_JOY, Record


class Event(enum.Enum):
    TOGGLE = "start or stop and keep"
    DISCARD = "stop and discard"
    SUCCESS = "success"
    FAILURE = "failure"
    QUIT = "quit"


KEYS = {" ": Event.TOGGLE, "s": Event.TOGGLE, "d": Event.DISCARD, "y": Event.SUCCESS, "n": Event.FAILURE,
        "q": Event.QUIT}
HELP = "space/s start or stop+keep · d discard · y/n success/failure · q quit"


class Control:
    """Collects events from the keyboard (when `stream` is given) and the SpaceMouse buttons. On a terminal
    the keys are read without Enter or echo until `close()` restores it."""

    def __init__(self, stream: IO[str] | None = None, spacemouse: dict[str, Any] | None = None) -> None:
        self._events: queue.Queue[Event] = queue.Queue()
        self._buttons = {int(v): Event.TOGGLE if k == "start_stop" else Event.DISCARD
                         for k, v in (spacemouse or {}).items() if k in ("start_stop", "discard") and v is not None}
        self._pressed: tuple[int, ...] = ()
        self._restore: Callable[[], None] | None = None
        if stream is not None:
            tty = stream.isatty()
            if tty:
                self._restore = _cbreak(stream)
            threading.Thread(target=self._read, args=(stream, tty), name="record-keys", daemon=True).start()

    def _read(self, stream: IO[str], tty: bool) -> None:
        while True:
            text = stream.read(1) if tty else stream.readline()
            if not text:  # end of input: nothing more will come
                return
            key = text[0].lower()
            if key in KEYS:
                self._events.put(KEYS[key])

    def close(self) -> None:
        if self._restore is not None:
            self._restore()
            self._restore = None

    def observe(self, rec: Record) -> None:
        """A SpaceMouse Joy message: a button mapped in the rig file acts on its press (rising edge)."""
        if rec.topic != TOPIC_JOY or not self._buttons:
            return
        buttons = tuple(int(b) for b in rec.data[1])
        for index, event in self._buttons.items():
            was = self._pressed[index] if index < len(self._pressed) else 0
            if index < len(buttons) and buttons[index] and not was:
                self._events.put(event)
        self._pressed = buttons

    def push(self, event: Event) -> None:
        self._events.put(event)

    def next(self) -> Event | None:
        """The oldest event not yet taken, or None. One at a time: an event that ends an episode leaves
        the ones after it (the next start, a quit) for whoever waits next."""
        try:
            return self._events.get_nowait()
        except queue.Empty:
            return None


def _cbreak(stream: IO[str]) -> Callable[[], None] | None:
    """Single keys without Enter and without echo; returns what restores the terminal."""
    try:
        import termios
        import tty
    except ImportError:  # not a POSIX terminal
        return None
    fd = stream.fileno()
    old = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    return lambda: termios.tcsetattr(fd, termios.TCSADRAIN, old)


def keyboard() -> IO[str] | None:
    """stdin, when there is one to read keys from."""
    return None if sys.stdin is None or sys.stdin.closed else sys.stdin
