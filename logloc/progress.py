"""Progress on stderr for long CLI work (tqdm bars), and the log filter that says a repeated
warning once; library code takes a progress callback and logs, never prints."""

from __future__ import annotations

import io
import logging
import os
import sys
import threading
import time
from typing import Any, TextIO


class Progress:
    """A progress bar with rate and ETA (tqdm), drawn on stderr when it is a terminal
    (or when ``force``), with a first line as soon as the work starts — what is loading —
    and one final line on close. Called as ``progress(done, total)`` by the stages.

    ``unit`` names what is counted (images, frames, steps). ``jobs(done, total)`` adds a
    fleet run's job count beside the images.
    """

    def __init__(self, label: str, total: int | None = None, stream: TextIO | None = None,
                 interval_s: float | None = None, enabled: bool = True, *, unit: str = "images",
                 force: bool = False, loading: str = "loading") -> None:
        self.label = label
        self.total = total
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = enabled and (self.tty or force)
        self.count = 0
        self._start = time.perf_counter()
        self._bar: Any = None
        self._jobs = ""
        self._closed = False
        self._ticking = threading.Event()
        if self.enabled:
            from tqdm import tqdm  # deferred: ~0.1 s at CLI start; only a drawn bar needs it

            # a pty nobody sized says 0 x 0: tqdm would hide the bar (row 0 of 0 rows)
            sized = self.tty and _columns(self.stream) is not None
            self._bar = tqdm(total=total, desc=f"{label}: {loading}" if loading else label, unit=f" {unit}",
                             file=self.stream, mininterval=interval_s if interval_s is not None else (0.2 if self.tty else 5.0),
                             dynamic_ncols=sized, ncols=None if sized else 100, nrows=None if sized else 24,
                             leave=True, smoothing=0.1)
            self._bar.refresh()
            if self.tty and loading:
                threading.Thread(target=self._tick, name="logloc-progress", daemon=True).start()

    def _tick(self) -> None:
        """Redraw the bar once a second while nothing is counted yet, so the elapsed time
        of a long load (a map, a model) moves."""
        while not self._ticking.wait(1.0):
            bar = self._bar
            if bar is None or self.count or self._closed:
                return
            with bar.get_lock():
                bar.refresh(nolock=True)

    def __call__(self, done: int, total: int | None = None) -> None:
        first = self.count == 0 and done > 0
        self.count = done
        if self._bar is None:
            return
        if total is not None and total != self._bar.total:
            self.total = total
            self._bar.total = total
        if first:
            self._bar.set_description_str(self.label, refresh=False)
        self._bar.update(done - self._bar.n)

    def advance(self, n: int = 1) -> None:
        self(self.count + n)

    def jobs(self, done: int, total: int) -> None:
        """A fleet run's finished jobs, shown beside the counted units."""
        self._jobs = f"{done}/{total} jobs"
        if self._bar is not None:
            self._bar.set_postfix_str(self._jobs, refresh=True)

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self._start

    def close(self) -> None:
        """Draw the final line once (tqdm leaves the bar as the last line)."""
        if self._closed:
            return
        self._closed = True
        self._ticking.set()
        if self._bar is not None:
            if self.count and self._bar.desc != self.label:
                self._bar.set_description_str(self.label, refresh=False)
            self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if self._bar is not None and exc_type is not None:
            # stopped (an error, Ctrl-C, SIGTERM): end the bar where it is, without a final
            # line, so the error line that follows is the last word
            self._bar.leave = False
        self.close()


def _columns(stream: TextIO) -> int | None:
    """The terminal's width, when it says one."""
    try:
        return os.get_terminal_size(stream.fileno()).columns or None
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        return None


class OnceFilter(logging.Filter):
    """Say a warning that repeats (once per frame, once per message) once: a warning of the
    same template (``record.msg``) about the same thing (its first argument, by logloc's
    habit the file) is held back after the first and counted; ``report`` says how many."""

    def __init__(self) -> None:
        super().__init__()
        self.held: dict[tuple[str, str, str], int] = {}
        self.first: dict[tuple[str, str, str], str] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        args = record.args if isinstance(record.args, tuple) else ()
        key = (record.name, str(record.msg), str(args[0]) if args else "")
        if key in self.first:
            self.held[key] = self.held.get(key, 0) + 1
            return False
        self.first[key] = record.getMessage()
        return True

    def report(self, stream: TextIO) -> None:
        """One line per warning held back: how many more times it came."""
        for key, n in sorted(self.held.items()):
            stream.write(f"logloc: WARNING: {n} more like: {self.first[key]}\n")
        self.held.clear()
