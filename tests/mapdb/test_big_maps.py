"""Stored search index (built with the map, memory-mapped at load) and maps that grow."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.errors import MapError
from logloc.localize.search import NNIndex, faiss_available
from logloc.mapdb import load_map
from logloc.mapdb.index import stale_index_files
from logloc.pipeline import build_map
from tests.logfactory import FrameSpec, LogSpec, line_poses, smooth_image, write_log

pytestmark = pytest.mark.skipif(not faiss_available(), reason="faiss-cpu not installed")


def _log(tmp: Path, name: str, t0_s: int, first: int, n: int) -> Path:
    poses = line_poses(first + n)
    frames = [FrameSpec(t0_s * 10**9 + i * 10**8, smooth_image(1000 * first + i), poses[first + i]) for i in range(n)]
    return write_log(tmp, "ros2-mcap", LogSpec(frames=frames), name=name)


def test_stored_index_round_trip_and_memory_mapped(tmp_path: Path) -> None:
    a = _log(tmp_path, "a", 1_700_000_000, 0, 30)
    build_map([a], tmp_path / "map.mcap", method="thumbnail", index_kind="ivfpq", local_features="none")
    indexed = load_map(tmp_path / "map.mcap")
    plain = load_map(tmp_path / "map.mcap", use_index=False)
    cam, ref = indexed.cameras["cam0"], plain.cameras["cam0"]
    assert cam.index is not None and ref.index is None
    assert isinstance(cam.descriptors, np.memmap)  # not parsed into memory
    np.testing.assert_array_equal(np.asarray(cam.descriptors), ref.descriptors)
    np.testing.assert_array_equal(cam.stamps_ns, ref.stamps_ns)
    assert indexed.meta["index"]["kind"] == "ivfpq"
    q = ref.descriptors[::3] + 0.01
    exact = NNIndex(ref.descriptors, plain.metric).search(q, 3)
    stored = NNIndex(cam.descriptors, indexed.metric, backend="auto", stored=cam.index)
    assert stored.backend == "stored"
    d, idx = stored.search(q, 3)
    np.testing.assert_array_equal(idx, exact[1])  # a 30-row map: the short list holds all
    np.testing.assert_allclose(d, exact[0], rtol=1e-4)
    _, top, rows = stored.search_rows(q, 1)
    assert rows.shape == (q.shape[0], 30)
    np.testing.assert_allclose(rows[np.arange(q.shape[0]), top[:, 0]], d[:, 0], rtol=1e-4)


def test_map_without_its_index_file_still_loads(tmp_path: Path) -> None:
    a = _log(tmp_path, "a", 1_700_000_000, 0, 12)
    build_map([a], tmp_path / "map.mcap", method="thumbnail", index_kind="ivfpq", local_features="none")
    (idx,) = stale_index_files(tmp_path / "map.mcap", None)
    idx.write_bytes(b"garbage")
    m = load_map(tmp_path / "map.mcap")  # a warning, and the descriptors from the map
    assert m.cameras["cam0"].index is None and len(m.cameras["cam0"]) == 12
    idx.unlink()
    assert load_map(tmp_path / "map.mcap").cameras["cam0"].index is None


@pytest.mark.parametrize("local_features", ["none", "sift"])
def test_append_equals_building_both_with_the_first_fit(tmp_path: Path, local_features: str) -> None:
    a = _log(tmp_path, "a", 1_700_000_000, 0, 16)
    b = _log(tmp_path, "b", 1_800_000_000, 16, 10)
    grown = tmp_path / "grown.mcap"
    build_map([a], grown, method="densevlad", index_kind="ivfpq", local_features=local_features,
              method_options={"k": 8})
    first = load_map(grown)
    base_index = first.cameras["cam0"].index
    assert base_index is not None
    build_map([b], grown, append_to=grown, local_features=local_features)
    m = load_map(grown)
    both = tmp_path / "both.mcap"
    build_map([a, b], both, method=first.method, local_features=local_features, index_kind="none")
    ref = load_map(both)
    cam, rc = m.cameras["cam0"], ref.cameras["cam0"]
    assert m.method_id == first.method_id  # the vocabulary of the first logs, kept
    assert len(cam) == 26 and cam.index is not None and len(cam.index) == 26
    np.testing.assert_array_equal(cam.stamps_ns, rc.stamps_ns)
    np.testing.assert_allclose(np.asarray(cam.descriptors), rc.descriptors, rtol=1e-6)
    np.testing.assert_array_equal(cam.traversals(), rc.traversals())
    assert [s["path"] for s in m.meta["sources"]] == [s["path"] for s in ref.meta["sources"]]
    np.testing.assert_allclose(cam.positions, rc.positions)
    q = rc.descriptors + 0.001
    top_grown = NNIndex(cam.descriptors, m.metric, backend="stored", stored=cam.index).search(q, 1)[1]
    np.testing.assert_array_equal(top_grown, NNIndex(rc.descriptors, ref.metric).search(q, 1)[1])
    assert len(stale_index_files(grown, m.meta["index"]["file"])) == 0  # the old build's file is gone
    if local_features == "sift":
        assert cam.local is not None and rc.local is not None
        assert cam.local.points.shape[0] >= first.cameras["cam0"].local.points.shape[0]  # type: ignore[union-attr]
        for ids in cam.local.point_ids:
            assert ids.max(initial=-1) < cam.local.points.shape[0]


def test_append_refuses_a_log_already_in_the_map(tmp_path: Path) -> None:
    a = _log(tmp_path, "a", 1_700_000_000, 0, 8)
    build_map([a], tmp_path / "map.mcap", method="thumbnail", local_features="none")
    with pytest.raises(MapError, match="already in the map"):
        build_map([a], tmp_path / "map2.mcap", append_to=tmp_path / "map.mcap", local_features="none")
    assert not (tmp_path / "map2.mcap").exists()


def test_cli_map_add_and_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from logloc.cli import main

    a = _log(tmp_path, "a", 1_700_000_000, 0, 10)
    b = _log(tmp_path, "b", 1_800_000_000, 10, 6)
    mp = tmp_path / "map.mcap"
    assert main(["-q", "build-map", str(a), "-o", str(mp), "--method", "thumbnail", "--local-features", "none"]) == 0
    before = mp.read_bytes()
    assert main(["-q", "map", "add", str(mp), str(b), "-o", str(tmp_path / "grown.mcap"), "--index-kind", "ivfpq"]) == 0
    assert mp.read_bytes() == before  # -o: the map itself is kept
    assert main(["-q", "map", "add", str(mp), str(b)]) == 0  # in place
    assert len(load_map(mp).cameras["cam0"]) == 16
    capsys.readouterr()
    assert main(["map", "info", str(tmp_path / "grown.mcap"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 16 and [c["frames"] for c in info["cameras"]] == [16]
    assert [lg["path"] for lg in info["logs"]] == [str(a.resolve()), str(b.resolve())]
    assert info["index"]["kind"] == "ivfpq" and info["index"]["matches_map"]
    assert info["bytes_on_disk"] > (tmp_path / "grown.mcap").stat().st_size  # map + index file
    assert main(["map", "info", str(mp)]) == 0
    out = capsys.readouterr().out
    assert "16 images" in out and "search index: none" in out
    assert main(["map", "add", str(mp), str(b)]) == 2  # already in the map: one line, exit 2
    assert "already in the map" in capsys.readouterr().err


@pytest.mark.parametrize("sequence", [1, 4])
def test_localize_through_the_stored_index(tmp_path: Path, sequence: int) -> None:
    from logloc.io.posefile import read_poses
    from logloc.pipeline import localize

    a = _log(tmp_path, "a", 1_700_000_000, 0, 24)
    q = _log(tmp_path / "q", "q", 1_750_000_000, 0, 24)  # the same images, another time
    build_map([a], tmp_path / "map.mcap", method="thumbnail", index_kind="ivfpq", local_features="none")
    localize([q], tmp_path / "map.mcap", tmp_path / "loc.mcap", tmp_path / "poses.txt", sequence=sequence)
    entries = sorted(read_poses(tmp_path / "poses.txt"), key=lambda e: e.stamp_ns)
    x = np.array([e.world_from_camera.t_xyz[0] for e in entries])
    np.testing.assert_allclose(x, np.arange(24.0), atol=1e-6)
