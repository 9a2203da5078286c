"""End to end: `logloc localize --sequence N`, --two-sided, --pose-from, --index on small logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.cli import main
from logloc.io import _msg
from logloc.io.mcap_logloc import read_logloc_channels
from logloc.io.posefile import read_poses
from logloc.pipeline import build_map
from tests.logfactory import FrameSpec, LogSpec, line_poses, smooth_image, write_log

N = 30
ALIASED = 20  # this query frame shows map image 5's place (a repeated-looking place)
T0 = 1_700_000_000_000_000_000


@pytest.fixture
def map_and_query(tmp_path: Path) -> tuple[Path, Path]:
    poses = line_poses(N, step_m=10.0)
    map_spec = LogSpec([FrameSpec(T0 + i * 100_000_000, smooth_image(i), poses[i]) for i in range(N)])
    images = [smooth_image(5 if i == ALIASED else i) for i in range(N)]
    query_spec = LogSpec([FrameSpec(T0 + 7 + i * 100_000_000, images[i], poses[i]) for i in range(N)])
    maplog = write_log(tmp_path, "ros2-mcap", map_spec, name="maplog")
    query = write_log(tmp_path, "ros2-mcap", query_spec, name="query")
    build_map([maplog], tmp_path / "map.mcap", method="thumbnail")
    return tmp_path / "map.mcap", query


def _localize(tmp_path: Path, mp: Path, q: Path, name: str, *extra: str) -> dict[int, np.ndarray]:
    out, poses = tmp_path / f"{name}.mcap", tmp_path / f"{name}.txt"
    code = main(["-q", "localize", str(q), "--map", str(mp), "-o", str(out), "--poses", str(poses), *extra])
    assert code == 0
    entries = read_poses(poses)
    assert len(entries) == N  # every query image has a line
    by_frame = {round((e.stamp_ns - T0) / 100_000_000): e.world_from_camera.t_xyz for e in entries}
    return dict(sorted(by_frame.items()))


def test_sequence_outvotes_an_aliased_frame(tmp_path: Path, map_and_query: tuple[Path, Path]) -> None:
    mp, q = map_and_query
    single = _localize(tmp_path, mp, q, "single")
    assert single[ALIASED][0] == pytest.approx(50.0)  # single frame: fooled by the look-alike
    seq = _localize(tmp_path, mp, q, "seq", "--sequence", "5", "--top-k", "4")
    # the look-alike is outvoted; a path that may change speed can end a cell off at a frame
    # that tells it nothing (the default search), a straight one cannot
    assert abs(seq[ALIASED][0] - ALIASED * 10.0) <= 10.0
    assert all(seq[i][0] == pytest.approx(i * 10.0) for i in range(N) if i != ALIASED)
    lines = _localize(tmp_path, mp, q, "lines", "--sequence", "5", "--sequence-search", "lines")
    assert all(lines[i][0] == pytest.approx(i * 10.0) for i in range(N))
    # the localization channel keeps --top-k matches, the first being the pose's
    msgs = [m for _, _, m in read_logloc_channels(tmp_path / "seq.mcap", "localization")]
    assert len(msgs) == N and all(len(_msg.get(m, "distances")) == 4 for m in msgs)


def test_two_sided_quantized_and_weighted_pose(tmp_path: Path, map_and_query: tuple[Path, Path]) -> None:
    mp, q = map_and_query
    two = _localize(tmp_path, mp, q, "two", "--sequence", "5", "--two-sided", "--index", "quantized")
    assert all(two[i][0] == pytest.approx(i * 10.0) for i in range(N))
    ewb = _localize(tmp_path, mp, q, "ewb", "--pose-from", "ewb", "--pose-k", "2", "--index", "quantized")
    msgs = {(_msg.header_stamp_ns(m) - T0) // 100_000_000: m for _, _, m in read_logloc_channels(tmp_path / "ewb.mcap", "localization")}
    for i, t in ewb.items():
        pts = _msg.get(msgs[i], "matched_positions")[:2]
        assert t[0] == pytest.approx(np.mean([_msg.get(p, "x") for p in pts]))


def test_bad_options_exit_2(tmp_path: Path, map_and_query: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    mp, q = map_and_query
    base = ["localize", str(q), "--map", str(mp), "-o", str(tmp_path / "o.mcap"), "--poses", str(tmp_path / "p.txt")]
    assert main([*base, "--sequence", "0"]) == 2
    assert "--sequence must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([*base, "--index", "annoy"])
    assert exc.value.code == 2
    assert not (tmp_path / "o.mcap").exists()


def test_map_records_each_images_traversal(tmp_path: Path) -> None:
    poses = line_poses(N, step_m=10.0)
    a = write_log(tmp_path, "ros2-mcap", LogSpec([FrameSpec(T0 + i * 100_000_000, smooth_image(i), poses[i])
                                                   for i in range(0, N, 2)]), name="a")
    b = write_log(tmp_path, "ros1-bag", LogSpec([FrameSpec(T0 + 50_000_000 + i * 100_000_000, smooth_image(i), poses[i])
                                                  for i in range(1, N, 2)]), name="b")
    build_map([a, b], tmp_path / "two.mcap", method="thumbnail")
    from logloc.mapdb import load_map

    cam = load_map(tmp_path / "two.mcap").camera("cam0")
    # images of the two logs interleave in time; each keeps its own log's id
    rows = np.round((cam.stamps_ns - T0) / 100_000_000 - 0.01).astype(int)
    np.testing.assert_array_equal(cam.traversals(), rows % 2)
    # the sequence over the two-traversal map still localizes the query
    q = write_log(tmp_path, "ros2-mcap", LogSpec([FrameSpec(T0 + 7 + i * 100_000_000, smooth_image(i), poses[i])
                                                  for i in range(N)]), name="q")
    got = _localize(tmp_path, tmp_path / "two.mcap", q, "two_trav", "--sequence", "5")
    assert np.mean([abs(got[i][0] - i * 10.0) <= 10.0 for i in range(N)]) >= 0.9
