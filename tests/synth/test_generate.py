"""generate(): logs in each format, read back with each format's own library."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.io._msg import as_bytes, frame_id, get, header_stamp_ns
from logloc.synth import (
    BASE_FROM_CAMERA,
    METADATA_NAME,
    SynthConfig,
    build_world,
    generate,
    region_at,
    render_traversal,
    traversals,
)
from logloc.synth.classes import SKY
from logloc.synth.writers import (
    CAMERA_INFO_TOPIC,
    DEPTH_TOPIC,
    IMAGE_TOPIC,
    INFO_TOPIC,
    POSE_TOPIC,
    SEMANTIC_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
)
from logloc.types import Pose

FRAMES = 6
CONFIG = SynthConfig(frames=FRAMES, width=160, height=120, query_conditions=("night",), seed=3)
TOPICS = {IMAGE_TOPIC, CAMERA_INFO_TOPIC, SEMANTIC_TOPIC, DEPTH_TOPIC, POSE_TOPIC, TF_TOPIC,
          TF_STATIC_TOPIC, INFO_TOPIC}


def _read_mcap(path: Path, factory: Any) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, str]]:
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, Any]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[factory])
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                decoded: Any = json.loads(message.data)
            else:
                decoder = factory.decoder_for(channel.message_encoding, schema)
                decoded = decoder(message.data)
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return out, meta[METADATA_NAME]


def _read_bag(path: Path) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, str]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    info = json.loads(get(out[INFO_TOPIC][0][1], "data"))
    return out, {k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in info.items()}


def _read(fmt: str, path: Path) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, str]]:
    if fmt == "ros2":
        from mcap_ros2.decoder import DecoderFactory

        return _read_mcap(path, DecoderFactory())
    if fmt == "foxglove":
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

        return _read_mcap(path, ProtobufDecoderFactory())
    return _read_bag(path)


def _info_of(fmt: str, msg: Any) -> dict[str, Any]:
    """/logloc/synth_info: a std_msgs/String of JSON in ROS logs, a JSON object in Foxglove's."""
    if fmt == "foxglove":
        assert isinstance(msg, dict) and "data" not in msg  # the object itself, not JSON-in-JSON
        return msg
    return dict(json.loads(get(msg, "data")))


def _pose_of(msg: Any) -> Pose:
    p = get(get(msg, "pose"), "position")
    o = get(get(msg, "pose"), "orientation")
    return Pose(np.array([o.w, o.x, o.y, o.z]), np.array([p.x, p.y, p.z]))


def _tf_of(msg: Any) -> tuple[str, str, Pose]:
    tf = get(msg, "transforms")[0]
    if get(tf, "transform") is not None:  # ROS
        parent, child = frame_id(tf), get(tf, "child_frame_id")
        t, r = tf.transform.translation, tf.transform.rotation
    else:  # Foxglove FrameTransform
        parent, child = tf.parent_frame_id, tf.child_frame_id
        t, r = tf.translation, tf.rotation
    return parent, child, Pose(np.array([r.w, r.x, r.y, r.z]), np.array([t.x, t.y, t.z]))


