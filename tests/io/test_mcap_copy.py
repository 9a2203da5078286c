"""Copying an MCAP file's chunks as they are (logloc.io.mcap_copy): the copy reads back as a
message-by-message copy would."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from logloc.io.mcap_copy import copy_chunks
from logloc.io.mcap_out import McapOut
from logloc.types import Pose


def _write(path: Path, n: int, t0: int, value: float = 0.0) -> None:
    with McapOut(path) as mo:
        for i in range(n):
            t = t0 + i * 1000
            mo.write_descriptor("/cam0", log_time_ns=t, stamp_ns=t, frame_id="cam0", source_topic="/cam0/image_raw",
                                method="m", metric="l2", vector=np.full(256, value + i, np.float32))
            mo.write_pose("/cam0/logloc/map_pose", log_time_ns=t, stamp_ns=t, frame_id="world",
                          world_from_camera=Pose.from_rt(np.eye(3), [float(i), 0.0, 0.0]))


def _read(path: Path) -> tuple[list[tuple[str, int, bytes]], object]:
    with path.open("rb") as f:
        reader = make_reader(f)
        msgs = [(c.topic, m.log_time, bytes(m.data)) for _, c, m in reader.iter_messages()]
        return msgs, reader.get_summary()


def test_raw_copy_reads_back_as_the_source_plus_new_messages(tmp_path: Path) -> None:
    _write(tmp_path / "a.mcap", 2500, 10**9)  # several chunks
    _write(tmp_path / "new.mcap", 7, 5 * 10**8, value=-100.0)  # earlier: the copy is not in time order
    new, _ = _read(tmp_path / "new.mcap")
    with McapOut(tmp_path / "grown.mcap") as mo:
        copied = copy_chunks(mo, tmp_path / "a.mcap", lambda t: False)
        assert copied is not None and copied.chunks >= 2 and copied.messages == 5000 and not copied.rewritten
        for topic, t, data in new:
            mo.write_raw(topic, "logloc_msgs/msg/GlobalDescriptor" if topic.endswith("descriptor")
                         else "geometry_msgs/msg/PoseStamped", data, t)
    old, _ = _read(tmp_path / "a.mcap")
    got, summary = _read(tmp_path / "grown.mcap")
    assert got == sorted(old + new, key=lambda m: m[1])  # log-time order over the copied chunks
    stats = summary.statistics  # type: ignore[attr-defined]
    assert stats.message_count == 5014 and stats.message_start_time == 5 * 10**8
    assert sum(stats.channel_message_counts.values()) == 5014


def test_chunks_of_a_skipped_topic_come_back_decoded(tmp_path: Path) -> None:
    _write(tmp_path / "a.mcap", 40, 10**9)  # one chunk
    with McapOut(tmp_path / "b.mcap") as mo:
        copied = copy_chunks(mo, tmp_path / "a.mcap", lambda t: t.endswith("map_pose"))
        assert copied is not None and copied.chunks == 0
        assert [m[1] for m in copied.rewritten] == ["/cam0/logloc/descriptor"] * 40  # map poses left out
        for t, topic, datatype, data in copied.rewritten:
            mo.write_raw(topic, datatype, data, t)
    got, _ = _read(tmp_path / "b.mcap")
    old, _ = _read(tmp_path / "a.mcap")
    assert got == [m for m in old if m[0].endswith("descriptor")]


def test_no_raw_copy_into_a_file_already_written_to(tmp_path: Path) -> None:
    _write(tmp_path / "a.mcap", 5, 10**9)
    with McapOut(tmp_path / "b.mcap") as mo:
        mo.write_pose("/x/logloc/map_pose", log_time_ns=1, stamp_ns=1, frame_id="w",
                      world_from_camera=Pose.from_rt(np.eye(3), [0.0, 0.0, 0.0]))
        assert copy_chunks(mo, tmp_path / "a.mcap", lambda t: False) is None
