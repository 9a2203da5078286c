"""`logloc localize --sequence N --odometry-topic T` end to end, on logs written by the real
writers (mcap for ROS 2 MCAP, rosbags for a ROS 1 bag) with a nav_msgs/Odometry topic made
from the ground truth plus a seeded drift, in a frame of its own ("odom")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.cli import main
from logloc.io.posefile import read_poses
from logloc.pipeline import build_map
from logloc.types import Pose
from tests.logfactory import FrameSpec, LogSpec, line_poses, smooth_image, write_log

N = 80  # map places, 10 m apart, 10 Hz
STEP_M = 10.0
T0 = 1_700_000_000_000_000_000
SCALE_DRIFT = 0.04  # the odometry reads 4% long ...
STEP_NOISE_M = 0.5  # ... with a seeded error on every step


def _motion(seed: int) -> np.ndarray:
    """Query positions along the map's line: a speed drawn afresh for every frame (0.5 to 3
    map spacings per frame at the map's rate) and stops of 3-7 frames. No straight line in
    log time fits it; the travelled distance does."""
    rng = np.random.default_rng(seed)
    x, xs = 0.0, []
    while x <= (N - 1) * STEP_M:
        xs.append(x)
        if rng.random() < 0.1:
            xs += [x] * int(rng.integers(3, 8))
        x += float(rng.choice([5.0, 10.0, 20.0, 30.0]))
    return np.asarray(xs)


def _odometry(xs: np.ndarray, seed: int) -> np.ndarray:
    """Travelled distance as a drifting odometry measures it (no motion reads as none)."""
    rng = np.random.default_rng(seed + 100)
    steps = np.diff(xs, prepend=xs[0])
    return np.cumsum(np.where(steps > 0, steps * (1 + SCALE_DRIFT) + rng.normal(0, STEP_NOISE_M, steps.shape), 0.0))


@pytest.fixture(scope="module")
def odometry_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path], np.ndarray]:
    root = tmp_path_factory.mktemp("odometry")
    rot = line_poses(1)[0].rotation
    map_spec = LogSpec([FrameSpec(T0 + i * 100_000_000, smooth_image(i), Pose.from_rt(rot, [i * STEP_M, 0.0, 1.5]))
                        for i in range(N)])
    build_map([write_log(root, "ros2-mcap", map_spec, name="maplog")], root / "map.mcap", method="thumbnail")
    xs = _motion(1)
    odo = _odometry(xs, 1)
    # the odometry frame is turned and shifted against the world: only distances carry over
    yaw = 0.7
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    frames, odometry = [], []
    for k, x in enumerate(xs):
        place = int(round(x / STEP_M))
        # a weak view: the place's image blended 30/70 with one no map image shows
        img = 0.3 * smooth_image(place).astype(np.float32) + 0.7 * smooth_image(10_000 + k).astype(np.float32)
        stamp = T0 + 7 + k * 100_000_000
        frames.append(FrameSpec(stamp, img.astype(np.uint8), Pose.from_rt(rot, [x, 0.0, 1.5])))
        odometry.append((stamp, Pose.from_rt(rz @ rot, rz @ np.array([odo[k], 0.0, 0.0]) + [3.0, -2.0, 0.0])))
    spec = LogSpec(frames, odometry=odometry, odometry_topic="/wheel/odom")
    queries = {fmt: write_log(root / fmt, fmt, spec, name="query") for fmt in ("ros2-mcap", "ros1-bag")}
    # the same drive the other way round: the route backwards, its odometry as it plays
    back = [FrameSpec(f.stamp_ns, g.image, g.world_from_camera) for f, g in zip(frames, frames[::-1], strict=True)]
    back_odo = [(s, Pose.from_rt(rz @ rot, rz @ np.array([odo[-1] - o, 0.0, 0.0]) + [3.0, -2.0, 0.0]))
                for (s, _), o in zip(odometry, odo[::-1], strict=True)]
    queries["backwards"] = write_log(root / "backwards", "ros2-mcap",
                                     LogSpec(back, odometry=back_odo, odometry_topic="/wheel/odom"), name="query")
    return root, queries, xs


def _recall(root: Path, query: Path, xs: np.ndarray, name: str, *extra: str) -> float:
    out, poses = root / f"{name}.mcap", root / f"{name}.txt"
    assert main(["-q", "localize", str(query), "--map", str(root / "map.mcap"), "-o", str(out),
                 "--poses", str(poses), *extra]) == 0
    est = {e.stamp_ns // 1000: e.world_from_camera.t_xyz[0] for e in read_poses(poses)}
    stamps = [(T0 + 7 + k * 100_000_000) // 1000 for k in range(len(xs))]
    assert len(est) == len(xs)
    return float(np.mean([abs(est[s] - x) <= STEP_M for s, x in zip(stamps, xs, strict=True)]))


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1-bag"])
def test_odometry_topic_carries_sequences_through_speed_changes(
        odometry_logs: tuple[Path, dict[str, Path], np.ndarray], fmt: str) -> None:
    root, queries, xs = odometry_logs
    q = queries[fmt]
    single = _recall(root, q, xs, f"{fmt}_single")
    by_time = _recall(root, q, xs, f"{fmt}_time", "--sequence", "10")
    by_odometry = _recall(root, q, xs, f"{fmt}_odo", "--sequence", "10", "--odometry-topic", "/wheel/odom")
    assert single < 0.75, single  # the views are weak on their own
    # the ground-truth pose topic is never taken for odometry: without the flag the search
    # runs in log time, where the random speeds break every straight path and leave the
    # variable-speed one (the default) well short of the odometry's
    lines = _recall(root, q, xs, f"{fmt}_lines", "--sequence", "10", "--sequence-search", "lines")
    assert lines < single
    assert by_time < by_odometry - 0.1, (single, by_time, by_odometry)
    assert by_odometry >= 0.9, (single, by_time, by_odometry)


def test_odometry_on_a_route_driven_backwards(odometry_logs: tuple[Path, dict[str, Path], np.ndarray]) -> None:
    root, queries, xs = odometry_logs
    back = xs[::-1]
    by_odometry = _recall(root, queries["backwards"], back, "back_odo", "--sequence", "10",
                          "--odometry-topic", "/wheel/odom")
    assert by_odometry >= 0.9, by_odometry


def test_missing_odometry_topic_exits_2(odometry_logs: tuple[Path, dict[str, Path], np.ndarray], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    root, queries, _ = odometry_logs
    out = tmp_path / "o.mcap"
    assert main(["localize", str(queries["ros2-mcap"]), "--map", str(root / "map.mcap"), "-o", str(out),
                 "--poses", str(tmp_path / "p.txt"), "--sequence", "10", "--odometry-topic", "/odom"]) == 2
    err = capsys.readouterr().err
    assert "no pose topic '/odom'" in err and "/wheel/odom" in err  # the sources are listed
    assert not out.exists()
