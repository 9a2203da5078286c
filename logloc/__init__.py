"""logloc: offline relocalization of robot fleet logs."""

__version__ = "0.1.0"
