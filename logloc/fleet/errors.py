"""The fleet's own error, kept importable here; it lives in logloc.errors, so that stages
(below the fleet) raise it without importing the fleet."""

from __future__ import annotations

from logloc.errors import FleetError

__all__ = ["FleetError"]
