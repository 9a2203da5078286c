"""Geometry that must not slip through: images of another size than their CameraInfo (their
intrinsics are scaled to the decoded image, or refused where the view was cropped), no refined
pose far from every map image, and world coordinates far from zero (1e6, 1e9, 1e12 m)."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from logloc.io.images import encode_jpeg
from logloc.io.log import open_log
from logloc.io.posefile import read_poses
from logloc.types import Pose
from tests.hostile.helpers import run_cli, write_messages
from tests.logfactory import TS2, FrameSpec, simple_spec, smooth_image, write_log

N = 12
Msgs = list[tuple[str, str, int, Any]]
W, H = 64, 48


def _info_for(width: int, height: int) -> Any:
    """An edit giving every CameraInfo message the calibration logfactory writes for an image
    of ``width`` x ``height`` (fx = 0.8 w, cx = w / 2)."""
    def edit(msgs: Msgs) -> Msgs:
        out: Msgs = []
        for topic, typ, t, msg in msgs:
            if typ == "sensor_msgs/msg/CameraInfo":
                k = np.array([width * 0.8, 0, width / 2, 0, width * 0.8, height / 2, 0, 0, 1], np.float64)
                msg = TS2.types[typ](**{**{f: getattr(msg, f) for f in msg.__dataclass_fields__},
                                        "width": width, "height": height, "k": k})
            out.append((topic, typ, t, msg))
        return out
    return edit


def _k(info: Any) -> tuple[float, float, float, float]:
    return info.k[0], info.k[4], info.k[2], info.k[5]


@pytest.mark.parametrize("fmt", ["ros2-mcap", "rosbag2-db3"])
@pytest.mark.parametrize("factor", [2.0, 0.5, 3.0])
def test_resized_stream_gets_scaled_intrinsics(tmp_path: Path, caplog: pytest.LogCaptureFixture, fmt: str,
                                               factor: float) -> None:
    cw, ch = int(W * factor), int(H * factor)
    log = write_messages(tmp_path, fmt, simple_spec(N), _info_for(cw, ch), name="resized")
    with caplog.at_level(logging.WARNING), open_log(log) as lg:
        frames = list(lg.frames())
    assert len(frames) == N
    for f in frames:
        assert f.camera_info is not None and (f.camera_info.width, f.camera_info.height) == (W, H)
        fx, fy, cx, cy = _k(f.camera_info)
        assert fx == pytest.approx(W * 0.8) and fy == pytest.approx(W * 0.8)
        # scaled about pixel centres: within half a pixel of logfactory's w / 2 at the image's size
        assert abs(cx - W / 2) <= 0.5 + 1e-9 and abs(cy - H / 2) <= 0.5 + 1e-9
    said = [r.getMessage() for r in caplog.records if "calibration is for" in r.getMessage()]
    assert len(said) == 1 and f"{cw}x{ch}" in said[0] and "scaled" in said[0]


def test_size_change_mid_log(tmp_path: Path) -> None:
    spec = simple_spec(N)
    spec.frames = [FrameSpec(f.stamp_ns, f.image if i < N // 2 else smooth_image(i, 2 * H, 2 * W), f.world_from_camera)
                   for i, f in enumerate(spec.frames)]
    log = write_messages(tmp_path, "ros2-mcap", spec, _info_for(W, H), name="switch")
    with open_log(log) as lg:
        frames = list(lg.frames())
    sizes = [(f.camera_info.width, f.camera_info.height) for f in frames if f.camera_info is not None]
    assert sizes == [(W, H)] * (N // 2) + [(2 * W, 2 * H)] * (N - N // 2)
    assert _k(frames[-1].camera_info)[0] == pytest.approx(2 * W * 0.8)
    assert all(f.image.shape[:2] == (f.camera_info.height, f.camera_info.width) for f in frames)  # type: ignore[union-attr]


@pytest.mark.parametrize(("cw", "ch"), [(W, W), (2 * W, H), (H, W)])
def test_other_aspect_ratio_refuses_the_calibration(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                    cw: int, ch: int) -> None:
    log = write_messages(tmp_path, "ros2-mcap", simple_spec(N), _info_for(cw, ch), name="cropped")
    with caplog.at_level(logging.WARNING), open_log(log) as lg:
        frames = list(lg.frames())
    assert len(frames) == N and all(f.camera_info is None for f in frames)
    said = [r.getMessage() for r in caplog.records if "aspect ratio" in r.getMessage()]
    assert len(said) == 1 and str(log) in said[0]


def test_damaged_first_camera_info_takes_the_next(tmp_path: Path) -> None:
    """The first CameraInfo's bytes cut short (it does not decode): the next one is used."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    path = write_log(tmp_path, "ros2-mcap", simple_spec(N), name="intact")
    out = tmp_path / "bad_info.mcap"
    with path.open("rb") as f, out.open("wb") as g:
        r = make_reader(f)
        s = r.get_summary()
        assert s is not None
        w = Writer(g)
        w.start(profile="ros2", library="logloc-tests")
        sids = {k: w.register_schema(v.name, v.encoding, v.data) for k, v in s.schemas.items()}
        cids = {k: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id]) for k, c in s.channels.items()}
        cut = False
        for _s, c, m in r.iter_messages():
            data = bytes(m.data)
            if c.topic.endswith("camera_info") and not cut:
                data, cut = data[:12], True
            w.add_message(cids[c.id], log_time=m.log_time, data=data, publish_time=m.publish_time)
        w.finish()
    with open_log(out) as lg:
        frames = list(lg.frames())
    assert len(frames) == N and all(f.camera_info is not None and f.camera_info.width == W for f in frames)


