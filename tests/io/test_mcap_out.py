"""Tests for McapOut and the logloc channel readers: round trips through mcap_ros2 and rosbags."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from logloc.errors import DescriptorError, LogReadError, UsageError
from logloc.io._msg import frame_id, header_stamp_ns, stamp_to_ns
from logloc.io.mcap_logloc import (
    descriptor_vector,
    read_attachment,
    read_logloc_channels,
    read_metadata,
)
from logloc.io.mcap_out import (
    GLOBAL_DESCRIPTOR,
    LOCALIZATION,
    MSGDEF_SEPARATOR,
    McapOut,
    full_msgdef,
    msg_file_text,
    ratio_confidence,
)
from logloc.io.topics import logloc_topic
from logloc.types import Pose

REPO = Path(__file__).resolve().parents[2]

STAMP0_NS = 1_700_000_000_123_456_789
RNG = np.random.default_rng(7)
VECTOR = RNG.standard_normal(1024).astype(np.float32)
VECTOR[0] = np.float32(1e-38)  # a subnormal-adjacent value must survive bit-exactly
WORLD_FROM_CAMERA = Pose.from_rt(
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], [1.5, -2.25, 0.125]
)
MATCHED_STAMPS_NS = [STAMP0_NS - 5_000_000_000, STAMP0_NS - 7_000_000_001, 42]
DISTANCES = np.array([0.5, 1.25, 3.0], dtype=np.float32)
MATCHED_POSITIONS = np.array([[1.0, 2.0, 3.0], [-4.5, 5.5, 0.0], [1e6, -1e-6, 7.0]])
SEMANTIC = RNG.integers(0, 19, size=(6, 8), dtype=np.uint8)
COLOUR = RNG.integers(0, 256, size=(6, 8, 3), dtype=np.uint8)
BLOB = bytes(range(256)) * 3


def _write_all(path: Path) -> None:
    with McapOut(path, metadata_name="logloc") as out:
        out.write_descriptor(
            "/cam0",
            log_time_ns=STAMP0_NS + 10,
            stamp_ns=STAMP0_NS,
            frame_id="cam0_optical",
            source_topic="/cam0/image_raw",
            method="densevlad@3fa2c1d09b",
            metric="l1",
            vector=VECTOR,
        )
        out.write_descriptor(
            "/robot/cam1",
            log_time_ns=STAMP0_NS + 20,
            stamp_ns=STAMP0_NS + 1,
            frame_id="cam1_optical",
            source_topic="/robot/cam1/image_raw/compressed",
            method="thumbnail@0",
            metric="l2",
            vector=-VECTOR[:16],
        )
        out.write_pose(
            logloc_topic("/cam0", "pose"),
            log_time_ns=STAMP0_NS + 10,
            stamp_ns=STAMP0_NS,
            frame_id="map",
            world_from_camera=WORLD_FROM_CAMERA,
        )
        out.write_pose(
            logloc_topic("/cam0", "map_pose"),
            log_time_ns=STAMP0_NS + 10,
            stamp_ns=STAMP0_NS,
            frame_id="map",
            world_from_camera=WORLD_FROM_CAMERA.inverse(),
        )
        out.write_localization(
            "/cam0",
            log_time_ns=STAMP0_NS + 10,
            stamp_ns=STAMP0_NS,
            frame_id="cam0_optical",
            source_topic="/cam0/image_raw",
            map_camera="cam0",
            matched_stamps_ns=MATCHED_STAMPS_NS,
            distances=DISTANCES,
            matched_positions=MATCHED_POSITIONS,
            confidence=ratio_confidence(DISTANCES),
            method="densevlad@3fa2c1d09b",
        )
        out.write_mono8(
            logloc_topic("/cam0", "semantic"),
            log_time_ns=STAMP0_NS + 10,
            stamp_ns=STAMP0_NS,
            frame_id="cam0_optical",
            image=SEMANTIC,
        )
        out.write_rgb8(
            "/cam0/logloc/semantic_colour",
            log_time_ns=STAMP0_NS + 10,
            stamp_ns=STAMP0_NS,
            frame_id="cam0_optical",
            image=COLOUR,
        )
        out.add_metadata("map", {"camera": "cam0", "frames": "1"})
        out.add_attachment("index.npy", BLOB, media_type="application/x-npy", log_time_ns=5)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("out") / "localized.mcap"
    _write_all(path)
    return path


def _check_descriptor(msg: Any, vector: np.ndarray, stamp_ns: int, frame: str) -> None:
    assert header_stamp_ns(msg) == stamp_ns
    assert frame_id(msg) == frame
    got = np.asarray(msg.data, dtype=np.float32)
    assert got.tobytes() == vector.tobytes()
    assert msg.dim == vector.size


def _check_all(by_topic: dict[str, list[Any]]) -> None:
    """Asserts every written value, whichever library decoded the messages."""
    assert set(by_topic) == {
        "/cam0/logloc/descriptor",
        "/robot/cam1/logloc/descriptor",
        "/cam0/logloc/pose",
        "/cam0/logloc/map_pose",
        "/cam0/logloc/localization",
        "/cam0/logloc/semantic",
        "/cam0/logloc/semantic_colour",
    }
    (d0,) = by_topic["/cam0/logloc/descriptor"]
    _check_descriptor(d0, VECTOR, STAMP0_NS, "cam0_optical")
    assert (d0.source_topic, d0.method, d0.metric) == (
        "/cam0/image_raw", "densevlad@3fa2c1d09b", "l1"
    )
    (d1,) = by_topic["/robot/cam1/logloc/descriptor"]
    _check_descriptor(d1, -VECTOR[:16], STAMP0_NS + 1, "cam1_optical")
    assert d1.metric == "l2"

    (pose,) = by_topic["/cam0/logloc/pose"]
    assert header_stamp_ns(pose) == STAMP0_NS
    assert frame_id(pose) == "map"
    p, q = pose.pose.position, pose.pose.orientation
    got = Pose(np.array([q.w, q.x, q.y, q.z]), np.array([p.x, p.y, p.z]))
    assert got.allclose(WORLD_FROM_CAMERA, atol=1e-12)
    (map_pose,) = by_topic["/cam0/logloc/map_pose"]
    p, q = map_pose.pose.position, map_pose.pose.orientation
    got = Pose(np.array([q.w, q.x, q.y, q.z]), np.array([p.x, p.y, p.z]))
    assert got.allclose(WORLD_FROM_CAMERA.inverse(), atol=1e-12)

    (loc,) = by_topic["/cam0/logloc/localization"]
    assert header_stamp_ns(loc) == STAMP0_NS
    assert frame_id(loc) == "cam0_optical"
    assert (loc.source_topic, loc.map_camera, loc.method) == (
        "/cam0/image_raw", "cam0", "densevlad@3fa2c1d09b"
    )
    assert [stamp_to_ns(s) for s in loc.matched_stamps] == MATCHED_STAMPS_NS
    assert np.asarray(loc.distances, dtype=np.float32).tobytes() == DISTANCES.tobytes()
    positions = np.array([[m.x, m.y, m.z] for m in loc.matched_positions])
    np.testing.assert_array_equal(positions, MATCHED_POSITIONS)
    assert loc.confidence == pytest.approx(1 - 0.5 / 1.25, abs=1e-6)

    (sem,) = by_topic["/cam0/logloc/semantic"]
    assert (sem.encoding, sem.height, sem.width, sem.step) == ("mono8", 6, 8, 8)
    assert bytes(sem.data) == SEMANTIC.tobytes()
    assert header_stamp_ns(sem) == STAMP0_NS
    (col,) = by_topic["/cam0/logloc/semantic_colour"]
    assert (col.encoding, col.height, col.width, col.step) == ("rgb8", 6, 8, 24)
    np.testing.assert_array_equal(
        np.frombuffer(bytes(col.data), np.uint8).reshape(6, 8, 3), COLOUR
    )


def test_mcap_ros2_decodes_every_channel(written: Path) -> None:
    by_topic: dict[str, list[Any]] = {}
    log_times: dict[str, list[int]] = {}
    with open(written, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append(decoded)
            log_times.setdefault(channel.topic, []).append(message.log_time)
            assert message.publish_time == message.log_time
    _check_all(by_topic)
    assert log_times["/robot/cam1/logloc/descriptor"] == [STAMP0_NS + 20]
    assert log_times["/cam0/logloc/localization"] == [STAMP0_NS + 10]


def test_rosbags_anyreader_decodes_every_channel_from_embedded_schemas(written: Path) -> None:
    by_topic: dict[str, list[Any]] = {}
    # No default_typestore: the definitions must come from the file itself.
    with AnyReader([written]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, rawdata in reader.messages(connections=reader.connections):
            by_topic.setdefault(connection.topic, []).append(
                reader.deserialize(rawdata, connection.msgtype)
            )
    assert types["/cam0/logloc/descriptor"] == GLOBAL_DESCRIPTOR
    assert types["/cam0/logloc/localization"] == LOCALIZATION
    assert types["/cam0/logloc/pose"] == "geometry_msgs/msg/PoseStamped"
    assert types["/cam0/logloc/semantic"] == "sensor_msgs/msg/Image"
    _check_all(by_topic)


def test_file_header_channels_and_schemas_follow_the_contract(written: Path) -> None:
    with open(written, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert summary is not None
    assert len(summary.channels) == 7
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    # One schema per type, shared by the channels of that type.
    assert sorted(s.name for s in summary.schemas.values()) == sorted(
        [GLOBAL_DESCRIPTOR, LOCALIZATION, "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/Image"]
    )
    assert {c.compression for c in summary.chunk_indexes} <= {"zstd", "lz4"}
    by_name = {s.name: s.data.decode() for s in summary.schemas.values()}
    for name in (GLOBAL_DESCRIPTOR, LOCALIZATION):
        text = by_name[name]
        own, *deps = text.split(MSGDEF_SEPARATOR)
        assert own.rstrip("\n") == msg_file_text(name).rstrip("\n")
        assert [d.splitlines()[0] for d in deps][:2] == [
            "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"
        ]
    assert "MSG: geometry_msgs/Point\n" in by_name[LOCALIZATION]
    assert "MSG: geometry_msgs/Point\n" not in by_name[GLOBAL_DESCRIPTOR]


def test_packaged_msg_files_match_the_top_level_schemas_folder() -> None:
    for name in ("GlobalDescriptor", "Localization"):
        top = (REPO / "schemas" / "logloc_msgs" / "msg" / f"{name}.msg").read_text()
        assert msg_file_text(f"logloc_msgs/msg/{name}") == top


def test_each_dependency_appears_once() -> None:
    text = full_msgdef("geometry_msgs/msg/PoseStamped")
    assert text.count("MSG: builtin_interfaces/Time\n") == 1
    assert text.count("MSG: geometry_msgs/Point\n") == 1
    assert text.count(MSGDEF_SEPARATOR) == 5


def test_metadata_and_attachments_round_trip(written: Path) -> None:
    assert read_metadata(written, "map") == {"camera": "cam0", "frames": "1"}
    provenance = read_metadata(written, "logloc")
    assert provenance is not None
    assert provenance["writer"] == "logloc"
    assert read_metadata(written, "absent") is None
    assert read_attachment(written, "index.npy") == BLOB
    assert read_attachment(written, "absent") is None
    with open(written, "rb") as f:
        (att,) = make_reader(f).iter_attachments()
    assert (att.media_type, att.log_time) == ("application/x-npy", 5)


def test_read_logloc_channels_yields_namespaces_in_log_time_order(written: Path) -> None:
    got = list(read_logloc_channels(written, "descriptor"))
    assert [(ns, t) for ns, t, _ in got] == [
        ("/cam0", STAMP0_NS + 10), ("/robot/cam1", STAMP0_NS + 20)
    ]
    assert descriptor_vector(got[0][2]).tobytes() == VECTOR.tobytes()
    # 'semantic' must not match 'semantic_colour', nor 'pose' match 'map_pose'.
    assert [ns for ns, _, _ in read_logloc_channels(written, "semantic")] == ["/cam0"]
    assert len(list(read_logloc_channels(written, "pose"))) == 1
    assert list(read_logloc_channels(written, "nothing")) == []


def test_top_level_namespace_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "top.mcap"
    with McapOut(path) as out:
        out.write_descriptor(
            "/", log_time_ns=1, stamp_ns=1, frame_id="", source_topic="/image",
            method="m@0", metric="l2", vector=np.ones(3, np.float32),
        )
    assert [ns for ns, _, _ in read_logloc_channels(path, "descriptor")] == ["/"]


def test_exception_inside_leaves_no_output_and_no_temp_file(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "out.mcap"

    def write_then_fail() -> None:
        with McapOut(path) as out:
            out.write_pose(
                "/cam0/logloc/pose", log_time_ns=1, stamp_ns=1, frame_id="map",
                world_from_camera=Pose.identity(),
            )
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        write_then_fail()
    assert not path.parent.exists()  # neither the file, a temporary, nor the folder made for it


def test_failed_run_leaves_existing_output_untouched(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    path.write_bytes(b"previous")
    with pytest.raises(KeyboardInterrupt), McapOut(path):
        raise KeyboardInterrupt
    assert path.read_bytes() == b"previous"
    assert list(tmp_path.iterdir()) == [path]


def test_file_appears_only_on_exit(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    with McapOut(path) as out:
        out.add_metadata("a", {"k": "v"})
        assert not path.exists()
    assert read_metadata(path, "a") == {"k": "v"}
    assert [p.name for p in tmp_path.iterdir()] == ["out.mcap"]


def test_bad_arguments_raise_named_errors(tmp_path: Path) -> None:
    with pytest.raises(DescriptorError, match="NaN"), McapOut(tmp_path / "a.mcap") as out:
        out.write_descriptor(
            "/cam0", log_time_ns=1, stamp_ns=1, frame_id="", source_topic="",
            method="m", metric="l2", vector=np.array([1.0, np.nan], np.float32),
        )
    with pytest.raises(UsageError, match="3 matched stamps"), McapOut(tmp_path / "b.mcap") as out:
        out.write_localization(
            "/cam0", log_time_ns=1, stamp_ns=1, frame_id="", source_topic="", map_camera="c",
            matched_stamps_ns=[1, 2, 3], distances=[1.0, 2.0], matched_positions=np.zeros((3, 3)),
            confidence=0.5, method="m",
        )
    with pytest.raises(UsageError, match="mono8"), McapOut(tmp_path / "c.mcap") as out:
        out.write_mono8("/s", log_time_ns=1, stamp_ns=1, frame_id="", image=COLOUR)
    with McapOut(tmp_path / "d.mcap") as out:
        out.write_mono8("/s", log_time_ns=1, stamp_ns=1, frame_id="", image=SEMANTIC)
        with pytest.raises(UsageError, match="already holds"):
            out.write_pose(
                "/s", log_time_ns=1, stamp_ns=1, frame_id="map", world_from_camera=Pose.identity()
            )
        out.write_mono8("/s", log_time_ns=2, stamp_ns=2, frame_id="", image=SEMANTIC)
    assert out.message_count == 2  # the refused write neither counted nor broke the file
    with pytest.raises(UsageError, match="not open"):
        McapOut(tmp_path / "e.mcap").add_metadata("a", {})
    assert [p.name for p in tmp_path.iterdir()] == ["d.mcap"]


def test_ratio_confidence() -> None:
    assert ratio_confidence([1.0, 4.0]) == pytest.approx(0.75)
    assert ratio_confidence([2.0, 2.0]) == 0.0
    assert ratio_confidence([1.0]) == 0.0
    assert ratio_confidence([0.0, 0.0]) == 0.0
    assert ratio_confidence([0.0, 3.0]) == 1.0


def test_readers_wrap_bad_files_in_log_read_error(tmp_path: Path, written: Path) -> None:
    missing = tmp_path / "missing.mcap"
    with pytest.raises(LogReadError, match=r"missing\.mcap"):
        read_metadata(missing, "x")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(LogReadError, match=r"junk\.mcap"):
        list(read_logloc_channels(junk, "descriptor"))
    with pytest.raises(LogReadError, match=r"junk\.mcap"):
        read_attachment(junk, "x")
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(written.read_bytes()[: written.stat().st_size // 2])
    with pytest.raises(LogReadError, match=r"truncated\.mcap"):
        list(read_logloc_channels(truncated, "descriptor"))
