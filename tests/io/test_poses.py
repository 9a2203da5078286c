"""Tests for logloc.io.poses: message decoding, pose tracks, the TF buffer."""

from __future__ import annotations

import logging
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from logloc.errors import PoseError
from logloc.geometry import slerp
from logloc.io import _msg
from logloc.io.poses import (
    PoseSample,
    PoseSource,
    PoseTrack,
    TfBuffer,
    is_static_tf_topic,
    pose_samples,
)
from logloc.types import Pose

S45 = math.sqrt(0.5)  # sin/cos of 45 degrees
DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def rot_z(deg: float) -> Pose:
    h = math.radians(deg) / 2
    return Pose(np.array([math.cos(h), 0.0, 0.0, math.sin(h)]), np.zeros(3))


def pose_z(deg: float, t: tuple[float, float, float]) -> Pose:
    return Pose(rot_z(deg).q_wxyz, np.array(t))


# --------------------------------------------------------------------------- PoseTrack


def test_interpolate_midpoint_translation_and_slerp() -> None:
    track = PoseTrack()
    track.add(0, pose_z(0.0, (0.0, 0.0, 0.0)))
    track.add(10, pose_z(90.0, (2.0, 4.0, 6.0)))
    mid = track.interpolate(5, max_gap_ns=100)
    assert mid is not None
    np.testing.assert_allclose(mid.t_xyz, [1.0, 2.0, 3.0], atol=1e-12)
    c, s = math.cos(math.radians(22.5)), math.sin(math.radians(22.5))
    np.testing.assert_allclose(mid.q_wxyz, [c, 0.0, 0.0, s], atol=1e-12)
    quarter = track.interpolate(2, max_gap_ns=100)  # 20 % of the way: 18 degrees
    assert quarter is not None
    h = math.radians(18.0) / 2
    np.testing.assert_allclose(quarter.q_wxyz, [math.cos(h), 0, 0, math.sin(h)], atol=1e-12)
    np.testing.assert_allclose(quarter.t_xyz, [0.4, 0.8, 1.2], atol=1e-12)


def test_slerp_takes_the_short_way_round() -> None:
    track = PoseTrack()
    track.add(0, rot_z(170.0))
    track.add(10, rot_z(-170.0))  # 20 degrees further, across 180
    mid = track.interpolate(5, None)
    assert mid is not None
    assert abs(mid.q_wxyz[0]) < 1e-12
    assert abs(abs(mid.q_wxyz[3]) - 1.0) < 1e-12


def test_no_extrapolation_but_exact_ends() -> None:
    track = PoseTrack()
    track.add(100, pose_z(0.0, (1.0, 0.0, 0.0)))
    track.add(200, pose_z(0.0, (2.0, 0.0, 0.0)))
    assert track.interpolate(99, None) is None
    assert track.interpolate(201, None) is None
    first, last = track.interpolate(100, 1), track.interpolate(200, 1)
    assert first is not None
    assert last is not None
    assert first.t_xyz[0] == 1.0
    assert last.t_xyz[0] == 2.0


def test_gap_bound() -> None:
    track = PoseTrack()
    track.add(0, pose_z(0.0, (0.0, 0.0, 0.0)))
    track.add(10, pose_z(0.0, (1.0, 0.0, 0.0)))
    assert track.interpolate(5, max_gap_ns=9) is None
    at_bound = track.interpolate(5, max_gap_ns=10)
    assert at_bound is not None
    assert at_bound.t_xyz[0] == pytest.approx(0.5)
    assert track.interpolate(10, max_gap_ns=1) is not None  # exact hits need no bracket


def test_single_sample_and_empty_track() -> None:
    empty = PoseTrack()
    assert len(empty) == 0
    assert empty.interpolate(0, None) is None
    one = PoseTrack()
    one.add(5, Pose.identity())
    assert one.interpolate(5, 0) is not None
    assert one.interpolate(6, None) is None


