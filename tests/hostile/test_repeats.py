"""Images recorded twice: exact copies are dropped and counted; two different images at one
stamp are refused in one line that names the log they are in."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from logloc.errors import LogReadError
from logloc.io.images import encode_jpeg
from logloc.io.log import open_log
from logloc.io.posefile import read_poses
from tests.hostile.helpers import assert_bad_input, leftovers, run_cli, write_messages
from tests.logfactory import TS1, TS2, simple_spec, smooth_image, write_log

N = 8
Msgs = list[tuple[str, str, int, Any]]


def _images_twice(msgs: Msgs) -> Msgs:
    return [m for m in msgs for _ in range(2 if "image" in m[0] else 1)]


def _everything_twice(msgs: Msgs) -> Msgs:
    return [m for m in msgs for _ in range(2)]


def _copies_later(msgs: Msgs) -> Msgs:
    """A second recorder a few frames behind: each image again, 0.35 s of log time later."""
    images = [(t, ty, lt + 350_000_000, m) for t, ty, lt, m in msgs if "image" in t]
    return sorted([*msgs, *images], key=lambda m: m[2])


def _other_image_at_one_stamp(msgs: Msgs) -> Msgs:
    """Frame 3's stamp carries a second, different image (logged 1 ms later)."""
    out = list(msgs)
    for topic, typ, lt, msg in msgs:
        if "image" in topic and lt == simple_spec(N).frames[3].stamp_ns:
            ts = TS1 if hasattr(msg.header, "seq") else TS2
            other = ts.types[typ](header=msg.header, format=msg.format,
                                  data=np.frombuffer(encode_jpeg(smooth_image(99)), np.uint8))
            out.append((topic, typ, lt + 1_000_000, other))
    return sorted(out, key=lambda m: m[2])


@pytest.fixture
def the_map(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> Path:
    m = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N), name="map_log")
    mp = tmp_path / "in" / "map.mcap"
    assert run_cli(capfd, "build-map", m, "-o", mp, "--method", "thumbnail").code == 0
    return mp


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1-bag", "rosbag2-db3"])
@pytest.mark.parametrize("edit", [_images_twice, _everything_twice, _copies_later])
def test_exact_copies_are_dropped_and_counted(tmp_path: Path, the_map: Path, capfd: pytest.CaptureFixture[str],
                                              fmt: str, edit: Any) -> None:
    q = write_messages(tmp_path / "in", fmt, simple_spec(N), edit, name="doubled")
    with open_log(q) as lg:
        stream = lg.frames()
        stamps = [f.stamp_ns for f in stream]
        assert stamps == [f.stamp_ns for f in simple_spec(N).frames]
        assert stream.stats.duplicates == N and stream.stats.cameras["cam0"].duplicates == N
    poses = tmp_path / "poses.txt"
    r = run_cli(capfd, "localize", q, "--map", the_map, "-o", tmp_path / "loc.mcap", "--poses", poses)
    assert r.code == 0, r.err
    assert f"{N} exact copies" in r.err
    assert len(read_poses(poses)) == N
    mp2 = tmp_path / "map2.mcap"
    r = run_cli(capfd, "build-map", q, "-o", mp2, "--method", "thumbnail")
    assert r.code == 0 and f"{N} images" in r.out, (r.out, r.err)


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1-bag", "rosbag2-db3"])
def test_two_images_at_one_stamp_name_the_log(tmp_path: Path, the_map: Path, capfd: pytest.CaptureFixture[str],
                                              fmt: str) -> None:
    q = write_messages(tmp_path / "in", fmt, simple_spec(N), _other_image_at_one_stamp, name="clash")
    stamp = simple_spec(N).frames[3].stamp_ns
    r = run_cli(capfd, "localize", q, "--map", the_map, "-o", tmp_path / "loc.mcap", "--poses", tmp_path / "p.txt")
    assert_bad_input(r, str(q), "two different images", str(stamp))
    assert "different logs" not in r.err
    assert leftovers(tmp_path, {"in"}) == []
    r = run_cli(capfd, "build-map", q, "-o", tmp_path / "m2.mcap", "--method", "thumbnail")
    assert_bad_input(r, str(q), "two different images")
    # describe writes a descriptor per message: both images, one line of warning, exit 0
    r = run_cli(capfd, "describe", q, "-o", tmp_path / "d.mcap", "--method", "thumbnail")
    assert r.code == 0 and f"{N + 1} descriptors" in r.out, (r.out, r.err)
    with open_log(q) as lg, pytest.raises(LogReadError, match="two different images") as info:
        list(lg.frames(distinct_stamps=True))
    assert info.value.path is not None
    with open_log(q) as lg:  # other readers (info, evaluate, training) get both, and a warning
        assert len(list(lg.frames())) == N + 1
    r = run_cli(capfd, "info", q)
    assert r.code == 0, r.err