# -- world coordinates far from zero --------------------------------------------------------

OFFSETS = [(1e6, 0.0, 0.0), (1e9, -1e9, 0.0), (1e12, 1e12, 5e3), (0.0, 0.0, 1e12), (-1e12, 3e11, 0.0)]


def _shifted(n: int, off: tuple[float, float, float]) -> Any:
    spec = simple_spec(n)
    spec.frames = [FrameSpec(f.stamp_ns, f.image, Pose(f.world_from_camera.q_wxyz, f.world_from_camera.t_xyz + off))
                   for f in spec.frames]
    return spec


def _errors(capfd: pytest.CaptureFixture[str], tmp: Path, off: tuple[float, float, float], *extra: str) -> list[float]:
    spec = _shifted(N, off)
    m = write_log(tmp, "ros2-mcap", spec, name="m")
    mp = tmp / "map.mcap"
    if not mp.exists():
        assert run_cli(capfd, "build-map", m, "-o", mp, "--method", "thumbnail").code == 0
    r = run_cli(capfd, "localize", m, "--map", mp, "-o", tmp / "l.mcap", "--poses", tmp / "p.txt",
                "--pose-format", "tum", *extra)
    assert r.code == 0, r.err
    truth = {f.stamp_ns: f.world_from_camera for f in spec.frames}
    return [float(np.linalg.norm(e.world_from_camera.t_xyz - truth[e.stamp_ns].t_xyz))
            for e in read_poses(tmp / "p.txt", fmt="tum")]


_BASE: dict[tuple[str, ...], list[float]] = {}
HOWS = {"top1": (), "ewb": ("--pose-from", "ewb"), "csi": ("--pose-from", "csi"), "bdi": ("--pose-from", "bdi"),
        "sequence": ("--sequence", "3")}
CASES = [(o, h) for o in OFFSETS for h in ("top1", "ewb")] + [(OFFSETS[2], h) for h in ("csi", "bdi", "sequence")]


@pytest.mark.parametrize(("off", "how"), CASES, ids=[f"{o[0]:g},{o[1]:g},{o[2]:g}-{h}" for o, h in CASES])
def test_far_coordinates_keep_their_precision(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory,
                                              capfd: pytest.CaptureFixture[str], off: tuple[float, float, float],
                                              how: str) -> None:
    """The same query against the same map gives the same errors at any offset, to within the
    offset's float64 resolution (a float32 anywhere costs metres at 1e9 and km at 1e12)."""
    if HOWS[how] not in _BASE:
        _BASE[HOWS[how]] = _errors(capfd, tmp_path_factory.mktemp("zero"), (0.0, 0.0, 0.0), *HOWS[how])
    base = _BASE[HOWS[how]]
    far = _errors(capfd, tmp_path, off, *HOWS[how])
    ulp = 8 * math.ulp(max(abs(v) for v in off))
    assert len(far) == len(base) == N
    assert max(abs(a - b) for a, b in zip(far, base, strict=True)) <= max(ulp, 1e-9), (far, base)


