"""Error hierarchy and exit codes: every error logloc raises on bad input derives from LoglocError.

Errors carry fields as well as text, so that no caller ever matches on a message: ``path``
is the file the error is about (None when it is about no single file), ``kind`` says what
went wrong in a word a program can test (the ``KIND_*`` constants; None when unclassified).
The message stays the one clear line the CLI prints.
"""

from __future__ import annotations

import os
from pathlib import Path

# Exit codes of the `logloc` command (one definition; the CLI and the fleet use these).
EXIT_OK = 0
EXIT_INTERNAL = 1  # a bug in logloc
EXIT_BAD_INPUT = 2  # bad input or usage: one line on stderr, no output written
EXIT_PARTIAL = 3  # a fleet run where some jobs failed on bad input and the rest were merged

# What went wrong, for programs (``LoglocError.kind``).
KIND_NOT_FOUND = "not_found"  # no such file, topic, camera, frame
KIND_NOT_A_LOG = "not_a_log"  # a file of another kind
KIND_CORRUPT = "corrupt"  # a log, map or image whose bytes are damaged (CRC, bad record)
KIND_TRUNCATED = "truncated"  # a file cut off before its end
KIND_NO_INDEX = "no_index"  # a bag without its index or a readable header: recoverable by a scan
KIND_EMPTY = "empty"  # nothing to work on: no messages, no images, no poses
KIND_MISMATCH = "mismatch"  # inputs that do not fit together (map method vs query, frames)
KIND_UNSUPPORTED = "unsupported"  # a valid input logloc does not handle (encoding, version)


class LoglocError(Exception):
    """Root of logloc's errors; the CLI turns it into one line and exit code 2.

    Args:
        message: the line the user reads; it names the file and what is wrong.
        path: the file (or folder) the error is about, when it is about one.
        kind: one of the ``KIND_*`` words, when the error is classified.
    """

    def __init__(self, message: str = "", *, path: str | os.PathLike[str] | None = None,
                 kind: str | None = None) -> None:
        super().__init__(message)
        self.path: Path | None = Path(path) if path is not None else None
        self.kind: str | None = kind

    @property
    def message(self) -> str:
        return str(self.args[0]) if self.args else ""

    def with_path(self, path: str | os.PathLike[str]) -> LoglocError:
        """This error, naming ``path`` when it named no file yet (a reader below did not know it)."""
        if self.path is None:
            self.path = Path(path)
        return self

    def __reduce__(self) -> tuple[object, ...]:
        # keep the fields across pickling (errors travel back from Ray workers)
        return (_rebuild, (type(self), self.message, self.path, self.kind))


def _rebuild(cls: type[LoglocError], message: str, path: Path | None, kind: str | None) -> LoglocError:
    err = cls.__new__(cls)
    LoglocError.__init__(err, message, path=path, kind=kind)
    return err


class UsageError(LoglocError):
    """Arguments that do not fit together (unknown method, missing option, ...)."""


class LogReadError(LoglocError):
    """A log file cannot be read: not a log, corrupt, truncated, unsupported."""


class ImageDecodeError(LogReadError):
    """An image message cannot be decoded (unknown encoding, wrong size, bad bytes).

    ``reason`` says why in one word (``logloc.io.images.DAMAGE_*``): what a skipped frame is
    counted under.
    """

    reason: str | None = None

    def __init__(self, message: str = "", *, path: str | os.PathLike[str] | None = None,
                 kind: str | None = KIND_CORRUPT, reason: str | None = None) -> None:
        super().__init__(message, path=path, kind=kind)
        self.reason = reason


class PoseError(LoglocError):
    """Poses cannot be found or computed (no pose source, broken TF tree, ...)."""


class MapError(LoglocError):
    """A map file is missing, malformed or does not fit the query."""


class DescriptorError(LoglocError):
    """A descriptor method is unknown, unfitted or given bad images."""


class FleetError(LoglocError):
    """A fleet run could not produce any output: every job failed, or the run folder is busy."""


__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_INTERNAL",
    "EXIT_OK",
    "EXIT_PARTIAL",
    "KIND_CORRUPT",
    "KIND_EMPTY",
    "KIND_MISMATCH",
    "KIND_NOT_A_LOG",
    "KIND_NOT_FOUND",
    "KIND_NO_INDEX",
    "KIND_TRUNCATED",
    "KIND_UNSUPPORTED",
    "DescriptorError",
    "FleetError",
    "ImageDecodeError",
    "LogReadError",
    "LoglocError",
    "MapError",
    "PoseError",
    "UsageError",
]
