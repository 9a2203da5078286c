"""Tests for logloc.io.posefile: the vl and tum pose files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.errors import LoglocError, UsageError
from logloc.io.posefile import PoseFileEntry, PoseFileError, read_poses, write_poses
from logloc.types import Pose

# A camera at C = (1, 2, 3) looking along world +x. Columns of world_from_camera's rotation
# are the optical axes in world coordinates: x right = -y_w, y down = -z_w, z forward = +x_w.
R_WORLD_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CENTRE = np.array([1.0, 2.0, 3.0])
# By hand: R_cw = R_wcᵀ = [[0,-1,0],[0,0,-1],[1,0,0]]; t = -R_cw·C = (2, 3, -1); trace 0 so
# qw = 1/2, qx = (R21-R12)/(4qw) = 1/2, qy = (R02-R20)/(4qw) = -1/2, qz = (R10-R01)/(4qw) = 1/2.
EXPECTED_VL = [0.5, 0.5, -0.5, 0.5, 2.0, 3.0, -1.0]


def _random_entries(n: int, cameras: list[str], us_stamps: bool, seed: int = 0) -> list[PoseFileEntry]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        stamp = 1_700_000_000_000_000_000 + int(rng.integers(0, 10**12))
        if us_stamps:
            stamp -= stamp % 1000
        pose = Pose(rng.normal(size=4), rng.normal(size=3) * 100)
        out.append(PoseFileEntry(cameras[i % len(cameras)], stamp, pose))
    return out


def _key(e: PoseFileEntry) -> tuple[str, int]:
    return (e.camera, e.stamp_ns)


def test_vl_line_of_a_hand_computed_camera(tmp_path: Path) -> None:
    entry = PoseFileEntry("cam0", 1_234_567_890, Pose.from_rt(R_WORLD_CAM, CENTRE))
    (path,) = write_poses(tmp_path / "poses.txt", [entry])
    (line,) = path.read_text().splitlines()
    fields = line.split()
    assert fields[0] == "cam0/1234567.jpg"
    np.testing.assert_allclose([float(f) for f in fields[1:]], EXPECTED_VL, atol=1e-15)


def test_name_floors_to_microseconds() -> None:
    pose = Pose.identity()
    assert PoseFileEntry("cam", 1999, pose).name == "cam/1.jpg"
    assert PoseFileEntry("cam", 2000, pose).name == "cam/2.jpg"
    assert PoseFileEntry("", 5_000, pose).name == "5.jpg"


def test_vl_round_trip_and_order(tmp_path: Path) -> None:
    entries = _random_entries(40, ["cam1", "cam0"], us_stamps=True)
    path = tmp_path / "out" / "poses.txt"
    assert write_poses(path, entries) == [path]
    names = [line.split()[0] for line in path.read_text().splitlines()]
    expected = sorted(entries, key=_key)
    assert names == [e.name for e in expected]
    back = read_poses(path)
    assert [_key(e) for e in back] == [_key(e) for e in expected]
    for a, b in zip(back, expected, strict=True):
        assert a.world_from_camera.allclose(b.world_from_camera, atol=1e-9)
    assert not list(path.parent.glob("*.part"))  # the temporary file was renamed away


def test_tum_round_trip_single_camera(tmp_path: Path) -> None:
    entries = _random_entries(30, ["cam0"], us_stamps=False)
    path = tmp_path / "traj.txt"
    assert write_poses(path, entries, fmt="tum") == [path]
    first = path.read_text().splitlines()[0].split()
    e0 = min(entries, key=_key)
    assert first[0] == f"{e0.stamp_ns // 10**9}.{e0.stamp_ns % 10**9:09d}"
    q = e0.world_from_camera.q_wxyz
    np.testing.assert_array_equal([float(v) for v in first[1:]],
                                  [*e0.world_from_camera.t_xyz, q[1], q[2], q[3], q[0]])
    back = read_poses(path)  # no camera column and no camera in the file name
    assert [(e.camera, e.stamp_ns) for e in back] == [("", e.stamp_ns) for e in
                                                     sorted(entries, key=_key)]
    for a, b in zip(back, sorted(entries, key=_key), strict=True):
        assert a.world_from_camera.allclose(b.world_from_camera, atol=1e-12)
    assert {e.camera for e in read_poses(path, camera="cam0")} == {"cam0"}


def test_tum_multi_camera_writes_one_file_each(tmp_path: Path) -> None:
    entries = _random_entries(10, ["left", "right"], us_stamps=False)
    path = tmp_path / "poses.txt"
    written = write_poses(path, entries, fmt="tum")
    assert written == [tmp_path / "poses.left.txt", tmp_path / "poses.right.txt"]
    assert not path.exists()
    right = read_poses(tmp_path / "poses.right.txt")
    assert {e.camera for e in right} == {"right"}
    assert len(right) == 5
    both = read_poses(path)  # the path given to write_poses reads its per-camera files
    assert [_key(e) for e in both] == [_key(e) for e in sorted(entries, key=_key)]
    for a, b in zip(both, sorted(entries, key=_key), strict=True):
        assert a.world_from_camera.allclose(b.world_from_camera, atol=1e-12)


def test_read_skips_comments_and_blank_lines_and_extra_path_parts(tmp_path: Path) -> None:
    path = tmp_path / "p.txt"
    path.write_text("# header\n\n  cam0/sub/123.jpg 1 0 0 0 1 2 3\n# more\nx/9.png 1 0 0 0 0 0 0\n")
    a, b = read_poses(path)
    assert (a.camera, a.stamp_ns) == ("cam0/sub", 123_000)
    np.testing.assert_allclose(a.world_from_camera.t_xyz, [-1.0, -2.0, -3.0])
    assert (b.camera, b.stamp_ns) == ("x", 9_000)


def test_tum_stamps_are_exact(tmp_path: Path) -> None:
    path = tmp_path / "t.tum"
    path.write_text("1700000000.123456789 1 2 3 0 0 0 1\n1.5 0 0 0 0 0 0 1\n")
    a, b = read_poses(path)
    assert a.stamp_ns == 1_700_000_000_123_456_789
    assert b.stamp_ns == 1_500_000_000
    np.testing.assert_allclose(a.world_from_camera.t_xyz, [1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("cam0/1.jpg 1 0 0 0 1 2\n", r"bad\.txt:1: expected .* \(8 fields\), got 7"),
        ("# c\ncam0/1.jpg 1 0 0 0 1 2 3\ncam0/2.jpg 1 0 0 0 1 2 x\n", r"bad\.txt:3: not a number"),
        ("cam0/abc.jpg 1 0 0 0 1 2 3\n", r"bad\.txt:1: image name 'cam0/abc\.jpg' has no integer"),
        ("cam0/1.jpg 0 0 0 0 1 2 3\n", r"bad\.txt:1: bad quaternion"),
        ("cam0/1.jpg 1 0 0 0 1 2 nan\n", r"bad\.txt:1: non-finite"),
        ("1.0 1 2 3 0 0 0 1\nnow 1 2 3 0 0 0 1\n", r"bad\.txt:2: bad time stamp 'now'"),
        ("1.0 1 2 3 0 0 0\n", r"bad\.txt:1: expected 'stamp_s"),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path: Path, text: str, pattern: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(PoseFileError, match=pattern):
        read_poses(path)


def test_errors_for_missing_file_and_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(PoseFileError, match=r"nope\.txt: pose file not found"):
        read_poses(tmp_path / "nope.txt")
    assert issubclass(PoseFileError, LoglocError)
    with pytest.raises(UsageError, match="unknown pose format 'kitti'"):
        write_poses(tmp_path / "x.txt", [], fmt="kitti")
    with pytest.raises(UsageError, match="unknown pose format"):
        read_poses(tmp_path / "x.txt", fmt="kitti")
    target = tmp_path / "keep.txt"
    target.write_text("old\n")
    with pytest.raises(PoseFileError, match="whitespace"):
        write_poses(target, [PoseFileEntry("my cam", 0, Pose.identity())])
    assert target.read_text() == "old\n"


def test_explicit_format_and_empty_files(tmp_path: Path) -> None:
    path = tmp_path / "empty.txt"
    assert write_poses(path, []) == [path]
    assert path.read_text() == ""
    assert read_poses(path) == []
    assert write_poses(path, [], fmt="tum") == [path]
    vl = tmp_path / "v.txt"
    vl.write_text("cam/1.jpg 1 0 0 0 0 0 0\n")
    with pytest.raises(PoseFileError, match="bad time stamp"):
        read_poses(vl, fmt="tum")


def test_query_key_builds_and_parses_the_one_name() -> None:
    from logloc.io.posefile import pose_line_order
    from logloc.types import QueryKey

    key = QueryKey.of("cam0", 1_234_567_999)
    assert key.name == "cam0/1234567.jpg" and QueryKey.parse(key.name) == key
    assert QueryKey.parse("a/b/42.png") == QueryKey("a/b", 42) and QueryKey.of("", 5_000).name == "5.jpg"
    with pytest.raises(ValueError, match="no integer microsecond stem"):
        QueryKey.parse("cam0/x.jpg")
    assert sorted([QueryKey("b", 1), QueryKey("a", 2), QueryKey("a", 1)]) == [
        QueryKey("a", 1), QueryKey("a", 2), QueryKey("b", 1)]
    assert pose_line_order("vl", "cam0/17.jpg 1 0 0 0 0 0 0") == ("cam0", 17)
    assert pose_line_order("tum", "1.000000002 0 0 0 0 0 0 1") == ("", 1_000_000_002)