def test_far_map_poses_round_trip_exactly(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    from logloc.mapdb import load_map

    off = (1e12 + 0.125, -1e12 - 0.25, 1e9 + 0.5)
    spec = _shifted(N, off)
    m = write_log(tmp_path, "ros2-mcap", spec, name="m")
    assert run_cli(capfd, "build-map", m, "-o", tmp_path / "map.mcap", "--method", "thumbnail").code == 0
    cam = load_map(tmp_path / "map.mcap").cameras["cam0"]
    assert cam.positions.dtype == np.float64
    want = np.array([f.world_from_camera.t_xyz for f in spec.frames])
    assert np.array_equal(cam.positions, want)


# -- refinement on a synthetic world (slow) ----------------------------------------------------


def _rewrite(src: Path, dst: Path, *, image_scale: float | None = None, from_image: int = 0,
             info_k_scale: float | None = None, shift: tuple[float, float, float] | None = None) -> Path:
    """A copy of a ROS 2 MCAP log by mcap's reader and writer: compressed images from the
    ``from_image``-th on resized by ``image_scale``, CameraInfo's focal lengths scaled by
    ``info_k_scale``, pose topics moved by ``shift`` (and /tf dropped, so poses come from them)."""
    import cv2
    from mcap.reader import make_reader
    from mcap.writer import Writer

    drop = {"/tf", "/tf_static"} if shift is not None else set()
    with src.open("rb") as f, dst.open("wb") as g:
        r = make_reader(f)
        summary = r.get_summary()
        assert summary is not None
        w = Writer(g)
        w.start(profile=r.get_header().profile, library="logloc-tests")
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids.get(c.schema_id, 0), dict(c.metadata))
                for cid, c in summary.channels.items() if c.topic not in drop}
        n = 0
        for s, ch, m in r.iter_messages():
            if ch.topic in drop:
                continue
            data = bytes(m.data)
            if s.name == "sensor_msgs/msg/CompressedImage":
                if image_scale is not None and n >= from_image:
                    msg = TS2.deserialize_cdr(data, s.name)
                    img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
                    size = (round(img.shape[1] * image_scale), round(img.shape[0] * image_scale))
                    small = np.ascontiguousarray(cv2.resize(img, size, interpolation=cv2.INTER_AREA))
                    msg.data = np.frombuffer(encode_jpeg(small), np.uint8)
                    data = bytes(TS2.serialize_cdr(msg, s.name))
                n += 1
            elif s.name == "sensor_msgs/msg/CameraInfo" and info_k_scale is not None:
                msg = TS2.deserialize_cdr(data, s.name)
                k = np.array(msg.k, np.float64)
                k[[0, 4]] *= info_k_scale
                msg.k = k
                data = bytes(TS2.serialize_cdr(msg, s.name))
            elif s.name == "geometry_msgs/msg/PoseStamped" and shift is not None:
                msg = TS2.deserialize_cdr(data, s.name)
                p = msg.pose.position
                p.x, p.y, p.z = p.x + shift[0], p.y + shift[1], p.z + shift[2]
                data = bytes(TS2.serialize_cdr(msg, s.name))
            w.add_message(cids[ch.id], log_time=m.log_time, data=data, publish_time=m.publish_time)
        for md in r.iter_metadata():
            w.add_metadata(md.name, dict(md.metadata))
        w.finish()
    return dst


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from logloc.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp("world")
    paths = generate(out, SynthConfig(frames=30, width=256, height=192, seed=11, route_length_m=100.0,
                                      query_conditions=("sunny",), dynamic=False))
    return {"map_log": paths[0], "query": paths[1], "dir": out}


