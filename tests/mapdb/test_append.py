"""Growing a map without reading its old messages: traversal runs merged from the map's own
record, its chunks copied as they are, and `build-map --append` (an alias of `map add`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.mapdb import load_map
from logloc.mapdb.append import merge_runs
from logloc.mapdb.mapdb import traversal_runs, traversals_from_runs
from tests.logfactory import FrameSpec, LogSpec, line_poses, smooth_image, write_log


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_merged_runs_read_back_as_runs_of_all_stamps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    old = np.sort(rng.choice(10_000, 300, replace=False)).astype(np.int64) * 10
    old_tr = np.repeat([0, 1, 0, 2], 75)  # traversals interleaved along the stamps
    new = np.sort(rng.choice(10_000, 40, replace=False)).astype(np.int64) * 10 + 5  # between old stamps
    new_tr = np.where(np.arange(40) < 25, 3, 4)
    merged = merge_runs(traversal_runs(old, old_tr), new, new_tr)
    every = np.concatenate([old, new])
    truth = np.concatenate([old_tr, new_tr])
    np.testing.assert_array_equal(traversals_from_runs(merged, every), truth)
    assert merge_runs(None, new, new_tr) == traversal_runs(new, new_tr)


def _log(tmp: Path, name: str, t0_s: int, first: int, n: int) -> Path:
    poses = line_poses(first + n)
    frames = [FrameSpec(t0_s * 10**9 + i * 10**8, smooth_image(1000 * first + i), poses[first + i]) for i in range(n)]
    return write_log(tmp, "ros2-mcap", LogSpec(frames=frames), name=name)


def test_build_map_append_is_map_add(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from logloc.cli import main

    a = _log(tmp_path, "a", 1_700_000_000, 0, 10)
    b = _log(tmp_path, "b", 1_650_000_000, 10, 6)  # earlier than the map's images
    mp = tmp_path / "map.mcap"
    assert main(["-q", "build-map", str(a), "-o", str(mp), "--method", "thumbnail", "--local-features", "none"]) == 0
    before = mp.read_bytes()
    assert main(["-q", "build-map", str(b), "--append", str(mp), "-o", str(tmp_path / "alias.mcap")]) == 0
    assert main(["-q", "map", "add", str(mp), str(b), "-o", str(tmp_path / "add.mcap")]) == 0
    assert mp.read_bytes() == before
    alias, add = load_map(tmp_path / "alias.mcap"), load_map(tmp_path / "add.mcap")
    both = tmp_path / "both.mcap"
    assert main(["-q", "build-map", str(a), str(b), "-o", str(both), "--method", "thumbnail",
                 "--local-features", "none"]) == 0
    ref = load_map(both)
    for m in (alias, add):
        cam, rc = m.cameras["cam0"], ref.cameras["cam0"]
        np.testing.assert_array_equal(cam.stamps_ns, rc.stamps_ns)
        np.testing.assert_array_equal(cam.descriptors, rc.descriptors)
        np.testing.assert_array_equal(cam.traversals(), [1] * 6 + [0] * 10)  # b (added second) comes first in time
    assert main(["-q", "build-map", str(b), "--append", str(mp)]) == 0  # in place
    assert len(load_map(mp).cameras["cam0"]) == 16
    capsys.readouterr()
    assert main(["build-map", str(b), "--append", str(mp)]) == 2  # already in it: one line, exit 2
    assert "already in the map" in capsys.readouterr().err
    assert main(["build-map", str(b)]) == 2  # neither -o nor --append
    assert "-o/--output is required" in capsys.readouterr().err


@pytest.mark.skipif(not __import__("logloc.localize.search", fromlist=["x"]).faiss_available(), reason="no faiss-cpu")
def test_index_grown_by_images_between_the_maps(tmp_path: Path) -> None:
    """New images whose stamps fall between the map's: the old rows are copied in runs from
    the old index file, the codes renumbered, and the grown index reads as the map does."""
    from logloc.localize.search import NNIndex
    from logloc.pipeline import build_map

    a = _log(tmp_path, "a", 1_700_000_000, 0, 30)
    poses = line_poses(40)
    frames = [FrameSpec(1_700_000_000 * 10**9 + i * 3 * 10**8 + 5 * 10**7, smooth_image(5000 + i), poses[30 + i % 10])
              for i in range(12)]  # between a's images (a: one every 0.1 s)
    b = write_log(tmp_path, "ros2-mcap", LogSpec(frames=frames), name="b")
    mp = tmp_path / "map.mcap"
    build_map([a], mp, method="thumbnail", index_kind="ivfpq", local_features="none")
    build_map([b], mp, append_to=mp, local_features="none")
    grown, plain = load_map(mp), load_map(mp, use_index=False)
    cam, ref = grown.cameras["cam0"], plain.cameras["cam0"]
    assert cam.index is not None and len(cam.index) == 42
    np.testing.assert_array_equal(cam.stamps_ns, ref.stamps_ns)
    np.testing.assert_array_equal(np.asarray(cam.descriptors), ref.descriptors)
    np.testing.assert_array_equal(cam.traversals(), ref.traversals())
    assert sorted(np.bincount(cam.traversals())) == [12, 30]
    q = ref.descriptors + 0.001
    got = NNIndex(cam.descriptors, grown.metric, backend="stored", stored=cam.index).search(q, 1)[1][:, 0]
    np.testing.assert_array_equal(got, np.arange(42))
