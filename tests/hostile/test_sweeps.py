"""The truncation and byte-flip sweeps: no traceback, no frame lost beyond the damaged piece."""

from __future__ import annotations

import logging

import pytest

from tests.hostile.sweep import run


def _check(rows: list) -> None:  # type: ignore[type-arg]
    for r in rows:
        assert r.cases > 0 and r.tracebacks == 0 and r.lost_beyond == 0, (r.name, r.examples)


def test_fast_sweep() -> None:
    logging.disable(logging.WARNING)
    try:
        _check(run(6, ["MCAP truncation", "MCAP byte flip", "ROS 1 bag truncation", "rosbag2 db3"]))
    finally:
        logging.disable(logging.NOTSET)


@pytest.mark.slow
def test_full_sweep() -> None:
    logging.disable(logging.WARNING)
    try:
        _check(run(60))
    finally:
        logging.disable(logging.NOTSET)