def _localize_errors(world: dict[str, Path], query: Path, map_path: Path, tag: str) -> tuple[NDArray, NDArray]:
    """(position error per query, distance to the nearest map image per query) of a refined run."""
    from logloc.cli import main
    from logloc.mapdb import load_map

    poses = world["dir"] / f"{tag}.txt"
    code = main(["-q", "localize", str(query), "--map", str(map_path), "-o", str(world["dir"] / f"{tag}.mcap"),
                 "--poses", str(poses), "--pose-format", "tum", "--refine", "pnp"])
    assert code == 0
    with open_log(query) as lg:
        truth = {f.stamp_ns: f.world_from_camera for f in lg.frames(decode=False)}
    centres = load_map(map_path).cameras["cam0"].positions
    got = read_poses(poses, fmt="tum")
    err = np.array([np.linalg.norm(e.world_from_camera.t_xyz - truth[e.stamp_ns].t_xyz) for e in got])
    near = np.array([np.min(np.linalg.norm(centres - e.world_from_camera.t_xyz, axis=1)) for e in got])
    return err, near


def _world_map(world: dict[str, Path], shift: tuple[float, float, float] | None = None) -> Path:
    from logloc.cli import main

    tag = "map" if shift is None else f"map_{shift[0]:g}"
    mp = world["dir"] / f"{tag}.mcap"
    if not mp.exists():
        src = world["map_log"] if shift is None else _rewrite(world["map_log"], world["dir"] / f"{tag}_log.mcap",
                                                             shift=shift)
        assert main(["-q", "build-map", str(src), "-o", str(mp), "--method", "thumbnail"]) == 0
    return mp


@pytest.mark.slow
@pytest.mark.parametrize(("scale", "from_image"), [(0.5, 0), (0.5, 15), (0.75, 0)])
def test_resized_query_refines_as_well_as_the_original(world: dict[str, Path], scale: float,
                                                        from_image: int) -> None:
    mp = _world_map(world)
    base, _ = _localize_errors(world, world["query"], mp, "plain")
    q = _rewrite(world["query"], world["dir"] / f"q_{scale}_{from_image}.mcap", image_scale=scale,
                 from_image=from_image)
    err, near = _localize_errors(world, q, mp, f"resized_{scale}_{from_image}")
    assert len(err) == len(base)
    assert np.median(err) <= max(4 * np.median(base), 1.0), (np.median(err), np.median(base))
    assert near.max() <= 15 * 100.0 / 30  # no pose far from every map image (15 x the image spacing)


@pytest.mark.slow
@pytest.mark.parametrize("k_scale", [3.0, 0.3])
def test_wrong_calibration_never_puts_a_pose_far_from_the_map(world: dict[str, Path], k_scale: float) -> None:
    """Focal lengths off by a factor (a calibration of another lens): whatever refinement makes
    of it, no accepted pose lies far from every map image it was retrieved with."""
    mp = _world_map(world)
    q = _rewrite(world["query"], world["dir"] / f"q_fx{k_scale}.mcap", info_k_scale=k_scale)
    _err, near = _localize_errors(world, q, mp, f"fx{k_scale}")
    assert near.max() <= 15 * 100.0 / 30, near.max()


@pytest.mark.slow
@pytest.mark.parametrize("off", [(1e6, 0.0, 0.0), (1e9, -1e9, 0.0), (1e12, 1e12, 0.0), (0.0, 3e11, -2e10)])
def test_far_coordinates_refine_as_well_as_near_zero(world: dict[str, Path], off: tuple[float, float, float]) -> None:
    base, _ = _localize_errors(world, world["query"], _world_map(world), "plain")
    q = _rewrite(world["query"], world["dir"] / f"q_shift_{off[0]:g}.mcap", shift=off)
    err, near = _localize_errors(world, q, _world_map(world, off), f"shift_{off[0]:g}")
    assert near.max() <= 15 * 100.0 / 30
    assert np.median(err) <= np.median(base) + 0.05, (np.median(err), np.median(base))


def test_map_points_far_from_zero_keep_float64() -> None:
    from logloc.refine.store import encode_point_cloud, parse_point_cloud_xyz

    far = np.array([[1e12 + 0.125, -3e11 - 0.5, 12.25], [1e9 + 1.0, 2.0, 3.0]])
    got = parse_point_cloud_xyz(encode_point_cloud(1, "world", far, np.array([2, 3])))
    assert got.dtype == np.float64 and np.array_equal(got, far)
    near = np.array([[1.5, -2.25, 3.0]], np.float32)
    got = parse_point_cloud_xyz(encode_point_cloud(1, "world", near, np.array([1])))
    assert got.dtype == np.float32 and np.array_equal(got, near)  # maps near zero: as before
