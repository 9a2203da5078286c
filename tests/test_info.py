"""`logloc info --json`: topics[].type as each format spells it, cameras[].type canonical."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from logloc.cli import main
from tests.logfactory import simple_spec, write_log

# What each writer records as the type name of the image topic (its connection/schema).
SPELLED = {
    "ros1-bag": "sensor_msgs/CompressedImage",
    "ros1-mcap": "sensor_msgs/CompressedImage",
    "ros2-mcap": "sensor_msgs/msg/CompressedImage",
    "rosbag2-db3": "sensor_msgs/msg/CompressedImage",
    "foxglove-mcap": "foxglove.CompressedImage",
}


@pytest.mark.parametrize("fmt", sorted(SPELLED))
def test_topic_type_is_spelled_as_in_the_log(
    fmt: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_log(tmp_path, fmt, simple_spec(3))
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    types = {t["topic"]: t["type"] for t in info["topics"]}
    assert types["/cam0/image_raw/compressed"] == SPELLED[fmt]
    camera_type = info["cameras"][0]["type"]
    expected = "foxglove.CompressedImage" if fmt.startswith("foxglove") else "sensor_msgs/CompressedImage"
    assert camera_type == expected


def test_ros1_bag_type_matches_the_bag_connection_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The name in the bag's own connection header, read back without logloc or rosbags' normalising."""
    path = write_log(tmp_path, "ros1-bag", simple_spec(2))
    data = path.read_bytes()
    assert b"type=sensor_msgs/CompressedImage" in data  # the bag's connection header field
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    spelled = {t["type"] for t in info["topics"]}
    assert "geometry_msgs/PoseStamped" in spelled
    assert not any("/msg/" in t for t in spelled)
