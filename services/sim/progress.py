"""A one-line progress bar of scenario time (on a terminal; plain lines when piped)."""

from __future__ import annotations

import sys
import time

__all__ = ["ProgressBar"]


class ProgressBar:
    """``update(t_s, total_s)`` redraws ``[#####.....] 12.0/40.0 s`` in place on a TTY.

    When the stream is not a terminal it prints a plain line at most every ``every_s``.
    """

    def __init__(self, label: str = "", stream=None, width: int = 30, every_s: float = 5.0):
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.every_s = every_s
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0
        self._drawn = False

    def update(self, t_s: float, total_s: float, extra: str = "") -> None:
        frac = 0.0 if total_s <= 0 else min(max(t_s / total_s, 0.0), 1.0)
        fill = int(round(frac * self.width))
        line = f"{self.label} [{'#' * fill}{'.' * (self.width - fill)}] {t_s:6.1f}/{total_s:.1f} s {extra}"
        if self._tty:
            self.stream.write("\r" + line[:160].ljust(80))
            self.stream.flush()
            self._drawn = True
        elif time.monotonic() - self._last >= self.every_s or frac >= 1.0:
            self._last = time.monotonic()
            self.stream.write(line.rstrip() + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self._tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
