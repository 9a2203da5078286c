"""--pose-format kapture: a folder kapture itself loads (kapture.io.csv), read back by logloc."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.cli import main
from logloc.io.posefile import PoseFileEntry, PoseFileError, read_poses, write_poses
from logloc.io.posefile_kapture import camera_model
from logloc.pipeline import build_map, evaluate, localize
from logloc.types import CameraInfo, Pose
from tests.logfactory import simple_spec, write_log

kapture = pytest.importorskip("kapture")
from kapture.io.csv import kapture_from_dir, kapture_to_dir  # noqa: E402


@pytest.fixture
def localized(tmp_path: Path) -> tuple[Path, Path, Path, Path]:
    spec = simple_spec(8)
    map_log = write_log(tmp_path, "ros2-mcap", spec, name="maplog")
    query = write_log(tmp_path, "ros1-bag", spec, name="query")
    build_map([map_log], tmp_path / "map.mcap", method="thumbnail")
    localize([query], tmp_path / "map.mcap", tmp_path / "loc.mcap", tmp_path / "poses.txt")
    assert main(["-q", "localize", str(query), "--map", str(tmp_path / "map.mcap"), "-o", str(tmp_path / "loc2.mcap"),
                 "--poses", str(tmp_path / "kapture"), "--pose-format", "kapture"]) == 0
    return query, tmp_path / "map.mcap", tmp_path / "poses.txt", tmp_path / "kapture"


def test_kapture_loads_the_folder_with_the_vl_poses(localized: tuple[Path, Path, Path, Path]) -> None:
    _, _, vl, folder = localized
    kd = kapture_from_dir(str(folder))
    vl_entries = {e.name: e for e in read_poses(vl)}
    assert set(kd.sensors) == {"cam0"}
    cam = kd.sensors["cam0"]
    # the query's CameraInfo (logfactory: f = 0.8 w, centre at the middle, no distortion)
    assert cam.camera_type.name == "PINHOLE"
    assert [float(v) for v in cam.camera_params] == [64, 48, 64 * 0.8, 64 * 0.8, 32, 24]
    images = {(t, d): p for t, d, p in kapture.flatten(kd.records_camera)}
    assert sorted(images.values()) == sorted(vl_entries)
    assert len(list(kapture.flatten(kd.trajectories))) == len(vl_entries) == 8
    for (stamp, dev), name in images.items():
        pose = kd.trajectories[stamp, dev]  # world -> device: camera_from_world, as vl
        e = vl_entries[name]
        assert dev == "cam0" and stamp // 1000 == e.stamp_us
        cfw = e.world_from_camera.inverse()
        assert np.allclose(pose.t.ravel(), cfw.t_xyz, atol=1e-12)
        assert np.allclose(np.abs(np.dot(pose.r_raw, cfw.q_wxyz)), 1.0, atol=1e-12)


def test_kapture_folder_evaluates_like_the_vl_file(localized: tuple[Path, Path, Path, Path]) -> None:
    query, _, vl, folder = localized
    assert {e.name for e in read_poses(folder)} == {e.name for e in read_poses(vl)}
    a, b = evaluate(vl, [query]), evaluate(folder, [query])
    assert a.equals(b) and a["localized"][-1] == 8


def test_logloc_reads_a_folder_kapture_wrote(tmp_path: Path) -> None:
    """The other direction: kapture's own writer, logloc's reader."""
    sensors = kapture.Sensors()
    sensors["front"] = kapture.Camera(kapture.CameraType.SIMPLE_PINHOLE, [640, 480, 500, 320, 240])
    traj, recs = kapture.Trajectories(), kapture.RecordsCamera()
    rot = np.array([0.5, 0.5, -0.5, 0.5])  # camera_from_world, kapture's convention
    for i, stamp in enumerate((1_000_000_123, 2_000_000_456)):
        traj[stamp, "front"] = kapture.PoseTransform(rot, [float(i), 2.0, 3.0])
        recs[stamp, "front"] = f"front/{stamp // 1000}.jpg"
    kapture_to_dir(str(tmp_path / "k"), kapture.Kapture(sensors=sensors, trajectories=traj, records_camera=recs))
    entries = read_poses(tmp_path / "k")
    assert [(e.name, e.stamp_ns) for e in entries] == [("front/1000000.jpg", 1_000_000_123), ("front/2000000.jpg", 2_000_000_456)]
    back = entries[1].world_from_camera.inverse()
    assert np.allclose(back.t_xyz, [1.0, 2.0, 3.0]) and np.allclose(np.abs(back.q_wxyz @ rot), 1.0)


def test_write_needs_camera_sizes_and_refuses_a_foreign_folder(tmp_path: Path) -> None:
    e = [PoseFileEntry("cam0", 5_000, Pose.identity())]
    with pytest.raises(Exception, match="no camera size"):
        write_poses(tmp_path / "k", e, fmt="kapture")
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(Exception, match="not a kapture export"):
        write_poses(other, e, fmt="kapture", cameras={"cam0": CameraInfo(10, 8, ())})
    assert [p.name for p in other.iterdir()] == ["keep.txt"]
    write_poses(tmp_path / "k", e, fmt="kapture", cameras={"cam0": CameraInfo(10, 8, ())})
    assert "cam0, cam0, camera, UNKNOWN_CAMERA, 10, 8" in (tmp_path / "k/sensors/sensors.txt").read_text()
    write_poses(tmp_path / "k", e, fmt="kapture", cameras={"cam0": CameraInfo(10, 8, ())})  # an earlier export is replaced
    with pytest.raises(PoseFileError, match="not a kapture export"):
        read_poses(other)


def test_camera_models() -> None:
    k = (100.0, 0.0, 50.0, 0.0, 110.0, 40.0, 0.0, 0.0, 1.0)
    assert camera_model(CameraInfo(100, 80, k, (0.0,) * 5, "plumb_bob")) == ("PINHOLE", [100.0, 110.0, 50.0, 40.0])
    assert camera_model(CameraInfo(100, 80, k, (0.1, -0.01, 0.001, 0.002, 0.0003), "plumb_bob")) == (
        "FULL_OPENCV", [100.0, 110.0, 50.0, 40.0, 0.1, -0.01, 0.001, 0.002, 0.0003, 0.0, 0.0, 0.0])
    assert camera_model(CameraInfo(100, 80, k, (0.1, 0.2, 0.3, 0.4), "equidistant"))[0] == "OPENCV_FISHEYE"
    assert camera_model(CameraInfo(100, 80, ())) == ("UNKNOWN_CAMERA", [])
