"""Damaged maps: a metadata key of the wrong type or a damaged record fails in one line naming
the map and the key or record; one image with a pose that is not finite is skipped and counted."""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable
from pathlib import Path

import pytest

from logloc.io.posefile import read_poses
from logloc.mapdb import MAP_METADATA, METHOD_ATTACHMENT, load_map
from tests.hostile.helpers import assert_bad_input, digest, leftovers, run_cli
from tests.logfactory import TS2, simple_spec, write_log

N = 12
POSE_TOPIC = "/cam0/logloc/map_pose"
DESC_TOPIC = "/cam0/logloc/descriptor"
Edit = Callable[[str, int, bytes], bytes]


@pytest.fixture
def made(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> dict[str, Path]:
    m = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N), name="map_log")
    mp = tmp_path / "in" / "map.mcap"
    assert run_cli(capfd, "build-map", m, "-o", mp, "--method", "thumbnail").code == 0
    return {"log": m, "map": mp}


def rewrite_map(src: Path, dst: Path, meta: Callable[[dict[str, str]], dict[str, str]] | None = None,
                message: Edit | None = None, attachment: bytes | None = None) -> Path:
    """``src`` copied record by record with mcap's reader and writer, its map metadata,
    messages (by topic and index on the topic) or method attachment changed."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as f, dst.open("wb") as g:
        r = make_reader(f)
        summary = r.get_summary()
        assert summary is not None
        w = Writer(g)
        w.start(profile=r.get_header().profile, library="logloc-tests")
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids.get(c.schema_id, 0), dict(c.metadata))
                for cid, c in summary.channels.items()}
        seen: dict[str, int] = {}
        for _s, ch, m in r.iter_messages():
            i = seen[ch.topic] = seen.get(ch.topic, -1) + 1
            data = message(ch.topic, i, bytes(m.data)) if message is not None else bytes(m.data)
            w.add_message(cids[ch.id], log_time=m.log_time, data=data, publish_time=m.publish_time)
        for a in r.iter_attachments():
            data = attachment if attachment is not None and a.name == METHOD_ATTACHMENT else a.data
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, data)
        for md in r.iter_metadata():
            w.add_metadata(md.name, meta(dict(md.metadata)) if meta is not None and md.name == MAP_METADATA
                           else dict(md.metadata))
        w.finish()
    return dst


def _pose_edit(which: set[int], change: Callable[[object], None]) -> Edit:
    def edit(topic: str, i: int, data: bytes) -> bytes:
        if topic != POSE_TOPIC or i not in which:
            return data
        msg = TS2.deserialize_cdr(data, "geometry_msgs/msg/PoseStamped")
        change(msg.pose)
        return bytes(TS2.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))

    return edit


def _nan_x(p: object) -> None:
    p.position.x = math.nan  # type: ignore[attr-defined]


def _inf_z(p: object) -> None:
    p.position.z = -math.inf  # type: ignore[attr-defined]


def _zero_quat(p: object) -> None:
    o = p.orientation  # type: ignore[attr-defined]
    o.x = o.y = o.z = o.w = 0.0


def _nan_quat(p: object) -> None:
    p.orientation.w = math.nan  # type: ignore[attr-defined]


def _nan_descriptor(topic: str, i: int, data: bytes) -> bytes:
    if topic != DESC_TOPIC or i != 5:
        return data
    return data[:-4] + struct.pack("<f", math.nan)  # the vector is the message's last field


def _set(key: str, value: str) -> Callable[[dict[str, str]], dict[str, str]]:
    return lambda rec: {**rec, key: value}


def _localize(capfd: pytest.CaptureFixture[str], made: dict[str, Path], mp: Path, tmp: Path) -> object:
    return run_cli(capfd, "localize", made["log"], "--map", mp, "-o", tmp / "loc.mcap", "--poses", tmp / "p.txt")


BAD_KEYS = [
    ("cameras", "{not json"), ("cameras", '"cam0"'), ("cameras", "[1, 2, 3]"), ("cameras", '[{"name": "cam0"}]'),
    ("cameras", '[{"namespace": "/cam0", "name": 7}]'), ("cameras", '[{"namespace": "/cam0", "frames": "x"}]'),
    ("cameras", '[{"namespace": "/cam0", "intrinsics": "fx"}]'),
    ("cameras", '[{"namespace": "/cam0", "intrinsics": {"model": "pinhole", "width": 64, "height": 48, '
                '"fx": NaN, "fy": 1, "cx": 1, "cy": 1}}]'),
    ("cameras", '[{"namespace": "/cam0", "camera_info": {"width": -3, "height": 48, "k": [1], "d": []}}]'),
    ("traversals", "]["), ("traversals", '{"/cam0": [[1700000000000000000, "first"]]}'),
    ("traversals", '{"/cam0": "all"}'), ("traversals", "[0, 1]"), ("traversals", '{"/cam0": [[1.5, 0]]}'),
    ("sources", "nope"), ("sources", '"a.mcap"'), ("sources", "[3]"),
    ("index", "[1]"), ("index", '{"file": 5}'),
    ("dim", "many"), ("dim", "-4"), ("frames", "twelve"), ("without_pose", "1.5"),
    ("metric", "cosine"), ("method_id", ""), ("format_version", "9"), ("format_version", "two"),
]


@pytest.mark.parametrize(("key", "value"), BAD_KEYS)
def test_metadata_key_of_the_wrong_type(tmp_path: Path, made: dict[str, Path], capfd: pytest.CaptureFixture[str],
                                        key: str, value: str) -> None:
    bad = rewrite_map(made["map"], tmp_path / "bad.mcap", meta=_set(key, value))
    before = digest([bad])
    r = _localize(capfd, made, bad, tmp_path)
    assert_bad_input(r, str(bad), f"'{key}'")  # type: ignore[arg-type]
    assert digest([bad]) == before and leftovers(tmp_path, {"in", "bad.mcap"}) == []


def test_method_attachment_garbage(tmp_path: Path, made: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    bad = rewrite_map(made["map"], tmp_path / "bad.mcap", attachment=b"PK\x03\x04 not a zip at all")
    r = _localize(capfd, made, bad, tmp_path)
    assert_bad_input(r, str(bad), METHOD_ATTACHMENT)  # type: ignore[arg-type]


@pytest.mark.parametrize("topic", [POSE_TOPIC, DESC_TOPIC])
def test_damaged_record_costs_its_image(tmp_path: Path, made: dict[str, Path], capfd: pytest.CaptureFixture[str],
                                       topic: str) -> None:
    bad = rewrite_map(made["map"], tmp_path / "bad.mcap",
                      message=lambda t, i, d: d[:10] if t == topic and i == 3 else d)
    assert len(load_map(bad).cameras["cam0"]) == N - 1
    r = _localize(capfd, made, bad, tmp_path)
    assert r.code == 0, r.err  # type: ignore[attr-defined]
    assert f"1 damaged records skipped (the first: topic {topic}" in r.err  # type: ignore[attr-defined]


@pytest.mark.parametrize("topic", [POSE_TOPIC, DESC_TOPIC])
def test_every_record_damaged_is_one_line(tmp_path: Path, made: dict[str, Path], capfd: pytest.CaptureFixture[str],
                                          topic: str) -> None:
    bad = rewrite_map(made["map"], tmp_path / "bad.mcap", message=lambda t, i, d: d[:10] if t == topic else d)
    r = _localize(capfd, made, bad, tmp_path)
    assert r.code == 2, r.err  # type: ignore[attr-defined]
    last = r.err_lines[-1]  # type: ignore[attr-defined]
    assert last.startswith(f"logloc: error: {bad}: map holds no posed images") and f"{N} damaged records" in last
    assert topic in last


@pytest.mark.parametrize("edit", [_pose_edit({4}, _nan_x), _pose_edit({0}, _inf_z), _pose_edit({11}, _zero_quat),
                                  _pose_edit({7}, _nan_quat), _nan_descriptor],
                         ids=["nan-position", "inf-position", "zero-quaternion", "nan-quaternion", "nan-descriptor"])
def test_one_bad_image_among_many_is_skipped(tmp_path: Path, made: dict[str, Path],
                                             capfd: pytest.CaptureFixture[str], edit: Edit) -> None:
    bad = rewrite_map(made["map"], tmp_path / "bad.mcap", message=edit)
    mp = load_map(bad)
    assert len(mp.cameras["cam0"]) == N - 1
    r = _localize(capfd, made, bad, tmp_path)
    assert r.code == 0, r.err  # type: ignore[attr-defined]
    assert "1 of 12 map images skipped" in r.err  # type: ignore[attr-defined]
    entries = read_poses(tmp_path / "p.txt")
    assert len(entries) == N
    assert all(all(math.isfinite(v) for v in e.world_from_camera.t_xyz) for e in entries)


def test_every_pose_bad_is_one_line(tmp_path: Path, made: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    bad = rewrite_map(made["map"], tmp_path / "bad.mcap", message=_pose_edit(set(range(N)), _nan_x))
    r = _localize(capfd, made, bad, tmp_path)
    assert_bad_input(r, str(bad), "/cam0", "not finite")  # type: ignore[arg-type]


def test_intact_rewrite_still_loads(tmp_path: Path, made: dict[str, Path]) -> None:
    """The rewriting itself keeps a map whole (so the cases above test only their damage)."""
    same = rewrite_map(made["map"], tmp_path / "same.mcap")
    a, b = load_map(made["map"]), load_map(same)
    assert len(a.cameras["cam0"]) == len(b.cameras["cam0"]) == N
    assert json.dumps(a.meta, sort_keys=True) == json.dumps(b.meta, sort_keys=True)


def _short_descriptor(topic: str, i: int, data: bytes) -> bytes:
    """Descriptor 6 with its vector five values short (a record that still parses)."""
    from logloc.io.cdr import parse_global_descriptor

    if topic != DESC_TOPIC or i != 6:
        return data
    n = parse_global_descriptor(data).vector.shape[0]
    at = len(data) - 4 * n - 4
    assert struct.unpack_from("<I", data, at)[0] == n
    return data[:at] + struct.pack("<I", n - 5) + data[at + 4 : len(data) - 20]


def test_one_descriptor_of_another_length_is_skipped(tmp_path: Path, made: dict[str, Path],
                                                     capfd: pytest.CaptureFixture[str]) -> None:
    bad = rewrite_map(made["map"], tmp_path / "bad.mcap", message=_short_descriptor)
    assert len(load_map(bad).cameras["cam0"]) == N - 1
    r = _localize(capfd, made, bad, tmp_path)
    assert r.code == 0 and "1 damaged records skipped" in r.err, r.err  # type: ignore[attr-defined]
