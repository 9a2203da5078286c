"""Bad pose samples and garbled schemas: counted in one line, kept off stdout."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import pytest

from logloc.io.log import open_log
from tests.hostile.helpers import run_cli, write_ros2_mcap
from tests.logfactory import TS2, ros_messages, simple_spec

N = 40


def test_nan_quaternions_are_one_warning_per_topic(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    msgs = []
    for topic, typ, t, msg in ros_messages(simple_spec(N), ros1=False):
        if typ == "geometry_msgs/msg/PoseStamped":
            q = TS2.types["geometry_msgs/msg/Quaternion"](x=float("nan"), y=0.0, z=0.0, w=float("nan"))
            msg = dataclasses.replace(msg, pose=dataclasses.replace(msg.pose, orientation=q))
        msgs.append((topic, typ, t, msg))
    path = write_ros2_mcap(tmp_path / "nan.mcap", msgs)
    with caplog.at_level(logging.WARNING, logger="logloc"), open_log(path) as lg:
        stream = lg.frames()
        assert len(list(stream)) == N and stream.stats.without_pose == N
    dropped = [r.getMessage() for r in caplog.records if "pose samples dropped" in r.getMessage()]
    assert dropped == [f"{path}: topic /cam0/pose: {N} pose samples dropped (zero or non-finite values; "
                       f"world->: {N})"]


def test_garbled_schema_keeps_stdout_clean(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    from mcap.writer import Writer

    path = tmp_path / "garbled.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="logloc-tests")
        channels: dict[str, int] = {}
        for topic, typ, t, msg in ros_messages(simple_spec(6), ros1=False):
            if topic not in channels:
                schema = TS2.generate_msgdef(typ, ros_version=2)[0].encode()
                if typ == "geometry_msgs/msg/PoseStamped":
                    schema = b"std_msgs/Header header\ngeometry_msgs/Pose\n"  # a field without a name
                sid = w.register_schema(name=typ, encoding="ros2msg", data=schema)
                channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            w.add_message(channels[topic], log_time=t, data=bytes(TS2.serialize_cdr(msg, typ)), publish_time=t)
        w.finish()
    run = run_cli(capfd, "describe", path, "-o", tmp_path / "d.mcap", "--method", "thumbnail")
    assert run.code == 0, run.err
    assert run.out.startswith(str(tmp_path / "d.mcap")) and "Error with" not in run.out
    run = run_cli(capfd, "build-map", path, "-o", tmp_path / "m.mcap", "--method", "thumbnail")
    assert "Error with" not in run.out  # the library's print never reaches stdout
    raw = [ln for ln in run.err.splitlines() if ln.startswith("Error with")]
    assert raw == []  # nor stderr unattributed
    assert "topic /cam0/pose" in run.err
