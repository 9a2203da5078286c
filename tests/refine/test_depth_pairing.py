"""Depth pairs to colour as RGB-D drivers stamp them: nearest stamp within 20 ms (settable),
one to one, unpaired frames counted."""

from __future__ import annotations

from pathlib import Path

import pytest

from logloc.errors import UsageError
from logloc.io.log import open_log
from logloc.refine.mapping import DEFAULT_DEPTH_TOLERANCE_NS, _DepthStream
from logloc.stages.build_map import BuildMapConfig
from tests.io.test_rgbd_layouts import _LAYOUTS, _write_driver_log

COLOUR_NS = (1_000_000_000, 1_033_000_000)  # the writer's colour stamps; depth 12 ms after each


def _stream(tmp_path: Path, tolerance_ns: int) -> tuple[_DepthStream, object]:
    images, infos, _ = _LAYOUTS["openni-image-color"]
    p = tmp_path / "kinect.mcap"
    _write_driver_log(p, images, infos)
    lg = open_log([p])
    return _DepthStream(iter(lg.messages(["/camera/depth_registered/image_raw"])), tolerance_ns), lg


def test_depth_12_ms_apart_pairs_by_default(tmp_path: Path) -> None:
    assert DEFAULT_DEPTH_TOLERANCE_NS == 20_000_000
    stream, lg = _stream(tmp_path, DEFAULT_DEPTH_TOLERANCE_NS)
    with lg:  # type: ignore[attr-defined]
        got = [stream.at(s, s) for s in COLOUR_NS]
        stream.drain()
    assert all(g is not None and g[0].shape == (6, 8) and abs(float(g[0][0, 0]) - 1.0) < 1e-6 for g in got)
    assert (stream.paired, stream.colour_unpaired, stream.depth_unpaired) == (2, 0, 0)


def test_a_depth_image_pairs_once(tmp_path: Path) -> None:
    stream, lg = _stream(tmp_path, DEFAULT_DEPTH_TOLERANCE_NS)
    with lg:  # type: ignore[attr-defined]
        first = stream.at(COLOUR_NS[0], COLOUR_NS[0])
        again = stream.at(COLOUR_NS[0], COLOUR_NS[0])  # its depth is taken; the next is 45 ms off
        stream.drain()
    assert first is not None and again is None
    assert (stream.paired, stream.colour_unpaired, stream.depth_unpaired) == (1, 1, 1)


def test_a_tighter_tolerance_leaves_frames_unpaired_and_counted(tmp_path: Path) -> None:
    stream, lg = _stream(tmp_path, 5_000_000)
    with lg:  # type: ignore[attr-defined]
        assert [stream.at(s, s) for s in COLOUR_NS] == [None, None]
        stream.drain()
    assert (stream.paired, stream.colour_unpaired, stream.depth_unpaired) == (0, 2, 2)


def test_tolerance_is_settable_and_checked() -> None:
    assert BuildMapConfig(depth_tolerance_ms=33.0).depth_tolerance_ms == 33.0
    with pytest.raises(UsageError, match="depth-tolerance"):
        BuildMapConfig(depth_tolerance_ms=-1.0).validate()
