"""open_log over every format: frames, poses, camera info, filters, merging, bad input."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from logloc.cli import main
from logloc.errors import ImageDecodeError, LogReadError, UsageError
from logloc.io.log import FrameFilter, PoseSpec, open_log
from logloc.types import Pose
from tests.logfactory import (
    FORMATS,
    FrameSpec,
    LogSpec,
    line_poses,
    simple_spec,
    smooth_image,
    write_log,
)

LOSSLESS = {"compressed_format": "png"}


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_every_format(tmp_path: Path, fmt: str) -> None:
    spec = simple_spec(6, **LOSSLESS)
    path = write_log(tmp_path, fmt, spec)
    with open_log(path) as lg:
        cams = lg.cameras()
        assert [(c.name, c.namespace, c.width, c.height) for c in cams] == [("cam0", "/cam0", 64, 48)]
        frames = list(lg.frames())
    assert [f.stamp_ns for f in frames] == [f.stamp_ns for f in spec.frames]
    for got, want in zip(frames, spec.frames, strict=True):
        assert got.image.dtype == np.uint8 and got.image.shape == (48, 64, 3)
        np.testing.assert_array_equal(got.image, want.image)
        assert got.world_from_camera is not None and want.world_from_camera is not None
        assert got.world_from_camera.allclose(want.world_from_camera, atol=1e-9)
        assert got.camera == "cam0" and got.frame_id == "cam0_optical"
    if fmt != "json-mcap":  # the JSON fixture carries no calibration
        ci = frames[0].camera_info
        assert ci is not None and (ci.width, ci.height) == (64, 48)
        assert ci.k_matrix[0, 0] == pytest.approx(64 * 0.8)


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1-bag", "foxglove-mcap", "rosbag2-db3"])
def test_tf_chain_gives_camera_pose(tmp_path: Path, fmt: str) -> None:
    base_from_camera = Pose(np.array([0.9, 0.1, 0.2, 0.3]), [0.1, 0.2, 0.3])
    spec = simple_spec(4, tf=True, pose_topic=False, base_from_camera=base_from_camera)
    with open_log(write_log(tmp_path, fmt, spec)) as lg:
        frames = list(lg.frames(poses=PoseSpec(world_frame="world")))
    for got, want in zip(frames, spec.frames, strict=True):
        assert got.world_from_camera is not None and want.world_from_camera is not None
        assert got.world_from_camera.allclose(want.world_from_camera, atol=1e-9)


def test_raw_encodings_through_the_reader(tmp_path: Path) -> None:
    for enc in ("rgb8", "bgr8", "rgba8", "bgra8"):
        spec = simple_spec(2, compressed=False, raw_encoding=enc)
        with open_log(write_log(tmp_path / enc, "ros2-mcap", spec)) as lg:
            frames = list(lg.frames())
        np.testing.assert_array_equal(frames[0].image, spec.frames[0].image)


def test_jpeg_frames_close_to_source(tmp_path: Path) -> None:
    spec = simple_spec(3)
    with open_log(write_log(tmp_path, "ros2-mcap", spec)) as lg:
        frames = list(lg.frames())
    diff = np.abs(frames[1].image.astype(int) - spec.frames[1].image.astype(int)).mean()
    assert diff < 4.0


def test_pose_interpolated_between_samples_and_gap_bound(tmp_path: Path) -> None:
    t0 = 1_700_000_000_000_000_000
    poses = line_poses(3, step_m=2.0)
    # images at 0, 0.5 s, 1 s, 5 s; poses only at 0 and 1 s (so 0.5 s interpolates, 5 s has none)
    frames = [
        FrameSpec(t0, smooth_image(0), poses[0]),
        FrameSpec(t0 + 500_000_000, smooth_image(1), None),
        FrameSpec(t0 + 1_000_000_000, smooth_image(2), poses[1]),
        FrameSpec(t0 + 5_000_000_000, smooth_image(3), None),
    ]
    with open_log(write_log(tmp_path, "ros2-mcap", LogSpec(frames=frames))) as lg:
        stream = lg.frames()
        got = list(stream)
        stats = stream.stats
    mid = got[1].world_from_camera
    assert mid is not None
    np.testing.assert_allclose(mid.t_xyz, [1.0, 0.0, 1.5], atol=1e-12)
    assert got[3].world_from_camera is None  # past the last sample: never extrapolated
    assert stats.without_pose == 1 and stats.cameras["cam0"].yielded == 4
    with open_log(write_log(tmp_path / "b", "ros2-mcap", LogSpec(frames=frames))) as lg:
        tight = list(lg.frames(None, FrameFilter(require_pose=True), poses=PoseSpec(max_gap_ns=100_000_000)))
    assert [f.stamp_ns for f in tight] == [t0, t0 + 1_000_000_000]  # 1 s gap > 0.1 s bound


@pytest.mark.parametrize("fmt", ["ros2-mcap", "rosbag2-db3"])  # a file, a folder
def test_pose_pass_is_reused_for_the_same_unchanged_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        fmt: str) -> None:
    from logloc.io import log as log_module
    from logloc.io import pose_pass

    built: list[str] = []
    real = pose_pass._PoseResolver

    class Counting(real):  # type: ignore[misc,valid-type]
        def __init__(self, *a: object) -> None:
            built.append("pass")
            super().__init__(*a)

    monkeypatch.setattr(pose_pass, "_PoseResolver", Counting)
    passes = log_module.PosePasses()  # a worker's, kept across its jobs (logloc.stages.RunContext)
    spec = simple_spec(6)
    path = write_log(tmp_path, fmt, spec)
    stamps = [f.stamp_ns for f in spec.frames]
    with open_log(path) as lg:
        a = [f.world_from_camera for f in lg.frames(None, FrameFilter(end_ns=stamps[3]), pose_passes=passes)]
    with open_log(path) as lg:  # the next segment of the same log: no second pose pass
        b = [f.world_from_camera for f in lg.frames(None, FrameFilter(start_ns=stamps[3]), pose_passes=passes)]
    assert len(built) == 1 and all(p is not None for p in a + b)
    with open_log(path) as lg:  # another PoseSpec is another pass
        list(lg.frames(poses=PoseSpec(max_gap_ns=7 * 10**8), pose_passes=passes))
    assert len(built) == 2
    # The same path rewritten with other poses: its new poses, never the cached ones.
    moved = replace(spec, frames=[replace(f, world_from_camera=Pose(f.world_from_camera.q_wxyz,
                                                                    f.world_from_camera.t_xyz + 100.0))
                                  for f in spec.frames])
    if path.is_dir():
        import shutil

        shutil.rmtree(path)
    assert write_log(tmp_path, fmt, moved) == path
    with open_log(path) as lg:
        c = [f.world_from_camera for f in lg.frames(poses=PoseSpec(max_gap_ns=7 * 10**8), pose_passes=passes)]
    assert len(built) == 3
    with open_log(path) as lg:  # without a PosePasses, every pass reads the poses afresh
        list(lg.frames(poses=PoseSpec(max_gap_ns=7 * 10**8)))
    assert len(built) == 4
    assert all(np.allclose(n.t_xyz, o.t_xyz + 100.0) for n, o in zip(c, a + b, strict=True))


def test_filters_and_subsampling(tmp_path: Path) -> None:
    spec = simple_spec(10)
    path = write_log(tmp_path, "ros2-mcap", spec)
    stamps = [f.stamp_ns for f in spec.frames]
    with open_log(path) as lg:
        stream = lg.frames(None, FrameFilter(every_n=3))
        assert [f.stamp_ns for f in stream] == stamps[::3]
        assert stream.stats.cameras["cam0"].subsampled_out == 6
        assert [f.stamp_ns for f in lg.frames(None, FrameFilter(stamps[2], stamps[5]))] == stamps[2:5]
        assert [f.stamp_ns for f in lg.frames(None, FrameFilter(min_interval_ns=250_000_000))] == stamps[::3]
        assert [f.stamp_ns for f in lg.frames(None, FrameFilter(min_distance_m=2.5))] == stamps[::3]  # 1 m apart
        with pytest.raises(UsageError, match="no camera 'cam9'; cameras: cam0"):
            list(lg.frames(cameras=["cam9"]))


def test_several_files_merge_by_time(tmp_path: Path) -> None:
    spec = simple_spec(8)
    a = write_log(tmp_path, "ros2-mcap", replace(spec, frames=spec.frames[0::2]), name="a")
    b = write_log(tmp_path, "ros1-bag", replace(spec, frames=spec.frames[1::2]), name="b")
    with open_log([a, b]) as lg:
        assert [f.stamp_ns for f in lg.frames()] == [f.stamp_ns for f in spec.frames]
        assert {t.topic: t.count for t in lg.topics()}["/cam0/image_raw/compressed"] == 8


def test_labels_paired_with_images(tmp_path: Path) -> None:
    spec = simple_spec(4)
    for i, fr in enumerate(spec.frames):
        fr.labels = np.full(fr.image.shape[:2], i + 3, np.uint8)
    with open_log(write_log(tmp_path, "ros2-mcap", spec)) as lg:
        cam = lg.cameras()[0]
        assert cam.labels_topic == "/cam0/semantic/image_raw"
        assert [c.name for c in lg.cameras()] == ["cam0"]  # labels are not a camera
        frames = list(lg.frames(with_labels=True))
    assert [int(f.labels[0, 0]) for f in frames if f.labels is not None] == [3, 4, 5, 6]


def test_time_window_keeps_labels_at_its_edges(tmp_path: Path) -> None:
    # the factory logs each label 1 ns after its image: a window ending right after an
    # image, or starting right after one, still pairs the images inside it with their labels
    spec = simple_spec(6)
    for i, fr in enumerate(spec.frames):
        fr.labels = np.full(fr.image.shape[:2], i + 3, np.uint8)
    stamps = [f.stamp_ns for f in spec.frames]
    with open_log(write_log(tmp_path, "ros2-mcap", spec)) as lg:
        head = list(lg.frames(None, FrameFilter(end_ns=stamps[2] + 1), with_labels=True))
        tail = list(lg.frames(None, FrameFilter(start_ns=stamps[2] + 1), with_labels=True))
    assert [f.stamp_ns for f in head] == stamps[:3] and [f.stamp_ns for f in tail] == stamps[3:]
    assert [None if f.labels is None else int(f.labels[0, 0]) for f in head + tail] == [3, 4, 5, 6, 7, 8]


def test_cameras_found_by_type_not_name(tmp_path: Path) -> None:
    spec = simple_spec(2, namespace="/robot/front_left")
    with open_log(write_log(tmp_path, "ros2-mcap", spec)) as lg:
        cams = lg.cameras()
    assert [(c.name, c.namespace, c.topic) for c in cams] == [
        ("front_left", "/robot/front_left", "/robot/front_left/image_raw/compressed")
    ]


# -- bad input -------------------------------------------------------------------------------


def _cli_error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    code = main(list(argv))
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_not_a_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "notes.mcap"
    p.write_text("hello, not a log")
    assert "notes.mcap: not a valid .mcap log" in _cli_error(capsys, "info", str(p))
    q = tmp_path / "notes.txt"
    q.write_text("hello")
    assert "not a log file" in _cli_error(capsys, "info", str(q))
    e = tmp_path / "empty.bag"
    e.write_bytes(b"")
    assert "empty.bag: file is empty" in _cli_error(capsys, "info", str(e))
    assert "no such file" in _cli_error(capsys, "info", str(tmp_path / "missing.mcap"))


def test_empty_log_and_no_images(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mcap.writer import Writer

    p = tmp_path / "empty.mcap"
    with p.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.finish()
    assert "empty.mcap: log is empty" in _cli_error(capsys, "info", str(p))
    spec = simple_spec(3)
    path = write_log(tmp_path, "ros2-mcap", spec)
    # the same log with its image topic filtered out: rewrite with only pose messages
    from mcap.reader import make_reader

    noimg = tmp_path / "poses_only.mcap"
    with path.open("rb") as src, noimg.open("wb") as dst:
        reader = make_reader(src)
        w = Writer(dst)
        w.start(profile="ros2", library="test")
        ids: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(topics=["/cam0/pose"]):
            if channel.id not in ids:
                assert schema is not None
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            w.add_message(ids[channel.id], message.log_time, message.data, message.publish_time)
        w.finish()
    assert "poses_only.mcap: no image topics" in _cli_error(capsys, "info", str(noimg))


def test_unknown_image_encoding(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = simple_spec(2, compressed=False, raw_encoding="rgb8")
    path = write_log(tmp_path, "ros2-mcap", spec)
    # Re-encode the messages with an encoding nobody knows.
    from mcap.reader import make_reader
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    bad = tmp_path / "bad_encoding.mcap"
    with path.open("rb") as src, bad.open("wb") as dst:
        w = Writer(dst)
        w.start(profile="ros2", library="test")
        ids: dict[int, int] = {}
        for schema, channel, message in make_reader(src).iter_messages():
            assert schema is not None
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            data = message.data
            if schema.name == "sensor_msgs/msg/Image":
                msg = ts.deserialize_cdr(data, "sensor_msgs/msg/Image")
                data = bytes(ts.serialize_cdr(replace(msg, encoding="yuv_weird42"), "sensor_msgs/msg/Image"))
            w.add_message(ids[channel.id], message.log_time, data, message.publish_time)
        w.finish()
    with open_log(bad) as lg:
        stream = lg.frames()
        assert list(stream) == []  # every image skipped, none lost silently
        assert stream.stats.damaged_by_camera() == {"cam0": {"unsupported": 2}}
        with pytest.raises(ImageDecodeError, match=r"image 0 .*yuv_weird42"):
            list(lg.frames(strict=True))


def _chunked_log(tmp_path: Path, n: int = 40) -> Path:
    from tests import logfactory

    spec = simple_spec(n)
    p = tmp_path / "chunked.mcap"
    logfactory._write_mcap_ros(p, spec, ros1=False, chunk_size=4096)
    return p


def test_crc_failure_skips_only_that_chunk(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           caplog: pytest.LogCaptureFixture) -> None:
    p = _chunked_log(tmp_path)
    data = bytearray(p.read_bytes())
    # flip bytes in the middle of the data section (inside a compressed chunk)
    mid = len(data) // 3
    data[mid : mid + 8] = bytes(b ^ 0xFF for b in data[mid : mid + 8])
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="logloc"), open_log(bad) as lg:
        frames = list(lg.frames())
        (backend,) = lg._backends
        damaged = backend.damaged_chunks  # type: ignore[attr-defined]
    assert len(damaged) == 1
    ((start, end, lost, _why),) = damaged.values()
    from tests.hostile.helpers import chunk_times

    ((offset, _),) = damaged.items()
    lost_images = chunk_times(p, offset, "/cam0/image_raw/compressed")
    want = [f.stamp_ns for f in simple_spec(40).frames if f.stamp_ns not in lost_images]
    assert [f.stamp_ns for f in frames] == want  # every other chunk read, in order
    assert len(want) < 40 and lost is not None and lost >= 40 - len(want)
    assert any(f"log time {start}..{end} ns" in r.getMessage() and "skipping" in r.getMessage()
               for r in caplog.records)
    out = tmp_path / "d.mcap"
    assert main(["-q", "describe", str(bad), "-o", str(out), "--method", "thumbnail"]) == 0
    assert out.exists()


def test_cut_off_recording_is_recovered(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    p = _chunked_log(tmp_path)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with caplog.at_level(logging.WARNING, logger="logloc"), open_log(cut) as lg:
        assert lg.truncated
        frames = list(lg.frames())
    assert 5 < len(frames) < 40
    assert any("cut off" in r.getMessage() and "recovered" in r.getMessage() for r in caplog.records)
    want = simple_spec(40).frames
    assert [f.stamp_ns for f in frames] == [f.stamp_ns for f in want[: len(frames)]]


def test_input_never_modified(tmp_path: Path) -> None:
    path = write_log(tmp_path, "ros2-mcap", simple_spec(3))
    before = path.read_bytes()
    with open_log(path) as lg:
        list(lg.frames())
        lg.metadata()
    assert path.read_bytes() == before


# -- info ------------------------------------------------------------------------------------


def test_info_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = simple_spec(4, tf=True)
    path = write_log(tmp_path, "ros2-mcap", spec)
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/cam0/image_raw/compressed"]["count"] == 4
    assert topics["/cam0/image_raw/compressed"]["type"] == "sensor_msgs/msg/CompressedImage"
    assert info["cameras"] == [
        {
            "name": "cam0", "namespace": "/cam0", "topic": "/cam0/image_raw/compressed",
            "type": "sensor_msgs/CompressedImage", "count": 4, "width": 64, "height": 48,
            "camera_info": True, "camera_info_topic": "/cam0/camera_info",
            "labels_topic": None, "depth_topic": None,
        }
    ]
    assert {s["topic"] for s in info["pose_sources"]} == {"/cam0/pose", "/tf", "/tf_static"}
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "cam0" in text and "pose sources" in text
    assert info["logloc_channels"] == []


def test_info_describes_logloc_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from logloc import pipeline

    path = write_log(tmp_path, "ros2-mcap", simple_spec(4))
    pipeline.build_map([path], tmp_path / "map.mcap", method="thumbnail")
    assert main(["info", "--json", str(tmp_path / "map.mcap")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["cameras"] == []
    assert {c["topic"]: c["count"] for c in info["logloc_channels"]} == {
        "/cam0/logloc/descriptor": 4, "/cam0/logloc/map_pose": 4, "/cam0/logloc/local_features": 4,
        "/cam0/logloc/map_points": 1}
    assert info["metadata"]["logloc.map"]["method"] == "thumbnail"
    assert main(["info", str(tmp_path / "map.mcap")]) == 0
    text = capsys.readouterr().out
    assert "logloc channels (an output of logloc)" in text and "cameras:" not in text


# -- real data -------------------------------------------------------------------------------


def _kapture_rows(path: Path) -> list[list[str]]:
    return [
        [c.strip() for c in line.split(",")]
        for line in path.read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]


def test_t265_bag_matches_kapture_export(shared_data: Path) -> None:
    root = shared_data / "t265"
    with open_log(root / "trimmed_locoffice.bag") as lg:
        cams = {c.name: c for c in lg.cameras()}
        assert set(cams) == {"fisheye1", "fisheye2"}
        assert (cams["fisheye1"].width, cams["fisheye1"].height) == (848, 800)
        frames = list(lg.frames())
    assert len(frames) == 6
    kap = root / "ros_kapture" / "sensors"
    records = {(r[1], int(r[0])): r[2] for r in _kapture_rows(kap / "records_camera.txt")}
    cam_of = {"fisheye1": "cam001", "fisheye2": "cam002"}
    for f in frames:
        jpg = cv2.imread(str(kap / "records_data" / records[(cam_of[f.camera], f.stamp_ns)]), cv2.IMREAD_GRAYSCALE)
        assert np.abs(f.image[..., 0].astype(int) - jpg.astype(int)).mean() < 3.0
        assert (f.image[..., 0] == f.image[..., 2]).all()  # mono replicated
    # kapture's trajectory holds the rig's camera_from_world with both the rig and the world
    # re-expressed in optical axes (x right, y down, z forward); our pose is the odometry's
    # world_from_body (ROS body axes: x forward, z up), joined at each image stamp.
    optical_from_body = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    traj = {int(r[0]): [float(x) for x in r[2:]] for r in _kapture_rows(kap / "trajectories.txt")}
    checked = 0
    for f in frames:
        if f.world_from_camera is None:  # first image precedes the first odometry sample
            continue
        row = traj[f.stamp_ns]
        kap_cam_from_world = Pose(np.array(row[:4]), np.array(row[4:]))
        body_from_world = f.world_from_camera.inverse()
        ours = Pose.from_rt(
            optical_from_body @ body_from_world.rotation @ optical_from_body.T,
            optical_from_body @ body_from_world.t_xyz,
        )
        assert np.allclose(ours.t_xyz, kap_cam_from_world.t_xyz, atol=5e-3)
        assert ours.allclose(kap_cam_from_world, atol=5e-3)
        checked += 1
    assert checked == 4


def test_corridor_images_read_back_identical(tmp_path: Path, shared_data: Path) -> None:
    files = sorted((shared_data / "corridor" / "ref").glob("*.jpg"))[:20]
    images = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in files]
    t0 = 1_600_000_000_000_000_000
    frames = [FrameSpec(t0 + i * 10**8, img, None) for i, img in enumerate(images)]
    for fmt in ("ros2-mcap", "ros1-bag"):
        spec = LogSpec(frames=frames, compressed=False, raw_encoding="rgb8", camera_info=False, pose_topic=False)
        with open_log(write_log(tmp_path / fmt, fmt, spec)) as lg:
            back = list(lg.frames(poses=PoseSpec(enabled=False)))
        assert len(back) == 20
        for got, want in zip(back, images, strict=True):
            np.testing.assert_array_equal(got.image, want)


def test_read_errors_are_logloc_errors() -> None:
    assert issubclass(ImageDecodeError, LogReadError)


def test_cut_off_ros1_bag_is_recovered(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    spec = simple_spec(30)
    path = write_log(tmp_path, "ros1-bag", spec)
    data = path.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # lost power: no index, last chunk cut
    with caplog.at_level(logging.WARNING, logger="logloc"), open_log(cut) as lg:
        assert lg.truncated
        frames = list(lg.frames())
    assert 5 < len(frames) < 30
    for got, want in zip(frames, spec.frames, strict=False):
        assert got.stamp_ns == want.stamp_ns
        assert got.world_from_camera is not None and want.world_from_camera is not None
        assert got.world_from_camera.allclose(want.world_from_camera)
    assert any("cut off" in r.getMessage() and "recovered" in r.getMessage() for r in caplog.records)


def test_bare_rosbag2_storage_files(tmp_path: Path) -> None:
    spec = simple_spec(4, **LOSSLESS)
    for fmt, suffix in (("rosbag2-db3", ".db3"), ("rosbag2-mcap", ".mcap")):
        folder = write_log(tmp_path / fmt, fmt, spec)
        (bare,) = sorted(folder.glob(f"*{suffix}"))
        with open_log(bare) as lg:
            frames = list(lg.frames())
        assert [f.stamp_ns for f in frames] == [f.stamp_ns for f in spec.frames]
        np.testing.assert_array_equal(frames[2].image, spec.frames[2].image)


def test_prefetch_keeps_order_forwards_errors_and_stops_early() -> None:
    import threading

    from logloc.io._prefetch import prefetch

    assert list(prefetch(iter(range(500)), depth=4)) == list(range(500))

    def boom():  # type: ignore[no-untyped-def]
        yield 1
        raise LogReadError("x.mcap: corrupt data")

    with pytest.raises(LogReadError, match="corrupt"):
        list(prefetch(boom()))
    closed = threading.Event()

    def endless():  # type: ignore[no-untyped-def]
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.set()

    it = prefetch(endless(), depth=2)
    assert next(it) == 0
    it.close()  # the consumer stops early: the worker closes the source
    assert closed.wait(5.0)
