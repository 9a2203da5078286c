"""Cameras named differently per robot: --camera-map on localize and build-map, one-camera maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.cameramap import parse_camera_map
from logloc.cli import main
from logloc.errors import MapError, UsageError
from logloc.io.mcap_logloc import read_logloc_channels
from logloc.io.posefile import read_poses
from logloc.mapdb import load_map
from logloc.pipeline import build_map, evaluate, localize
from logloc.types import Pose
from tests.logfactory import FrameSpec, LogSpec, line_poses, smooth_image, write_log

T0 = 1_700_000_000_000_000_000


def _spec(namespace: str, seeds: range, y_m: float = 0.0, t0: int = T0) -> LogSpec:
    poses = [Pose(p.q_wxyz, p.t_xyz + [0.0, y_m, 0.0]) for p in line_poses(len(seeds))]
    frames = [FrameSpec(t0 + i * 100_000_000, smooth_image(s), poses[i]) for i, s in enumerate(seeds)]
    return LogSpec(frames=frames, namespace=namespace, frame_id=namespace.strip("/") + "_optical")


def test_parse_camera_map() -> None:
    assert parse_camera_map(["front=cam0", "rear = cam1", "front=cam0"]) == {"front": "cam0", "rear": "cam1"}
    assert parse_camera_map(None) == {}
    for bad in (["front"], ["=cam0"], ["front=cam 0"], ["front=cam0", "front=cam1"]):
        with pytest.raises(UsageError, match="--camera-map"):
            parse_camera_map(bad)


def test_one_camera_map_serves_every_query_camera_said_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    map_log = write_log(tmp_path, "ros2-mcap", _spec("/cam0", range(6)), name="robot_a")
    query = write_log(tmp_path, "ros1-bag", _spec("/front", range(6)), name="robot_b")
    build_map([map_log], tmp_path / "map.mcap", method="thumbnail")
    assert main(["localize", str(query), "--map", str(tmp_path / "map.mcap"), "-o", str(tmp_path / "loc.mcap"),
                 "--poses", str(tmp_path / "poses.txt")]) == 0
    err = capsys.readouterr().err
    assert err.count("the map's only camera 'cam0' serves query camera 'front'") == 1
    entries = read_poses(tmp_path / "poses.txt")
    assert {e.camera for e in entries} == {"front"} and len(entries) == 6  # named by the query camera
    assert evaluate(tmp_path / "poses.txt", [query])["0.25m_2deg"][-1] == 1.0


@pytest.fixture
def two_camera_map(tmp_path: Path) -> Path:
    """A map with cameras cam0 (y = 0) and cam1 (y = 100 m, other images)."""
    logs = [write_log(tmp_path, "ros2-mcap", _spec("/cam0", range(6)), name="a"),
            write_log(tmp_path, "ros2-mcap", _spec("/cam1", range(50, 56), y_m=100.0), name="b")]
    build_map(logs, tmp_path / "map2.mcap", method="thumbnail")
    assert set(load_map(tmp_path / "map2.mcap").cameras) == {"cam0", "cam1"}
    return tmp_path / "map2.mcap"


def test_camera_map_pairs_a_query_camera_with_a_map_camera(two_camera_map: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    query = write_log(tmp_path, "ros2-mcap", _spec("/front", range(50, 56), y_m=100.0), name="robot_b")
    base = ["localize", str(query), "--map", str(two_camera_map), "-o", str(tmp_path / "loc.mcap"),
            "--poses", str(tmp_path / "poses.txt")]
    assert main(base) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "query camera 'front' is missing from the map (map cameras: cam0, cam1)" in err[0]
    assert "--camera-map front=MAP_CAMERA" in err[0]
    assert not (tmp_path / "loc.mcap").exists()
    assert main([*base, "--camera-map", "front=cam1"]) == 0
    locs = [m for _, _, m in read_logloc_channels(tmp_path / "loc.mcap", "localization")]
    assert {m.map_camera for m in locs} == {"cam1"} and len(locs) == 6
    assert evaluate(tmp_path / "poses.txt", [query])["0.25m_2deg"][-1] == 1.0  # cam1's poses, y = 100 m
    assert main([*base, "--camera-map", "front=cam7"]) == 2
    assert "the map has no camera 'cam7'" in capsys.readouterr().err
    assert main([*base, "--camera-map", "rear=cam1"]) == 2
    assert "names camera 'rear', which is not in the logs" in capsys.readouterr().err


def test_build_map_merges_robots_cameras_into_one(tmp_path: Path) -> None:
    robot_a = write_log(tmp_path, "ros2-mcap", _spec("/cam0", range(5)), name="robot_a")
    robot_b = write_log(tmp_path, "ros1-bag", _spec("/front", range(20, 25), y_m=50.0, t0=T0 + 7), name="robot_b")
    out = tmp_path / "fleet_map.mcap"
    assert main(["-q", "build-map", str(robot_a), str(robot_b), "-o", str(out), "--method", "thumbnail",
                 "--camera-map", "front=cam0"]) == 0
    mp = load_map(out)
    assert set(mp.cameras) == {"cam0"}
    cam = mp.cameras["cam0"]
    assert len(cam) == 10 and cam.namespace == "/cam0"
    assert sorted(np.round(cam.positions[:, 1]).tolist()) == [0.0] * 5 + [50.0] * 5
    (entry,) = mp.meta["cameras"]
    assert entry["name"] == "cam0" and entry["frames"] == 10
    assert sorted(m["name"] for m in entry["merged"]) == ["cam0", "front"]
    # a query from robot b's camera now finds its images under the map camera cam0
    summary = localize([robot_b], out, tmp_path / "loc.mcap", tmp_path / "poses.txt")
    assert summary.queries == {"front": 5}
    assert evaluate(tmp_path / "poses.txt", [robot_b])["0.25m_2deg"][-1] == 1.0


def test_build_map_refuses_a_pairing_of_no_log_camera(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    robot_a = write_log(tmp_path, "ros2-mcap", _spec("/cam0", range(3)), name="robot_a")
    assert main(["build-map", str(robot_a), "-o", str(tmp_path / "m.mcap"), "--method", "thumbnail",
                 "--camera-map", "front=cam0"]) == 2
    assert "names camera 'front', which is not in the logs (cameras: cam0)" in capsys.readouterr().err
    assert not (tmp_path / "m.mcap").exists()
    with pytest.raises(MapError):
        load_map(tmp_path / "m.mcap")


def test_fleet_jobs_take_the_camera_map(tmp_path: Path) -> None:
    """Each fleet job sees one log, so a pairing of another log's camera is no error there."""
    robot_a = write_log(tmp_path, "ros2-mcap", _spec("/cam0", range(5)), name="robot_a")
    robot_b = write_log(tmp_path, "ros1-bag", _spec("/front", range(20, 25), y_m=50.0, t0=T0 + 7), name="robot_b")
    out = tmp_path / "fleet_map.mcap"
    assert main(["-q", "build-map", str(robot_a), str(robot_b), "-o", str(out), "--method", "thumbnail",
                 "--camera-map", "front=cam0", "--executor", "local"]) == 0
    assert {k: len(v) for k, v in load_map(out).cameras.items()} == {"cam0": 10}
    assert main(["-q", "localize", str(robot_b), str(robot_a), "--map", str(out), "-o", str(tmp_path / "l.mcap"),
                 "--poses", str(tmp_path / "p.txt"), "--camera-map", "front=cam0", "--executor", "local"]) == 0
    assert evaluate(tmp_path / "p.txt", [robot_a, robot_b])["0.25m_2deg"][-1] == 1.0


def test_one_camera_note_is_said_once_for_a_fleet_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    map_log = write_log(tmp_path, "ros2-mcap", _spec("/cam0", range(4)), name="robot_a")
    queries = [write_log(tmp_path / d, "ros2-mcap", _spec("/front", range(4)), name="run") for d in ("b", "c")]
    assert main(["-q", "build-map", str(map_log), "-o", str(tmp_path / "map.mcap"), "--method", "thumbnail"]) == 0
    capsys.readouterr()
    assert main(["localize", *map(str, queries), "--map", str(tmp_path / "map.mcap"), "-o", str(tmp_path / "l.mcap"),
                 "--poses", str(tmp_path / "p.txt"), "--executor", "local", "--name-by", "log"]) == 0
    assert capsys.readouterr().err.count("the map's only camera 'cam0' serves query camera 'front'") == 1
