"""Progress on stderr for long CLI work (library code takes a callback, never prints)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """A rate-limited progress line: redrawn in place on a terminal, a line every few
    seconds otherwise (CI logs), and a final line on close."""

    def __init__(self, label: str, total: int | None = None, stream: TextIO | None = None,
                 interval_s: float | None = None, enabled: bool = True) -> None:
        self.label = label
        self.total = total
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s if interval_s is not None else (0.2 if self.tty else 5.0)
        self.enabled = enabled
        self.count = 0
        self._start = time.perf_counter()
        self._last = 0.0

    def __call__(self, done: int, total: int | None = None) -> None:
        self.count = done
        if total is not None:
            self.total = total
        now = time.perf_counter()
        if self.enabled and now - self._last >= self.interval_s:
            self._last = now
            self._draw(final=False)

    def advance(self, n: int = 1) -> None:
        self(self.count + n)

    def _draw(self, final: bool) -> None:
        elapsed = time.perf_counter() - self._start
        rate = self.count / elapsed if elapsed > 0 else 0.0
        of = f"/{self.total}" if self.total else ""
        text = f"{self.label}: {self.count}{of} ({rate:.1f}/s, {elapsed:.1f}s)"
        end = "\n" if final or not self.tty else ""
        self.stream.write(("\r" if self.tty else "") + text + end)
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(final=True)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        elif self.tty and self._last:
            self.stream.write("\n")  # end the redrawn line before the error line
            self.stream.flush()