def test_out_of_order_insertion_and_duplicates() -> None:
    track = PoseTrack()
    track.add(20, pose_z(0.0, (2.0, 0.0, 0.0)))
    track.add(0, pose_z(0.0, (0.0, 0.0, 0.0)))
    track.add(10, pose_z(0.0, (9.0, 0.0, 0.0)))
    track.add(10, pose_z(0.0, (1.0, 0.0, 0.0)))  # same stamp again: the later one wins
    assert len(track) == 3
    assert list(track.stamps_ns) == [0, 10, 20]
    np.testing.assert_allclose(track.positions()[:, 0], [0.0, 1.0, 2.0])
    p = track.interpolate(15, None)
    assert p is not None
    assert p.t_xyz[0] == pytest.approx(1.5)
    track.add(30, pose_z(0.0, (3.0, 0.0, 0.0)))  # adding after a query re-sorts
    p = track.interpolate(25, None)
    assert p is not None
    assert p.t_xyz[0] == pytest.approx(2.5)


def test_interpolate_many_matches_a_reference_loop() -> None:
    rng = np.random.default_rng(0)
    stamps = np.sort(rng.choice(np.arange(1_700_000_000_000_000_000, 1_700_000_000_000_100_000),
                                size=50, replace=False))
    qs = rng.normal(size=(50, 4))
    ts = rng.normal(size=(50, 3))
    track = PoseTrack()
    for i in rng.permutation(50):
        track.add(int(stamps[i]), Pose(qs[i], ts[i]))
    query = rng.integers(stamps[0] - 5_000, stamps[-1] + 5_000, size=400)
    query[:5] = stamps[:5]
    max_gap = 3_000
    got = track.interpolate_many(query, max_gap)
    n_valid = 0
    for stamp, pose in zip(query, got, strict=True):
        j = int(np.searchsorted(stamps, stamp, side="right"))  # stamps[j-1] <= stamp < stamps[j]
        if j >= 1 and stamps[j - 1] == stamp:
            expected: Pose | None = Pose(qs[j - 1], ts[j - 1])
        elif 1 <= j < len(stamps) and stamps[j] - stamps[j - 1] <= max_gap:
            f = (stamp - stamps[j - 1]) / (stamps[j] - stamps[j - 1])
            expected = Pose(slerp(qs[j - 1], qs[j], f), ts[j - 1] + f * (ts[j] - ts[j - 1]))
        else:
            expected = None
        if expected is None:
            assert pose is None
        else:
            n_valid += 1
            assert pose is not None
            assert pose.allclose(expected, atol=1e-9)
    assert 50 < n_valid < 400  # both branches were exercised


# --------------------------------------------------------------------------- TfBuffer

# base_from_camera for an optical camera looking along base +x: columns are the camera
# axes in base coordinates (x right = -y_base, y down = -z_base, z forward = +x_base).
R_BASE_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _robot_tf() -> TfBuffer:
    tf = TfBuffer()
    tf.add(PoseSample(0, "/world", "base", pose_z(0.0, (0.0, 0.0, 0.0))))
    tf.add(PoseSample(10, "world", "/base", pose_z(90.0, (10.0, 0.0, 0.0))))
    tf.add(PoseSample(0, "base", "camera", Pose.from_rt(R_BASE_CAM, [1.0, 0.0, 0.0])), static=True)
    return tf


