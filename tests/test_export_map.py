"""`logloc export-map`: a COLMAP text model that pycolmap reads back with the map's poses and intrinsics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.cli import main
from logloc.export import colmap_camera
from logloc.mapdb import load_map
from logloc.pipeline import build_map
from tests.logfactory import simple_spec, write_log

pycolmap = pytest.importorskip("pycolmap")


@pytest.fixture
def map_path(tmp_path: Path) -> Path:
    log = write_log(tmp_path, "ros2-mcap", simple_spec(6), name="maplog")  # CameraInfo: f = 0.8 w
    build_map([log], tmp_path / "map.mcap", method="thumbnail")
    return tmp_path / "map.mcap"


def test_pycolmap_reads_the_model_with_the_maps_poses(map_path: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "colmap"
    assert main(["export-map", str(map_path), "-o", str(out)]) == 0
    assert "6 images, 1 cameras" in capsys.readouterr().out
    rec = pycolmap.Reconstruction(str(out))
    mp_cam = load_map(map_path).cameras["cam0"]
    n_points = 0 if mp_cam.local is None else mp_cam.local.points.shape[0]
    assert rec.num_images() == 6 and rec.num_cameras() == 1 and rec.num_points3D() == n_points
    (cam,) = rec.cameras.values()
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (64, 48)
    # CameraInfo's principal point (32, 24) in COLMAP's pixels: the top-left pixel's centre
    # is (0.5, 0.5) there, (0, 0) in ROS
    assert np.allclose(cam.params, [51.2, 51.2, 32.5, 24.5])
    by_name = {img.name: img for img in rec.images.values()}
    for i, stamp in enumerate(mp_cam.stamps_ns):
        img = by_name[f"cam0/{int(stamp) // 1000}.jpg"]
        world_from_camera = mp_cam.world_from_camera(i)
        # pycolmap's cam_from_world is camera_from_world: its inverse is the map pose
        centre = img.projection_center()
        assert np.allclose(centre, world_from_camera.t_xyz, atol=1e-9)
        r_cw = img.cam_from_world().rotation.matrix()
        assert np.allclose(r_cw.T, world_from_camera.rotation, atol=1e-9)


def test_export_refuses_a_folder_of_other_files(map_path: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    assert main(["export-map", str(map_path), "-o", str(other)]) == 2
    assert "holds other files" in capsys.readouterr().err
    assert [p.name for p in other.iterdir()] == ["notes.txt"]
    out = tmp_path / "m"
    assert main(["export-map", str(map_path), "-o", str(out)]) == 0
    assert main(["export-map", str(map_path), "-o", str(out)]) == 0  # an earlier export is replaced


def test_camera_models() -> None:
    class M:
        def __init__(self, model: str, dist: tuple[float, ...]) -> None:
            self.model, self.width, self.height, self.dist = model, 640, 480, dist
            self.fx, self.fy, self.cx, self.cy = 500.0, 501.0, 320.0, 240.0

    assert colmap_camera(M("plumb_bob", (0.0,) * 5))[0] == "PINHOLE"
    assert colmap_camera(M("plumb_bob", (0.1, 0.01, 0.001, 0.002, 0.0))) == (
        "OPENCV", 640, 480, [500.0, 501.0, 320.0, 240.0, 0.1, 0.01, 0.001, 0.002])
    assert colmap_camera(M("plumb_bob", (0.1, 0.01, 0.001, 0.002, 0.3)))[0] == "FULL_OPENCV"
    assert colmap_camera(M("equidistant", (0.1, 0.2, 0.3, 0.4)))[3][4:] == [0.1, 0.2, 0.3, 0.4]


def test_a_map_without_intrinsics_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path, "ros2-mcap", simple_spec(4, camera_info=False), name="nocal")
    assert main(["-q", "build-map", str(log), "-o", str(tmp_path / "map.mcap"), "--method", "thumbnail"]) == 0
    capsys.readouterr()
    assert main(["export-map", str(tmp_path / "map.mcap"), "-o", str(tmp_path / "colmap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "map camera 'cam0' has no intrinsics" in err[0], err
    assert not (tmp_path / "colmap").exists()


@pytest.fixture(scope="module")
def posed_map(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from logloc.pipeline import localize
    from logloc.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp("export_points")
    paths = generate(out / "logs", SynthConfig(frames=10, width=256, height=192, seed=11, route_length_m=100.0,
                                               query_conditions=("sunny",), dynamic=False))
    build_map([paths[0]], out / "map.mcap", method="thumbnail")
    localize([paths[1]], out / "map.mcap", out / "loc.mcap", out / "poses.txt", top_k=3)
    return {"map": out / "map.mcap", "loc": out / "loc.mcap", "dir": out}


@pytest.mark.parametrize("binary", [False, True])
def test_points_tracks_and_reprojection_match_logloc(posed_map: dict[str, Path], binary: bool) -> None:
    out = posed_map["dir"] / ("bin" if binary else "txt")
    flags = ["--binary"] if binary else []
    assert main(["-q", "export-map", str(posed_map["map"]), "-o", str(out), *flags,
                 "--localized", str(posed_map["loc"])]) == 0
    assert (out / ("points3D.bin" if binary else "points3D.txt")).exists()
    rec = pycolmap.Reconstruction(str(out))
    cam_map = load_map(posed_map["map"]).cameras["cam0"]
    local = cam_map.local
    assert local is not None and local.points.shape[0] > 50
    assert rec.num_points3D() == local.points.shape[0]
    model = cam_map.model
    assert model is not None
    by_name = {img.name: img for img in rec.images.values()}
    checked = 0
    errors: dict[int, list[float]] = {}
    for i, stamp in enumerate(cam_map.stamps_ns):
        img = by_name[f"cam0/{int(stamp) // 1000}.jpg"]
        kps = local.keypoints[i]
        assert len(img.points2D) == kps.shape[0]
        w2c = cam_map.world_from_camera(i).inverse()
        for j, p2d in enumerate(img.points2D):
            assert np.allclose(p2d.xy, kps[j] + 0.5)  # COLMAP's pixel centres
            pid = int(local.point_ids[i][j])
            assert p2d.has_point3D() and p2d.point3D_id == pid + 1
            xyz = local.points[pid].astype(np.float64)
            # logloc's reprojection (ROS pixels) and pycolmap's (COLMAP pixels) agree
            ours = model.project(w2c.transform_points(xyz[None]))[0][0]
            theirs = rec.cameras[img.camera_id].img_from_cam(img.cam_from_world() * xyz)
            assert np.allclose(np.asarray(theirs).reshape(2), ours + 0.5, atol=1e-6)
            errors.setdefault(pid + 1, []).append(float(np.linalg.norm(np.asarray(theirs).reshape(2) - p2d.xy)))
            checked += 1
    assert checked > 100
    # a point's stored error is its mean reprojection error over its track, as pycolmap projects it
    for pid, errs in errors.items():
        assert rec.points3D[pid].track.length() == len(errs)
        assert abs(rec.points3D[pid].error - np.mean(errs)) < 1e-6
    pairs = (out / "pairs-from-retrieval.txt").read_text().splitlines()
    assert len(pairs) == 3 * 10 and all(line.split()[1] in by_name for line in pairs)
    assert all(line.startswith("cam0/") for line in pairs)