@pytest.fixture(scope="module", params=["ros2", "ros1", "foxglove"])
def written(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[str, list[Path]]:
    fmt = request.param
    out = tmp_path_factory.mktemp(f"synth_{fmt}")
    calls: list[tuple[int, int]] = []
    paths = generate(out, SynthConfig(**{**CONFIG.__dict__, "fmt": fmt}),
                     progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (2 * FRAMES, 2 * FRAMES) and len(calls) == 2 * FRAMES
    return fmt, paths


def test_files_are_named_by_role_and_condition(written: tuple[str, list[Path]]) -> None:
    fmt, paths = written
    suffix = ".bag" if fmt == "ros1" else ".mcap"
    assert [p.name for p in paths] == [f"map_overcast{suffix}", f"query_night{suffix}"]
    assert all(p.stat().st_size > 0 for p in paths)
    assert not [p for p in paths[0].parent.iterdir() if p.name.endswith(".part")]


def test_log_has_the_topics_counts_and_metadata(written: tuple[str, list[Path]]) -> None:
    fmt, paths = written
    for path, cond, trav in ((paths[0], "overcast", "reference"), (paths[1], "night", "0")):
        msgs, meta = _read(fmt, path)
        assert set(msgs) == TOPICS
        assert {t: len(v) for t, v in msgs.items() if t not in (TF_STATIC_TOPIC, INFO_TOPIC)} == dict.fromkeys(TOPICS - {TF_STATIC_TOPIC, INFO_TOPIC}, FRAMES)
        assert len(msgs[TF_STATIC_TOPIC]) == 1 and len(msgs[INFO_TOPIC]) == 1
        assert (meta["condition"], meta["traversal"], meta["seed"], meta["world_seed"]) == (
            cond, trav, "3", "3")
        info = _info_of(fmt, msgs[INFO_TOPIC][0][1])
        assert info["condition"] == cond and info["route"]["regions"][0]["name"] == "urban"
        # Regions come from the metadata alone, without rebuilding the world.
        first_pose = _pose_of(msgs[POSE_TOPIC][0][1])
        assert region_at(meta, first_pose.t_xyz) == "urban"
        assert region_at(info, _pose_of(msgs[POSE_TOPIC][-1][1]).t_xyz) == "park"


def test_stamps_are_shared_per_frame_increasing_and_distinct_per_traversal(
    written: tuple[str, list[Path]]
) -> None:
    fmt, paths = written
    stamp_sets = []
    for path in paths:
        msgs, _ = _read(fmt, path)
        image_stamps = [int(header_stamp_ns(m) or 0) for _, m in msgs[IMAGE_TOPIC]]
        assert [t for t, _ in msgs[IMAGE_TOPIC]] == image_stamps  # log time == stamp
        assert all(b > a for a, b in itertools.pairwise(image_stamps))
        for topic in (CAMERA_INFO_TOPIC, SEMANTIC_TOPIC, DEPTH_TOPIC, POSE_TOPIC):
            assert [header_stamp_ns(m) for _, m in msgs[topic]] == image_stamps
        assert {frame_id(m) for _, m in msgs[IMAGE_TOPIC]} == {"cam0_optical"}
        stamp_sets.append(set(image_stamps))
    assert not stamp_sets[0] & stamp_sets[1]


def test_images_labels_and_depth_match_the_renderer(written: tuple[str, list[Path]]) -> None:
    fmt, paths = written
    world = build_world(3)
    cfg = SynthConfig(**{**CONFIG.__dict__, "fmt": fmt})
    for (spec, _), path in zip(traversals(cfg, world), paths, strict=True):
        msgs, _ = _read(fmt, path)
        truth = list(render_traversal(world, spec, cfg))
        for i in (0, FRAMES - 1):
            jpeg = np.frombuffer(bytes(as_bytes(get(msgs[IMAGE_TOPIC][i][1], "data"))), np.uint8)
            bgr = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
            assert bgr is not None
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            # JPEG drops fine detail and sensor noise: compare at a slightly coarser scale.
            diff = np.abs(cv2.blur(rgb, (5, 5)).astype(np.int16)
                          - cv2.blur(truth[i].rgb, (5, 5)).astype(np.int16))
            assert diff.mean() < 3.0
            sem = msgs[SEMANTIC_TOPIC][i][1]
            assert get(sem, "encoding") == "mono8"
            labels = np.frombuffer(bytes(as_bytes(get(sem, "data"))), np.uint8).reshape(120, 160)
            assert np.array_equal(labels, truth[i].labels)
            dep = msgs[DEPTH_TOPIC][i][1]
            assert get(dep, "encoding") == "16UC1"
            depth_mm = np.frombuffer(bytes(as_bytes(get(dep, "data"))), "<u2").reshape(120, 160)
            valid = (truth[i].depth_m > 0) & (truth[i].depth_m < 65.5)
            assert np.all(depth_mm[~valid] == 0)  # sky, or beyond the 16-bit range
            err = np.abs(depth_mm[valid] / 1000.0 - truth[i].depth_m[valid])
            assert err.max() <= 0.0005 + 1e-6
            assert np.all(depth_mm[truth[i].labels == SKY] == 0)
            assert _pose_of(msgs[POSE_TOPIC][i][1]).allclose(truth[i].plan.world_from_camera,
                                                             atol=1e-9)
        info = msgs[CAMERA_INFO_TOPIC][0][1]
        k = get(info, "k", None)
        k = get(info, "K") if k is None else k
        assert np.allclose(np.asarray(k, float).reshape(3, 3)[[0, 1], [2, 2]], [79.5, 59.5])


def test_tf_chain_equals_the_pose_topic(written: tuple[str, list[Path]]) -> None:
    fmt, paths = written
    msgs, _ = _read(fmt, paths[1])
    parent, child, base_from_camera = _tf_of(msgs[TF_STATIC_TOPIC][0][1])
    assert (parent, child) == ("base_link", "cam0_optical")
    assert base_from_camera.allclose(BASE_FROM_CAMERA, atol=1e-12)
    assert msgs[TF_STATIC_TOPIC][0][0] < msgs[IMAGE_TOPIC][0][0]
    for (t_tf, tf), (t_pose, pose) in zip(msgs[TF_TOPIC], msgs[POSE_TOPIC], strict=True):
        parent, child, world_from_base = _tf_of(tf)
        assert (parent, child) == ("world", "base_link")
        assert t_tf == t_pose == header_stamp_ns(pose)
        assert (world_from_base @ base_from_camera).allclose(_pose_of(pose), atol=1e-9)


def test_same_config_gives_byte_identical_files(tmp_path: Path) -> None:
    cfg = SynthConfig(frames=2, width=64, height=48, query_conditions=("snow",), seed=9)
    for fmt in ("ros2", "ros1", "foxglove"):
        one = generate(tmp_path / f"a_{fmt}", SynthConfig(**{**cfg.__dict__, "fmt": fmt}))
        two = generate(tmp_path / f"b_{fmt}", SynthConfig(**{**cfg.__dict__, "fmt": fmt}))
        assert [p.read_bytes() for p in one] == [p.read_bytes() for p in two]
    other = generate(tmp_path / "c", SynthConfig(**{**cfg.__dict__, "seed": 10}))
    assert other[0].read_bytes() != (tmp_path / "a_ros2" / other[0].name).read_bytes()


def test_map_only_and_duplicate_conditions(tmp_path: Path) -> None:
    paths = generate(tmp_path, SynthConfig(frames=1, width=64, height=48, queries=False))
    assert [p.name for p in paths] == ["map_overcast.mcap"]
    cfg = SynthConfig(frames=1, width=64, height=48, query_conditions=("fog", "fog"))
    assert [name for _, name in traversals(cfg)] == [
        "map_overcast.mcap", "query_fog.mcap", "query_fog_1.mcap"]


@pytest.mark.parametrize(("kw", "why"), [
    ({"fmt": "ros3"}, "unknown synthetic log format 'ros3'"),
    ({"frames": 0}, "at least 1 frame"),
    ({"query_conditions": ("drizzle",)}, "unknown synthetic condition 'drizzle'"),
    ({"width": 4}, "at least 8x8"),
])
def test_bad_config_is_refused(tmp_path: Path, kw: dict[str, Any], why: str) -> None:
    with pytest.raises(UsageError, match=why):
        generate(tmp_path / "out", SynthConfig(**{"frames": 1, **kw}))
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_foxglove_synth_info_is_a_json_object_its_schema_describes(tmp_path: Path) -> None:
    """In the Foxglove format the info message is the metadata as one object (route nested)."""
    jsonschema = pytest.importorskip("jsonschema")
    from mcap.reader import make_reader

    paths = generate(tmp_path, SynthConfig(**{**CONFIG.__dict__, "fmt": "foxglove", "frames": 2}))
    with open(paths[1], "rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}[METADATA_NAME]
        (schema, channel, message), = list(reader.iter_messages(topics=[INFO_TOPIC]))
    assert (channel.message_encoding, schema.encoding) == ("json", "jsonschema")
    obj = json.loads(message.data)
    jsonschema.validate(obj, json.loads(schema.data))
    assert isinstance(obj["route"], dict) and obj["route"] == json.loads(meta["route"])
    assert {k: v for k, v in obj.items() if k != "route"} == {k: v for k, v in meta.items() if k != "route"}
    with pytest.raises(jsonschema.ValidationError):  # the schema is not a catch-all
        jsonschema.validate({**obj, "route": json.dumps(obj["route"])}, json.loads(schema.data))
