"""Fuzzed logs: mutated bytes of real MCAP and ROS 1 bag files raise only logloc's own errors."""

from __future__ import annotations

import contextlib
import tempfile
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from logloc.errors import LoglocError
from logloc.io.log import NO_POSES, open_log
from tests.logfactory import FrameSpec, LogSpec, simple_spec, smooth_image, write_log

# Formats written by different real writers and read by different backends.
FUZZ_FORMATS = {
    "ros2-mcap": ".mcap",  # mcap Writer, CDR, zstd chunks
    "ros1-mcap": ".mcap",  # mcap Writer, ROS 1 serialisation
    "foxglove-mcap": ".mcap",  # foxglove-sdk, protobuf
    "ros1-bag": ".bag",  # rosbags' ROS 1 bag writer
}
_DIR = Path(tempfile.mkdtemp(prefix="logloc-fuzz-"))


def _spec(fmt: str) -> LogSpec:
    if fmt == "ros1-bag":
        # Raw images and TF too, so that more of the decoders see damaged bytes.
        frames = [FrameSpec(f.stamp_ns, f.image, f.world_from_camera,
                            labels=np.full(f.image.shape[:2], i, np.uint8))
                  for i, f in enumerate(simple_spec(3).frames)]
        return LogSpec(frames=frames, compressed=False, raw_encoding="bgr8", tf=True)
    return simple_spec(3)


@cache
def _original(fmt: str) -> bytes:
    """The bytes a real writer gives for a small log (small images, so examples are quick)."""
    spec = _spec(fmt)
    spec.frames = [FrameSpec(f.stamp_ns, smooth_image(i, 16, 24), f.world_from_camera,
                             None if f.labels is None else f.labels[:16, :24])
                   for i, f in enumerate(spec.frames)]
    path = write_log(_DIR / fmt, fmt, spec)
    return path.read_bytes()


def exercise(path: Path) -> None:
    """Everything a user does with a log: list it, stream its frames with and without poses."""
    with open_log([path]) as lg:
        lg.topics()
        lg.metadata()
        lg.pose_sources()
        lg.cameras()
        for _ in lg.frames(with_labels=True):
            pass
        for _ in lg.frames(poses=NO_POSES):
            pass
        for _ in lg.messages():
            pass


@st.composite
def mutations(draw: st.DrawFn, n: int) -> tuple[list[tuple[int, int]], tuple[int, int] | None, int | None]:
    flips = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, 255)), max_size=6))
    cut = draw(st.none() | st.tuples(st.integers(0, n - 1), st.integers(1, 64)))
    truncate = draw(st.none() | st.integers(1, n - 1))
    return flips, cut, truncate


def _mutate(data: bytes, flips: list[tuple[int, int]], cut: tuple[int, int] | None, truncate: int | None) -> bytes:
    buf = bytearray(data)
    for offset, value in flips:
        buf[offset] = value
    if cut is not None:
        del buf[cut[0]:cut[0] + cut[1]]
    if truncate is not None:
        del buf[truncate:]
    return bytes(buf)


def _check(fmt: str, mutated: bytes) -> None:
    path = _DIR / f"mutated-{fmt}{FUZZ_FORMATS[fmt]}"
    path.write_bytes(mutated)
    with contextlib.suppress(LoglocError):  # anything else fails the test
        exercise(path)


@pytest.mark.parametrize("fmt", list(FUZZ_FORMATS))
def test_unmutated_logs_read(fmt: str) -> None:
    path = _DIR / f"clean-{fmt}{FUZZ_FORMATS[fmt]}"
    path.write_bytes(_original(fmt))
    exercise(path)  # the fuzz base itself reads without error
    with open_log([path]) as lg:
        assert sum(1 for _ in lg.frames()) == 3


def _fuzz(fmt: str, max_examples: int) -> None:
    data = _original(fmt)

    @settings(max_examples=max_examples, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(m=mutations(len(data)))
    def run(m: tuple[list[tuple[int, int]], tuple[int, int] | None, int | None]) -> None:
        _check(fmt, _mutate(data, *m))

    run()


@pytest.mark.parametrize("fmt", list(FUZZ_FORMATS))
def test_mutated_logs_raise_only_logloc_errors(fmt: str) -> None:
    _fuzz(fmt, 60)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", list(FUZZ_FORMATS))
def test_mutated_logs_raise_only_logloc_errors_long(fmt: str) -> None:
    _fuzz(fmt, 1500)
