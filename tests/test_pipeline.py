"""End to end: build-map, localize, evaluate, describe; output channels; bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from logloc.cli import main
from logloc.io.posefile import read_poses
from logloc.pipeline import build_map, describe, evaluate, localize
from tests.logfactory import FrameSpec, LogSpec, line_poses, simple_spec, smooth_image, write_log


@pytest.fixture
def map_and_query(tmp_path: Path) -> tuple[Path, Path]:
    spec = simple_spec(12)
    return write_log(tmp_path, "ros2-mcap", spec, name="maplog"), write_log(tmp_path, "ros1-bag", spec, name="query")


def test_identical_query_localizes_every_frame(tmp_path: Path, map_and_query: tuple[Path, Path]) -> None:
    mp, q = map_and_query
    build_map([mp], tmp_path / "map.mcap", method="thumbnail")
    summary = localize([q], tmp_path / "map.mcap", tmp_path / "loc.mcap", tmp_path / "poses.txt")
    assert summary.queries == {"cam0": 12}
    entries = read_poses(tmp_path / "poses.txt")
    assert len(entries) == 12  # every query image has a line
    table = evaluate(tmp_path / "poses.txt", [q], localized=[tmp_path / "loc.mcap"])
    row = table.filter(table["condition"] == "all").to_dicts()[0]
    assert row["0.25m_2deg"] == 1.0 and row["queries"] == 12 and row["recall@1"] == 1.0


def test_output_channels_decode_with_both_libraries(tmp_path: Path, map_and_query: tuple[Path, Path]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    mp, q = map_and_query
    build_map([mp], tmp_path / "map.mcap", method="thumbnail")
    localize([q], tmp_path / "map.mcap", tmp_path / "loc.mcap", tmp_path / "poses.txt", top_k=3)
    describe([q], tmp_path / "desc.mcap", method="thumbnail")
    src_stamps = sorted(f.stamp_ns for f in simple_spec(12).frames)
    expected = {
        "map.mcap": {"/cam0/logloc/descriptor", "/cam0/logloc/map_pose", "/cam0/logloc/local_features",
                     "/cam0/logloc/map_points"},
        "loc.mcap": {"/cam0/logloc/pose", "/cam0/logloc/localization", "/cam0/logloc/map_path",
                     "/cam0/logloc/map_points"},
        "desc.mcap": {"/cam0/logloc/descriptor"},
    }
    for name, topics in expected.items():
        path = tmp_path / name
        seen: dict[str, list[int]] = {}
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == "ros2"
            for schema, channel, message, msg in reader.iter_decoded_messages():
                assert schema is not None and schema.encoding == "ros2msg"
                assert channel.message_encoding == "cdr"
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                assert message.log_time == stamp  # the image's log time == its stamp here
                seen.setdefault(channel.topic, []).append(stamp)
        assert set(seen) == topics, name
        for topic, stamps in seen.items():
            if topic.endswith(("map_path", "map_points")):  # the map's trajectory and points, once
                assert stamps == [src_stamps[0]]
            else:
                assert sorted(stamps) == src_stamps
        with AnyReader([path]) as reader:
            for conn, _t, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.msgtype == "logloc_msgs/msg/Localization":
                    assert len(msg.matched_stamps) == 3 and len(msg.distances) == 3
                    assert 0.0 <= msg.confidence <= 1.0
                if conn.msgtype == "nav_msgs/msg/Path":
                    assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in msg.poses] == src_stamps
                    assert [p.pose.position.x for p in msg.poses] == [float(i) for i in range(12)]
                if conn.msgtype == "logloc_msgs/msg/GlobalDescriptor":
                    assert msg.dim == len(msg.data) and msg.method.startswith("thumbnail@")


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    return code, capsys.readouterr().err


def _one_line_exit2(code: int, err: str, *must: str) -> None:
    lines = [line for line in err.splitlines() if line.startswith("logloc: error")]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for m in must:
        assert m in lines[0], lines[0]


def test_bad_input_leaves_no_output(tmp_path: Path, map_and_query: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    mp, q = map_and_query
    assert main(["-q", "build-map", str(mp), "-o", str(tmp_path / "map.mcap"), "--method", "thumbnail"]) == 0
    out, poses = tmp_path / "o.mcap", tmp_path / "p.txt"
    # a map built with one method queried with another
    code, err = _cli(capsys, "localize", str(q), "--map", str(tmp_path / "map.mcap"), "-o", str(out), "--poses", str(poses), "--method", "densevlad")
    _one_line_exit2(code, err, "map.mcap", "thumbnail", "densevlad")
    # a query camera paired with a camera the map lacks (a one-camera map serves any other:
    # tests/test_cameramap.py)
    other = write_log(tmp_path / "o", "ros2-mcap", simple_spec(3, namespace="/cam7"), name="cam7")
    code, err = _cli(capsys, "localize", str(other), "--map", str(tmp_path / "map.mcap"), "-o", str(out), "--poses", str(poses),
                     "--camera-map", "cam7=cam9")
    _one_line_exit2(code, err, "cam7", "the map has no camera 'cam9'")
    # a map with no poses
    noposes = write_log(tmp_path / "np", "ros2-mcap", simple_spec(3, pose_topic=False), name="noposes")
    code, err = _cli(capsys, "build-map", str(noposes), "-o", str(tmp_path / "np.mcap"), "--method", "thumbnail")
    _one_line_exit2(code, err, "noposes.mcap", "no image has a pose")
    assert not (tmp_path / "np.mcap").exists()
    # an empty query (every frame outside the camera: a log whose images were filtered out)
    from mcap.writer import Writer

    empty = tmp_path / "empty.mcap"
    with empty.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.finish()
    code, err = _cli(capsys, "localize", str(empty), "--map", str(tmp_path / "map.mcap"), "-o", str(out), "--poses", str(poses))
    _one_line_exit2(code, err, "empty.mcap", "empty")
    # not a map
    code, err = _cli(capsys, "localize", str(q), "--map", str(mp), "-o", str(out), "--poses", str(poses))
    _one_line_exit2(code, err, "maplog.mcap", "not a logloc map")
    # an output onto an input is refused before anything is written
    before = mp.read_bytes()
    code, err = _cli(capsys, "build-map", str(mp), "-o", str(mp), "--method", "thumbnail")
    _one_line_exit2(code, err, "maplog.mcap", "input")
    assert mp.read_bytes() == before
    # unknown method lists the choices
    code, err = _cli(capsys, "build-map", str(mp), "-o", str(tmp_path / "x.mcap"), "--method", "nope")
    _one_line_exit2(code, err, "unknown descriptor method 'nope'", "thumbnail")
    assert not out.exists() and not poses.exists() and not (tmp_path / "x.mcap").exists()
    assert not list(tmp_path.rglob("*.part"))


def test_several_traversals_make_one_map(tmp_path: Path) -> None:
    a = simple_spec(6)
    poses = line_poses(12)
    t1 = 1_800_000_000_000_000_000
    b = LogSpec(frames=[FrameSpec(t1 + i * 10**8, smooth_image(100 + i), poses[6 + i]) for i in range(6)])
    pa = write_log(tmp_path, "ros2-mcap", a, name="a")
    pb = write_log(tmp_path, "foxglove-mcap", b, name="b")
    s = build_map([pa, pb], tmp_path / "map.mcap", method="thumbnail")
    assert s.frames == {"cam0": 12}
    from logloc.mapdb import load_map

    m = load_map(tmp_path / "map.mcap")
    assert len(m.cameras["cam0"]) == 12
    assert [src["path"] for src in m.meta["sources"]] == [str(pa.resolve()), str(pb.resolve())]
    assert all(len(src["sha256"]) == 64 for src in m.meta["sources"])
    np.testing.assert_allclose(m.cameras["cam0"].positions[:, 0], np.arange(12.0))


def _corridor_log(tmp_path: Path, shared: Path, part: str) -> Path:
    files = sorted((shared / "corridor" / part).glob("*.jpg"))
    poses = line_poses(len(files), step_m=10.0)  # 10 m per frame: +-2 frames is +-20 m
    t0 = (1_600_000_000 if part == "ref" else 1_650_000_000) * 10**9
    frames = [
        FrameSpec(t0 + i * 10**8, cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB), poses[i])
        for i, p in enumerate(files)
    ]
    return write_log(tmp_path, "ros2-mcap", LogSpec(frames=frames, compressed_format="png"), name=part)


def test_corridor_recall_default_method(tmp_path: Path, shared_data: Path) -> None:
    ref = _corridor_log(tmp_path, shared_data, "ref")
    query = _corridor_log(tmp_path, shared_data, "query")
    build_map([ref], tmp_path / "map.mcap")  # the default method
    localize([query], tmp_path / "map.mcap", tmp_path / "loc.mcap", tmp_path / "poses.txt")
    entries = sorted(read_poses(tmp_path / "poses.txt"), key=lambda e: e.stamp_ns)
    assert len(entries) == 111
    matched = np.array([round(e.world_from_camera.t_xyz[0] / 10.0) for e in entries])
    recall = float(np.mean(np.abs(matched - np.arange(111)) <= 2))
    assert recall >= 0.27, recall


def test_densevlad_beats_thumbnail_across_conditions(tmp_path: Path) -> None:
    from logloc.synth import SynthConfig, generate

    paths = generate(
        tmp_path / "logs",
        SynthConfig(frames=40, width=160, height=120, route_length_m=120, query_conditions=("sunny", "no_foliage")),
    )
    share: dict[str, float] = {}
    for m in ("thumbnail", "densevlad"):
        build_map([paths[0]], tmp_path / f"map_{m}.mcap", method=m)
        localize(paths[1:], tmp_path / f"map_{m}.mcap", tmp_path / f"loc_{m}.mcap", tmp_path / f"poses_{m}.txt")
        table = evaluate(tmp_path / f"poses_{m}.txt", paths[1:])
        assert set(table["condition"]) == {"sunny", "no_foliage", "all"}  # conditions from the logs
        share[m] = float(table.filter(table["condition"] == "all")["5m_10deg"][0])
    assert share["densevlad"] > share["thumbnail"], share


def test_tum_pose_file_evaluates_like_vl(tmp_path: Path, map_and_query: tuple[Path, Path]) -> None:
    mp, q = map_and_query
    build_map([mp], tmp_path / "map.mcap", method="thumbnail")
    shares = []
    for fmt in ("vl", "tum"):
        localize([q], tmp_path / "map.mcap", tmp_path / f"loc_{fmt}.mcap", tmp_path / f"poses_{fmt}.txt", pose_format=fmt)
        table = evaluate(tmp_path / f"poses_{fmt}.txt", [q])
        row = table.filter(table["condition"] == "all").to_dicts()[0]
        shares.append((row["localized"], row["0.25m_2deg"]))
    assert shares == [(12, 1.0), (12, 1.0)]


def test_map_world_frame_is_the_pose_sources_and_evaluate_warns_on_another(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import dataclasses
    import json as json_

    from mcap.reader import make_reader

    from logloc.mapdb import load_map

    maplog = write_log(tmp_path / "m", "ros2-mcap", dataclasses.replace(simple_spec(8), world_frame="map"))
    query = write_log(tmp_path / "q", "ros1-bag", dataclasses.replace(simple_spec(8), world_frame="odom"))
    mp = tmp_path / "map.mcap"
    build_map([maplog], mp, method="thumbnail")
    assert load_map(mp).cameras["cam0"].world_frame == "map"  # map_pose frame_id
    with mp.open("rb") as f:
        meta = next(m for m in make_reader(f).iter_metadata() if m.name == "logloc.map")
    assert [c["world_frame"] for c in json_.loads(meta.metadata["cameras"])] == ["map"]
    loc, poses = tmp_path / "loc.mcap", tmp_path / "poses.txt"
    localize([query], mp, loc, poses)
    with caplog.at_level("WARNING", logger="logloc"):
        evaluate(poses, [query], localized=[loc])
    assert "ground-truth poses are in frame odom, the localized poses in the map's frame map" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="logloc"):
        evaluate(poses, [maplog], localized=[loc])
    assert "two frames" not in caplog.text
