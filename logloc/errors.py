"""Error hierarchy: every error logloc raises on bad input derives from LoglocError."""

from __future__ import annotations

import os


class LoglocError(Exception):
    """Root of logloc's errors; the CLI turns it into one line and exit code 2.

    ``path`` is the file the error is about and ``kind`` a short machine-readable reason
    (e.g. ``"empty"``, ``"too-large"``), so callers decide on fields, never on the text.
    """

    def __init__(self, message: str = "", *, path: str | os.PathLike[str] | None = None,
                 kind: str | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else os.fspath(path)
        self.kind = kind


class UsageError(LoglocError):
    """Arguments that do not fit together (unknown method, missing option, ...)."""


class LogReadError(LoglocError):
    """A log file cannot be read: not a log, corrupt, truncated, unsupported."""


class ImageDecodeError(LogReadError):
    """An image message cannot be decoded (unknown encoding, wrong size, bad bytes)."""


class PoseError(LoglocError):
    """Poses cannot be found or computed (no pose source, broken TF tree, ...)."""


class MapError(LoglocError):
    """A map file is missing, malformed or does not fit the query."""


class DescriptorError(LoglocError):
    """A descriptor method is unknown, unfitted or given bad images."""
