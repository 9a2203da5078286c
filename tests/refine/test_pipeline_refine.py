"""build-map with local features and localize with refinement, end to end on synthetic logs."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from logloc import fleet
from logloc.cli import main
from logloc.io.mcap_logloc import read_localizations
from logloc.io.posefile import read_poses
from logloc.io.refinement import read_refinements
from logloc.mapdb import load_map
from logloc.pipeline import build_map, evaluate, localize
from logloc.refine.localizer import QueryRefiner, RefineConfig
from logloc.refine.mapping import MapFeatureExtractor
from logloc.synth import SynthConfig, generate
from logloc.types import CameraInfo, ImageFrame, Pose
from tests.logfactory import FrameSpec, LogSpec, line_poses, write_log

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
from eval_refine import strip_depth

METHOD = "thumbnail"


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("refine_synth")
    paths = generate(out, SynthConfig(frames=30, width=256, height=192, seed=11, route_length_m=100.0,
                                      query_conditions=("sunny",), dynamic=False))
    mono = out / "map_mono.mcap"
    strip_depth(paths[0], mono)
    return {"rgbd": paths[0], "mono": mono, "query": paths[1], "dir": out}


@pytest.fixture(scope="module")
def mono_map(synth: dict[str, Path]) -> Path:
    mp = synth["dir"] / "mono.map.mcap"
    build_map([synth["mono"]], mp, method=METHOD)
    return mp


def _row(table: object) -> dict[str, float]:
    t = table  # polars frame
    return t.filter(t["condition"] == "all").to_dicts()[0]  # type: ignore[attr-defined, no-any-return]


def test_mono_map_holds_triangulated_points_within_budget(synth: dict[str, Path], mono_map: Path) -> None:
    mp = load_map(mono_map)
    cam = mp.cameras["cam0"]
    assert mp.meta["format_version"] == "2"
    assert cam.local is not None and cam.model is not None and cam.camera_info is not None
    assert cam.model.width == 256 and cam.camera_info.k[0] > 0
    meta_cam = mp.meta["cameras"][0]
    assert meta_cam["intrinsics"]["fx"] == pytest.approx(cam.model.fx)
    assert meta_cam["camera_info"]["distortion_model"] == "plumb_bob"
    pts = cam.local.points
    assert pts.shape[0] > 200
    # triangulated points lie where the scene is: in front of the cameras that observe them
    for i in range(len(cam)):
        ids = cam.local.point_ids[i]
        assert ids.size == cam.local.keypoints[i].shape[0] and (ids >= 0).all()
        pc = cam.world_from_camera(i).inverse().transform_points(pts[ids].astype(np.float64))
        assert (pc[:, 2] > 0).all()
    sizes: dict[str, int] = {}
    with mono_map.open("rb") as f:
        for sch, ch, m in make_reader(f).iter_messages():
            sizes[ch.topic] = sizes.get(ch.topic, 0) + len(m.data)
            if ch.topic == "/cam0/logloc/map_points":
                assert sch is not None and sch.name == "sensor_msgs/msg/PointCloud2"
    assert (sizes["/cam0/logloc/local_features"] + sizes["/cam0/logloc/map_points"]) / len(cam) <= 64 * 1024


def test_refinement_beats_retrieval_on_fine_thresholds(synth: dict[str, Path], mono_map: Path, tmp_path: Path) -> None:
    q = synth["query"]
    s = localize([q], mono_map, tmp_path / "r.mcap", tmp_path / "r.txt", retrieval_poses_path=tmp_path / "rr.txt")
    localize([q], mono_map, tmp_path / "n.mcap", tmp_path / "n.txt", refine="none")
    assert (tmp_path / "rr.txt").read_bytes() == (tmp_path / "n.txt").read_bytes()
    assert len(read_poses(tmp_path / "r.txt")) == len(read_poses(tmp_path / "n.txt")) == 30
    assert s.refined["cam0"] >= 12
    refined, retrieval = _row(evaluate(tmp_path / "r.txt", [q])), _row(evaluate(tmp_path / "n.txt", [q]))
    assert retrieval["0.25m_2deg"] == 0.0  # the query runs beside the map
    assert refined["0.5m_5deg"] >= 0.5
    assert refined["5m_10deg"] >= retrieval["5m_10deg"]
    locs = read_localizations([tmp_path / "r.mcap"])
    assert sum(bool(v.refined) for v in locs.values()) == s.refined["cam0"]
    assert all(v.inliers >= 12 for v in locs.values() if v.refined)
    assert all(v.refined is False for v in read_localizations([tmp_path / "n.mcap"]).values())
    # the refinement channel: one message per query whose refinement estimated a pose, which
    # says whether it was believed; every written refined pose has one saying so
    refs = read_refinements([tmp_path / "r.mcap"])
    assert set(refs) <= set(locs)
    assert {k for k, v in locs.items() if v.refined} == {k for k, v in refs.items() if v.refined}
    assert all(v.reason and v.inliers > 0 for v in refs.values() if not v.refined)
    assert sum(not v.refined for v in refs.values()) == sum(s.rejected.values())
    assert all(v.verified >= 1 and v.best_verified_stamp_ns > 0 for v in refs.values() if v.refined)
    assert not read_refinements([tmp_path / "n.mcap"])


@pytest.fixture(scope="module")
def rgbd_map(synth: dict[str, Path]) -> Path:
    mp = synth["dir"] / "rgbd.map.mcap"
    build_map([synth["rgbd"]], mp, method=METHOD)
    return mp


def test_depth_map_lifts_points_and_refines(synth: dict[str, Path], rgbd_map: Path, tmp_path: Path) -> None:
    mp = rgbd_map
    cam = load_map(mp).cameras["cam0"]
    assert cam.local is not None
    # every kept keypoint has a point; points that several depth images see are one point
    # (tracks, as in a mono map), the others keep their own lifted point
    obs = cam.local.observations()
    assert cam.local.keypoint_count > 30 * 50 and all((ids >= 0).all() for ids in cam.local.point_ids)
    assert (obs >= 2).sum() > 100 and cam.local.points.shape[0] < cam.local.keypoint_count
    assert int(obs.sum()) == cam.local.keypoint_count
    s = localize([synth["query"]], mp, tmp_path / "r.mcap", tmp_path / "r.txt")
    assert s.refined["cam0"] >= 12
    assert _row(evaluate(tmp_path / "r.txt", [synth["query"]]))["0.5m_5deg"] >= 0.5


def test_fleet_map_equals_single_process_map(synth: dict[str, Path], mono_map: Path, tmp_path: Path) -> None:
    out = tmp_path / "fleet.map.mcap"
    s = fleet.build_map([synth["mono"]], out, method=METHOD, executor="local", segment_s=2.0,
                        run_dir=tmp_path / "run")
    assert not s.failed
    assert len(s.jobs) > 1  # several time segments, one triangulation in the merge
    assert out.read_bytes() == mono_map.read_bytes()


def test_fleet_rgbd_map_equals_single_process_map(synth: dict[str, Path], rgbd_map: Path, tmp_path: Path) -> None:
    """Depth images are matched across the whole map too: jobs carry their lifted points to
    the merge, which builds the tracks once."""
    out = tmp_path / "fleet.map.mcap"
    s = fleet.build_map([synth["rgbd"]], out, method=METHOD, executor="local", segment_s=2.0,
                        run_dir=tmp_path / "run")
    assert not s.failed and len(s.jobs) > 1
    assert out.read_bytes() == rgbd_map.read_bytes()


def test_retrieval_only_map_and_refine_request(synth: dict[str, Path], tmp_path: Path,
                                               caplog: pytest.LogCaptureFixture) -> None:
    mp = tmp_path / "plain.map.mcap"
    build_map([synth["mono"]], mp, method=METHOD, local_features="none")
    cam = load_map(mp).cameras["cam0"]
    assert cam.local is None and cam.model is None
    with caplog.at_level(logging.WARNING):
        s = localize([synth["query"]], mp, tmp_path / "l.mcap", tmp_path / "l.txt", refine="pnp")
    assert s.refined == {} and len(read_poses(tmp_path / "l.txt")) == 30
    assert sum("no local features" in r.getMessage() for r in caplog.records) == 1


def _frames_log(tmp_path: Path, fmt: str, images: list[np.ndarray], camera_info: bool = True) -> Path:
    poses = line_poses(len(images))
    t0 = 1_700_000_000_000_000_000
    spec = LogSpec([FrameSpec(t0 + i * 100_000_000, im, poses[i]) for i, im in enumerate(images)],
                   camera_info=camera_info)
    return write_log(tmp_path, fmt, spec, name="q")


def test_black_frames_and_missing_camera_info_keep_retrieval_poses(
        mono_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    black = [np.zeros((192, 256, 3), np.uint8)] * 3
    q = _frames_log(tmp_path, "ros2-mcap", black)
    rc = main(["localize", str(q), "--map", str(mono_map), "-o", str(tmp_path / "b.mcap"),
               "--poses", str(tmp_path / "b.txt")])
    assert rc == 0 and len(read_poses(tmp_path / "b.txt")) == 3
    assert not any(v.refined for v in read_localizations([tmp_path / "b.mcap"]).values())
    q2 = _frames_log(tmp_path / "noinfo", "ros1-bag", black, camera_info=False)
    rc = main(["localize", str(q2), "--map", str(mono_map), "-o", str(tmp_path / "c.mcap"),
               "--poses", str(tmp_path / "c.txt")])
    err = capsys.readouterr().err
    assert rc == 0 and len(read_poses(tmp_path / "c.txt")) == 3
    assert err.count("has no CameraInfo") == 1 and "Traceback" not in err


def test_all_zero_camera_info_is_said_once(caplog: pytest.LogCaptureFixture) -> None:
    zero = CameraInfo(0, 0, (0.0,) * 9, (0.0,) * 5, "plumb_bob")
    frames = [ImageFrame("cam0", "/cam0", "/cam0/image_raw", i, i, "cam0", np.zeros((48, 64, 3), np.uint8),
                         camera_info=zero, world_from_camera=Pose.identity()) for i in range(3)]
    qr = QueryRefiner(RefineConfig())
    with caplog.at_level(logging.WARNING):
        for f in frames:
            qr.add(f, f.stamp_ns)
        mfe = MapFeatureExtractor(None, [])
        assert all(mfe.record(f) is None for f in frames)
    assert sum("no usable intrinsics" in r.getMessage() for r in caplog.records) == 2  # query once, map once
    assert mfe.camera_meta("cam0")["camera_info"]["k"] == [0.0] * 9


@pytest.mark.parametrize("fmt", ["ros1", "foxglove"])
def test_refinement_on_ros1_and_foxglove_logs(fmt: str, tmp_path: Path) -> None:
    paths = generate(tmp_path, SynthConfig(frames=24, width=224, height=168, seed=23, route_length_m=100.0,
                                           query_conditions=("rain",), dynamic=False, fmt=fmt))
    mp = tmp_path / "map.mcap"
    rc = main(["build-map", str(paths[0]), "-o", str(mp), "--method", METHOD])
    assert rc == 0
    cam = load_map(mp).cameras["cam0"]
    assert cam.local is not None and cam.local.points.shape[0] > 100
    obs = cam.local.observations()
    # the depth stream was read: shared points (tracks) and lifted points no other image saw
    assert (obs >= 2).sum() > 50 and (obs == 1).sum() > 50
    rc = main(["localize", str(paths[1]), "--map", str(mp), "-o", str(tmp_path / "l.mcap"),
               "--poses", str(tmp_path / "l.txt")])
    assert rc == 0
    locs = read_localizations([tmp_path / "l.mcap"])
    assert len(locs) == 24 and sum(bool(v.refined) for v in locs.values()) >= 10
    meta = json.loads(json.dumps(load_map(mp).meta["cameras"]))
    assert meta[0]["intrinsics"]["model"] in ("pinhole", "plumb_bob")


@pytest.mark.parametrize("two_sided", [False, True])
def test_sequence_pick_is_refined(synth: dict[str, Path], mono_map: Path, tmp_path: Path, two_sided: bool) -> None:
    q = synth["query"]
    s = localize([q], mono_map, tmp_path / "s.mcap", tmp_path / "s.txt", sequence=3, two_sided=two_sided)
    assert len(read_poses(tmp_path / "s.txt")) == 30 and s.refined["cam0"] >= 12
    assert _row(evaluate(tmp_path / "s.txt", [q]))["0.5m_5deg"] >= 0.5


def test_fleet_localize_equals_single_process(synth: dict[str, Path], mono_map: Path, tmp_path: Path) -> None:
    q = synth["query"]
    single = localize([q], mono_map, tmp_path / "a.mcap", tmp_path / "a.txt", retrieval_poses_path=tmp_path / "ar.txt")
    s = fleet.localize([q], mono_map, tmp_path / "b.mcap", tmp_path / "b.txt", executor="local", segment_s=2.0,
                       run_dir=tmp_path / "run", retrieval_poses_path=tmp_path / "br.txt")
    assert not s.failed and len(s.jobs) > 1
    assert s.result.refined == single.refined
    assert (tmp_path / "a.txt").read_bytes() == (tmp_path / "b.txt").read_bytes()
    # the retrieval-only poses are a part file like the others: the same lines as one process
    assert (tmp_path / "ar.txt").read_bytes() == (tmp_path / "br.txt").read_bytes()


def test_depth_in_another_frame_is_not_lifted(caplog: pytest.LogCaptureFixture) -> None:
    """Depth that is not registered to the colour camera (another optical frame) would put
    points in the wrong place: it is left out, said once, and the camera triangulated."""
    from types import SimpleNamespace

    rng = np.random.default_rng(2)
    info = CameraInfo(64, 48, (50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1), (0.0,) * 5, "plumb_bob")
    frames = [ImageFrame("cam0", "/cam0", "/cam0/image_raw", i, i, "cam0_optical",
                         rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), camera_info=info,
                         world_from_camera=Pose.identity()) for i in range(3)]

    def depth_log(frame_id: str) -> object:
        data = np.full((48, 64), 5.0, "<f4").tobytes()
        raws = [SimpleNamespace(log_time_ns=i, topic="/cam0/depth/image_raw", canonical_type="sensor_msgs/Image",
                                decoded={"header": {"stamp": {"sec": 0, "nanosec": i}, "frame_id": frame_id},
                                         "height": 48, "width": 64, "encoding": "32FC1", "is_bigendian": 0,
                                         "step": 64 * 4, "data": data}) for i in range(3)]
        return SimpleNamespace(messages=lambda topics, start=None, end=None: iter(raws))

    cams = [SimpleNamespace(name="cam0", depth_topic="/cam0/depth/image_raw")]
    same = MapFeatureExtractor(depth_log("cam0_optical"), cams)
    lifted = [same.record(f) for f in frames]
    for r in lifted:
        assert r is not None and len(r.features) and r.depth_points.shape == (len(r.features), 3)
        assert np.isfinite(r.depth_points[:, 2]).any()
    other = MapFeatureExtractor(depth_log("cam0_depth_optical"), cams)
    with caplog.at_level(logging.WARNING):
        recs = [other.record(f) for f in frames]
    assert all(r is not None and r.depth_points.shape == (0, 3) for r in recs)
    assert sum("not registered" in r.getMessage() for r in caplog.records) == 1


def test_verify_k_flag_bounds_the_verified_candidates(synth: dict[str, Path], mono_map: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    base = ["-q", "localize", str(synth["query"]), "--map", str(mono_map), "--top-k", "1"]
    outs = {}
    for k in ("30", "2"):
        assert main([*base, "-o", str(tmp_path / f"{k}.mcap"), "--poses", str(tmp_path / f"{k}.txt"),
                     "--verify-k", k]) == 0
        outs[k] = read_refinements([tmp_path / f"{k}.mcap"])
    assert max(v.verified for v in outs["30"].values()) > 2  # the default verifies more ...
    assert outs["2"] and max(v.verified for v in outs["2"].values()) <= 2  # ... than asked here
    capsys.readouterr()
    assert main([*base, "-o", str(tmp_path / "x.mcap"), "--poses", str(tmp_path / "x.txt"), "--verify-k", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "verification candidates must be >= 0" in err[0]
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "x.txt").exists()
