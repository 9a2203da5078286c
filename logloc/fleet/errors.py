"""The fleet's own error."""

from __future__ import annotations

from logloc.errors import LoglocError


class FleetError(LoglocError):
    """A fleet run could not produce any output: every job failed, or the run folder is busy."""
