"""A progress line for long runs: rewritten in place on a terminal, plain lines otherwise.

On a terminal the line is redrawn with a carriage return (at most every `tty_every_s`); when
the output is a file, a pipe or a CI log, a ``\\r`` would only pile up unreadable text, so a
plain line is written at most every `plain_every_s` instead, and the final line always.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TextIO


def is_terminal(out: TextIO) -> bool:
    """True if `out` is a terminal (never raises: a closed or odd stream is not one)."""
    try:
        return bool(out.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class ProgressLine:
    """`update(text)` as often as you like; `done(text)` once at the end."""

    def __init__(
        self,
        out: TextIO | None,
        *,
        tty_every_s: float = 0.5,
        plain_every_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.out = out
        self.tty = out is not None and is_terminal(out)
        self.every_s = tty_every_s if self.tty else plain_every_s
        self._clock = clock
        self._last = clock()  # a run shorter than one interval prints only its last line

    def update(self, text: str) -> None:
        if self.out is None:
            return
        now = self._clock()
        if now - self._last < self.every_s:
            return
        self._last = now
        if self.tty:
            print(f"\r{text}", end="", file=self.out, flush=True)
        else:
            print(text, file=self.out, flush=True)

    def done(self, text: str) -> None:
        if self.out is not None:
            print(f"\r{text}" if self.tty else text, file=self.out, flush=True)