def test_tf_chain_static_and_dynamic_edge() -> None:
    tf = _robot_tf()
    world_from_camera = tf.lookup("world", "camera", 5, max_gap_ns=100)
    assert world_from_camera is not None
    # At t=5 the base is at (5, 0, 0), turned 45 degrees; the camera sits 1 m ahead of it.
    r_world_base = np.array([[S45, -S45, 0.0], [S45, S45, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(world_from_camera.t_xyz, [5.0 + S45, S45, 0.0], atol=1e-12)
    np.testing.assert_allclose(world_from_camera.rotation, r_world_base @ R_BASE_CAM, atol=1e-12)
    camera_from_world = tf.lookup("/camera", "/world", 5, max_gap_ns=100)
    assert camera_from_world is not None
    assert camera_from_world.allclose(world_from_camera.inverse())
    # A point 2 m ahead of the camera's centre is at z = 2 in the camera frame.
    ahead = np.array([5.0 + 3 * S45, 3 * S45, 0.0])
    np.testing.assert_allclose(camera_from_world.transform_points(ahead[None]), [[0, 0, 2.0]],
                               atol=1e-12)


def test_tf_lookup_between_siblings() -> None:
    tf = _robot_tf()
    tf.add(PoseSample(0, "base", "cam_left", pose_z(0.0, (0.0, 0.1, 0.0))), static=True)
    tf.add(PoseSample(0, "base", "cam_right", pose_z(90.0, (0.0, -0.1, 0.0))), static=True)
    left_from_right = tf.lookup("cam_left", "cam_right", 3, None)
    assert left_from_right is not None
    np.testing.assert_allclose(left_from_right.t_xyz, [0.0, -0.2, 0.0], atol=1e-12)
    assert left_from_right.allclose(pose_z(90.0, (0.0, -0.2, 0.0)))
    # Static-only paths work at any stamp, even outside the dynamic edge's range.
    assert tf.lookup("cam_left", "cam_right", 10**12, 1) is not None


def test_tf_missing_paths_give_none() -> None:
    tf = _robot_tf()
    tf.add(PoseSample(0, "other_world", "thing", Pose.identity()), static=True)
    assert tf.lookup("world", "thing", 5, None) is None  # two trees
    assert tf.lookup("world", "nowhere", 5, None) is None  # unknown frame
    assert tf.lookup("world", "camera", 11, None) is None  # dynamic edge not covered
    assert tf.lookup("world", "camera", 5, max_gap_ns=9) is None  # gap too long
    assert tf.lookup("base", "camera", 11, None) is not None  # static edge only
    same = tf.lookup("camera", "camera", 11, None)
    assert same is not None
    assert same.allclose(Pose.identity())
    assert tf.roots() == ["other_world", "world"]
    assert tf.frames() == ["base", "camera", "other_world", "thing", "world"]
    assert tf.has_frame("/base")
    assert not tf.has_frame("nowhere")
    assert tf.parent("camera") == "base"
    assert tf.is_static("camera")
    assert not tf.is_static("base")


def test_tf_conflicting_parent_and_cycle_are_dropped(caplog: pytest.LogCaptureFixture) -> None:
    tf = _robot_tf()
    with caplog.at_level(logging.WARNING, logger="logloc.io.poses"):
        assert not tf.add(PoseSample(5, "odom", "base", Pose.identity()))
        assert not tf.add(PoseSample(5, "odom", "base", Pose.identity()))
        assert not tf.add(PoseSample(5, "camera", "world", Pose.identity()))  # cycle
    assert tf.parent("base") == "world"
    assert tf.rejected == 3
    assert sum("already has parent 'world'" in r.message for r in caplog.records) == 1  # once
    assert any("cycle" in r.message for r in caplog.records)
    assert tf.roots() == ["world"]


def test_tf_lookup_many_matches_lookup() -> None:
    tf = _robot_tf()
    stamps = np.array([-1, 0, 3, 5, 10, 11])
    many = tf.lookup_many("world", "camera", stamps, None)
    for stamp, got in zip(stamps, many, strict=True):
        one = tf.lookup("world", "camera", int(stamp), None)
        assert (got is None) == (one is None)
        assert got is None or one is None or got.allclose(one)
    assert [p is None for p in many] == [True, False, False, False, False, True]
    valid, q, t = tf.lookup_arrays("world", "camera", stamps, None)
    assert list(valid) == [p is not None for p in many]
    assert Pose(q[3], t[3]).allclose(many[3])  # type: ignore[arg-type]


# --------------------------------------------------------------------------- messages

Q90_XYZW = {"x": 0.0, "y": 0.0, "z": S45, "w": S45}  # 90 degrees about z, ROS field order
EXPECTED_POSE = pose_z(90.0, (1.0, 2.0, 3.0))


def _ros2_header(sec: int, nsec: int, frame: str) -> dict[str, Any]:
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}


def _ros2_pose() -> dict[str, Any]:
    return {"position": {"x": 1.0, "y": 2.0, "z": 3.0}, "orientation": Q90_XYZW}


def _ros2_transform_stamped(child: str) -> dict[str, Any]:
    return {
        "header": _ros2_header(7, 8, "/odom"),
        "child_frame_id": child,
        "transform": {"translation": {"x": 1.0, "y": 2.0, "z": 3.0}, "rotation": Q90_XYZW},
    }


def _decode_all(path: Path, factory: Any) -> list[tuple[str, Any]]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[factory])
        return [(s.name if s else "", m) for s, _, _, m in reader.iter_decoded_messages()]


def test_pose_samples_mcap_ros2(tmp_path: Path) -> None:
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "poses.mcap"
    cov = [0.0] * 36
    with path.open("wb") as f:
        w = Writer(f)

        def schema(name: str) -> Any:
            return w.register_msgdef(name, store.generate_msgdef(name, ros_version=2)[0])

        w.write_message("/pose", schema("geometry_msgs/msg/PoseStamped"),
                        {"header": _ros2_header(1, 2, "/map"), "pose": _ros2_pose()}, 1)
        w.write_message("/pose_cov", schema("geometry_msgs/msg/PoseWithCovarianceStamped"),
                        {"header": _ros2_header(3, 4, "map"),
                         "pose": {"pose": _ros2_pose(), "covariance": cov}}, 2)
        twist = {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                           "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, "covariance": cov}
        w.write_message("/odom", schema("nav_msgs/msg/Odometry"),
                        {"header": _ros2_header(5, 6, "odom"), "child_frame_id": "base_link",
                         "pose": {"pose": _ros2_pose(), "covariance": cov}, "twist": twist}, 3)
        w.write_message("/tf", schema("tf2_msgs/msg/TFMessage"),
                        {"transforms": [_ros2_transform_stamped("/a"),
                                        _ros2_transform_stamped("b")]}, 4)
        w.write_message("/ts", schema("geometry_msgs/msg/TransformStamped"),
                        _ros2_transform_stamped("c"), 5)
        w.finish()
    decoded = _decode_all(path, DecoderFactory())
    got = [(s.stamp_ns, s.parent_frame, s.child_frame, s.parent_from_child)
           for name, msg in decoded for s in pose_samples(name, msg)]
    assert [g[:3] for g in got] == [
        (1_000_000_002, "map", ""),
        (3_000_000_004, "map", ""),
        (5_000_000_006, "odom", "base_link"),
        (7_000_000_008, "odom", "a"),
        (7_000_000_008, "odom", "b"),
        (7_000_000_008, "odom", "c"),
    ]
    for g in got:
        assert g[3].allclose(EXPECTED_POSE, atol=1e-12)


def _ros1_mcap(tmp_path: Path) -> Path:
    """A ROS 1 MCAP written with the mcap writer and rosbags' ROS 1 serializer."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                      "tf2_msgs/msg/TFMessage"))
    t = store.types
    header = t["std_msgs/msg/Header"](seq=0, stamp=t["builtin_interfaces/msg/Time"](
        sec=11, nanosec=12), frame_id="/world")
    orientation = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=S45, w=S45)
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0), orientation=orientation)
    vec0 = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    odom = t["nav_msgs/msg/Odometry"](
        header=header, child_frame_id="/base",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=vec0, angular=vec0),
            covariance=np.zeros(36)))
    tfs = t["geometry_msgs/msg/TransformStamped"](
        header=header, child_frame_id="/base",
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0),
            rotation=orientation))
    tfm = t["tf2_msgs/msg/TFMessage"](transforms=[tfs, tfs])
    path = tmp_path / "ros1.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros1", library="test")
        for i, (topic, msg) in enumerate([("/odom", odom), ("/tf", tfm)]):
            msgdef = store.generate_msgdef(msg.__msgtype__, ros_version=1)[0]
            sid = w.register_schema(msg.__msgtype__.replace("/msg/", "/"), "ros1msg",
                                    msgdef.encode())
            cid = w.register_channel(topic, "ros1", sid)
            w.add_message(cid, log_time=i, publish_time=i,
                          data=bytes(store.serialize_ros1(msg, msg.__msgtype__)))
        w.finish()
    return path


def test_pose_samples_mcap_ros1_genpy(tmp_path: Path) -> None:
    from mcap_ros1.decoder import DecoderFactory

    decoded = _decode_all(_ros1_mcap(tmp_path), DecoderFactory())
    assert hasattr(decoded[0][1].header.stamp, "secs")  # genpy time, not ROS 2 style
    samples = [s for name, msg in decoded for s in pose_samples(name, msg)]
    assert [(s.stamp_ns, s.parent_frame, s.child_frame) for s in samples] == [
        (11_000_000_012, "world", "base")
    ] * 3
    assert all(s.parent_from_child.allclose(EXPECTED_POSE, atol=1e-12) for s in samples)


def test_pose_samples_rosbags_ros1_dataclasses(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    decoded = _decode_all(_ros1_mcap(tmp_path), _NullFactory())
    assert [name for name, _ in decoded] == ["nav_msgs/Odometry", "tf2_msgs/TFMessage"]
    for name, raw in decoded:
        if name == "nav_msgs/Odometry":
            msg = store.deserialize_ros1(raw, "nav_msgs/msg/Odometry")
            (s,) = pose_samples("nav_msgs/msg/Odometry", msg)
            assert (s.stamp_ns, s.parent_frame, s.child_frame) == (11_000_000_012, "world", "base")
            assert s.parent_from_child.allclose(EXPECTED_POSE, atol=1e-12)


class _NullFactory:
    """Hands back raw bytes so rosbags can deserialize them."""

    def decoder_for(self, encoding: str, schema: Any) -> Any:
        return lambda data: bytes(data)


def test_pose_samples_foxglove_protobuf(tmp_path: Path) -> None:
    import foxglove
    from foxglove import messages as fm
    from foxglove.channels import (
        FrameTransformChannel,
        FrameTransformsChannel,
        PoseInFrameChannel,
        PosesInFrameChannel,
    )
    from mcap_protobuf.decoder import DecoderFactory

    def ft(child: str) -> Any:
        return fm.FrameTransform(
            timestamp=fm.Timestamp(sec=3, nsec=4), parent_frame_id="world", child_frame_id=child,
            translation=fm.Vector3(x=1.0, y=2.0, z=3.0),
            rotation=fm.Quaternion(x=0.0, y=0.0, z=S45, w=S45))

    path = tmp_path / "fox.mcap"
    pose = fm.Pose(position=fm.Vector3(x=1.0, y=2.0, z=3.0),
                   orientation=fm.Quaternion(x=0.0, y=0.0, z=S45, w=S45))
    ctx = foxglove.Context()
    with foxglove.open_mcap(path, context=ctx):
        FrameTransformsChannel("/tf", context=ctx).log(
            fm.FrameTransforms(transforms=[ft("a"), ft("b")]), log_time=1)
        FrameTransformChannel("/ft", context=ctx).log(ft("c"), log_time=2)
        PoseInFrameChannel("/pose", context=ctx).log(
            fm.PoseInFrame(timestamp=fm.Timestamp(sec=5, nsec=6), frame_id="map", pose=pose),
            log_time=3)
        PoseInFrameChannel("/pose_no_rot", context=ctx).log(
            fm.PoseInFrame(timestamp=fm.Timestamp(sec=5, nsec=6), frame_id="map",
                           pose=fm.Pose(position=fm.Vector3(x=1.0, y=2.0, z=3.0))), log_time=4)
        other = fm.Pose(position=fm.Vector3(x=9.0, y=9.0, z=9.0))
        PosesInFrameChannel("/path", context=ctx).log(
            fm.PosesInFrame(timestamp=fm.Timestamp(sec=7, nsec=0), frame_id="map",
                            poses=[pose, other]), log_time=5)
    decoded = _decode_all(path, DecoderFactory())
    by_type = {name: list(pose_samples(name, msg)) for name, msg in decoded}
    tf = by_type[_msg.FOXGLOVE_FRAME_TRANSFORMS]
    assert [(s.stamp_ns, s.parent_frame, s.child_frame) for s in tf] == [
        (3_000_000_004, "world", "a"), (3_000_000_004, "world", "b")]
    assert by_type[_msg.FOXGLOVE_FRAME_TRANSFORM][0].child_frame == "c"
    poses = [s for name, msg in decoded if name == _msg.FOXGLOVE_POSE_IN_FRAME
             for s in pose_samples(name, msg)]
    assert poses[0].stamp_ns == 5_000_000_006
    assert poses[0].parent_frame == "map"
    assert poses[0].parent_from_child.allclose(EXPECTED_POSE, atol=1e-12)
    # An unset orientation is the identity, not a zero quaternion.
    assert poses[1].parent_from_child.allclose(pose_z(0.0, (1.0, 2.0, 3.0)))
    (first,) = by_type[_msg.FOXGLOVE_POSES_IN_FRAME]
    assert first.parent_from_child.allclose(EXPECTED_POSE, atol=1e-12)
    for s in tf + by_type[_msg.FOXGLOVE_FRAME_TRANSFORM]:
        assert s.parent_from_child.allclose(EXPECTED_POSE, atol=1e-12)


def test_pose_samples_json_dicts() -> None:
    fox = {"timestamp": {"sec": 1, "nsec": 2}, "parent_frame_id": "/w", "child_frame_id": "c",
           "translation": {"x": 1, "y": 2, "z": 3}, "rotation": Q90_XYZW}
    (s,) = pose_samples("foxglove.FrameTransform", fox)
    assert (s.stamp_ns, s.parent_frame, s.child_frame) == (1_000_000_002, "w", "c")
    assert s.parent_from_child.allclose(EXPECTED_POSE, atol=1e-12)
    ros = {"header": _ros2_header(1, 2, "map"), "pose": _ros2_pose()}
    (p,) = pose_samples("geometry_msgs/msg/PoseStamped", ros)
    assert p.parent_from_child.allclose(EXPECTED_POSE, atol=1e-12)
    assert pose_samples("foxglove.PosesInFrame", {"timestamp": 0, "frame_id": "m", "poses": []}) == []


def test_bad_quaternions_are_skipped_and_counted(caplog: pytest.LogCaptureFixture) -> None:
    def tfs(child: str, rotation: dict[str, float]) -> dict[str, Any]:
        d = _ros2_transform_stamped(child)
        d["transform"]["rotation"] = rotation
        return d

    msg = {"transforms": [
        tfs("zero", {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}),
        tfs("nan", {"x": float("nan"), "y": 0.0, "z": 0.0, "w": 1.0}),
        tfs("good", Q90_XYZW),
    ]}
    skipped: Counter[str] = Counter()
    samples = pose_samples(_msg.TF_MESSAGE, msg, skipped)
    assert [s.child_frame for s in samples] == ["good"]
    assert skipped == Counter({"odom->zero": 1, "odom->nan": 1})
    with caplog.at_level(logging.WARNING, logger="logloc.io.poses"):
        assert len(pose_samples(_msg.TF_MESSAGE, msg)) == 1
    assert sum("dropped" in r.message for r in caplog.records) == 2
    inf_pos = {"header": _ros2_header(0, 0, "m"),
               "pose": {"position": {"x": float("inf")}, "orientation": Q90_XYZW}}
    assert pose_samples(_msg.POSE_STAMPED, inf_pos, skipped) == []


def test_unknown_type_raises() -> None:
    with pytest.raises(PoseError, match=r"sensor_msgs/Image.*carries no pose"):
        pose_samples("sensor_msgs/msg/Image", {})


def test_pose_source_kind_and_static_topics() -> None:
    assert PoseSource("/tf", "tf2_msgs/msg/TFMessage", 3).kind == "tf"
    assert PoseSource("/odom", "nav_msgs/msg/Odometry", 3).kind == "pose"
    assert is_static_tf_topic("/tf_static")
    assert is_static_tf_topic("/robot1/tf_static/")
    assert not is_static_tf_topic("/tf")


T265_BAG = DATA / "t265" / "trimmed_locoffice.bag"


@pytest.mark.skipif(not T265_BAG.exists(), reason="shared t265 data not present")
def test_real_t265_odometry_matches_kapture_export() -> None:
    """Decoded odometry agrees with kapture's own export of the same bag.

    kapture stores device_from_world with both the body and world axes turned from ROS
    (x forward, y left, z up) to camera axes (x right, y down, z forward), taking the
    odometry sample nearest each image.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    track = PoseTrack()
    with AnyReader([T265_BAG], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as reader:
        conns = [c for c in reader.connections if c.topic == "/camera/odom/sample"]
        for conn, _, raw in reader.messages(connections=conns):
            for s in pose_samples(conn.msgtype, reader.deserialize(raw, conn.msgtype)):
                assert (s.parent_frame, s.child_frame) == ("camera_odom_frame",
                                                           "camera_pose_frame")
                track.add(s.stamp_ns, s.parent_from_child)
    assert len(track) == 19
    optical_from_ros = Pose.from_rt(R_BASE_CAM.T, np.zeros(3))
    rows = [line.split(",") for line in
            (T265_BAG.parent / "ros_kapture/sensors/trajectories.txt").read_text().splitlines()
            if not line.startswith("#")]
    stamps = track.stamps_ns
    poses = track.poses()
    for row in rows:
        stamp_ns = int(row[0])
        v = [float(x) for x in row[2:]]
        kapture = Pose(np.array(v[:4]), np.array(v[4:]))
        nearest = poses[int(np.argmin(np.abs(stamps - stamp_ns)))][1]
        expected = optical_from_ros @ nearest.inverse() @ optical_from_ros.inverse()
        assert kapture.allclose(expected, atol=1e-9)
    # The first image comes before the first odometry sample: no extrapolation.
    assert track.interpolate(int(rows[0][0]), None) is None
    assert track.interpolate(int(rows[1][0]), 10_000_000) is not None
