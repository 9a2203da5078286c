"""--resume reuses a part only for the same content, not merely the same size and mtime."""

from __future__ import annotations

import os
from pathlib import Path

from mcap.writer import CompressionType

from logloc import fleet
from logloc.io.log import content_fingerprint
from tests import logfactory
from tests.logfactory import FrameSpec, simple_spec, smooth_image, write_log


def _raw_log(path: Path, seed: int) -> Path:
    spec = simple_spec(6, compressed=False)
    spec.frames = [FrameSpec(f.stamp_ns, smooth_image(seed + i), f.world_from_camera) for i, f in enumerate(spec.frames)]
    logfactory._write_mcap_ros(path, spec, ros1=False, compression=CompressionType.NONE)
    return path


def test_rewrite_with_size_and_mtime_kept_is_redone(tmp_path: Path) -> None:
    log = _raw_log(tmp_path / "a.mcap", 0)
    other = _raw_log(tmp_path / "b.mcap", 100)
    assert log.stat().st_size == other.stat().st_size
    out, rd = tmp_path / "map.mcap", tmp_path / "run"
    first = fleet.build_map([log], out, method="thumbnail", run_dir=rd, resume=True)
    assert [r.status for r in first.jobs] == ["done"]
    again = fleet.build_map([log], out, method="thumbnail", run_dir=rd, resume=True)
    assert [r.status for r in again.jobs] == ["skipped"]
    st = log.stat()
    os.replace(other, log)  # another recording, same size
    os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns))  # and the old mtime
    third = fleet.build_map([log], out, method="thumbnail", run_dir=rd, resume=True)
    assert [r.status for r in third.jobs] == ["done"]  # not reused with stale descriptors


def test_fingerprint_is_cheap_for_mcap_and_exact_for_bags(tmp_path: Path) -> None:
    a = write_log(tmp_path / "a", "ros2-mcap", simple_spec(4))
    b = write_log(tmp_path / "b", "ros2-mcap", simple_spec(5))
    assert content_fingerprint(a) == content_fingerprint(a) != content_fingerprint(b)
    bag = write_log(tmp_path / "c", "ros1-bag", simple_spec(4))
    fp = content_fingerprint(bag)
    data = bytearray(bag.read_bytes())
    data[len(data) // 2] ^= 1
    bag.write_bytes(bytes(data))
    assert content_fingerprint(bag) != fp
