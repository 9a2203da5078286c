"""Damaged databases: a rosbag2 .db3 with garbage in some sqlite pages is read row by row past
the damage (each row lost is counted); a ROS 1 bag whose last chunks come after its index."""

from __future__ import annotations

import shutil
import sqlite3
import struct
from pathlib import Path

import pytest

from logloc.io.images import encode_jpeg
from logloc.io.log import open_log
from logloc.io.posefile import read_poses
from tests.hostile.helpers import assert_bad_input, digest, run_cli
from tests.logfactory import simple_spec, write_log

N = 20
PAGE = 4096


def _pages(db: Path, table: str, kind: str) -> list[int]:
    """Page numbers of ``table``'s b-tree pages of one kind ('leaf', 'internal')."""
    with sqlite3.connect(f"{db.as_uri()}?mode=ro", uri=True) as con:
        return [int(p) for (p,) in con.execute(
            "SELECT pageno FROM dbstat WHERE name = ? AND pagetype = ? ORDER BY pageno", (table, kind))]


def _garbage(db: Path, pages: list[int]) -> None:
    b = bytearray(db.read_bytes())
    for pg in pages:
        b[(pg - 1) * PAGE : pg * PAGE] = b"\xde\xad\xbe\xef" * (PAGE // 4)
    db.write_bytes(bytes(b))


def _frames_on(db: Path, pages: list[int]) -> set[int]:
    """Frames whose JPEG bytes lie on ``pages`` of the intact file: what damaging them costs."""
    data = db.read_bytes()
    out = set()
    for i, f in enumerate(simple_spec(N).frames):
        at = data.find(encode_jpeg(f.image))
        assert at > 0
        if at // PAGE + 1 in pages or (at + len(encode_jpeg(f.image)) - 1) // PAGE + 1 in pages:
            out.add(i)
    return out


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    return write_log(tmp_path / "in", "rosbag2-db3", simple_spec(N), name="bag")


def _damaged_copy(bag: Path, tmp_path: Path, table: str, kind: str, pick: slice) -> tuple[Path, set[int]]:
    bad = tmp_path / "bad"
    shutil.copytree(bag, bad)
    db = next(bad.glob("*.db3"))
    pages = _pages(db, table, kind)[pick]
    lost = _frames_on(db, pages) if table == "messages" else set()
    _garbage(db, pages)
    return bad, lost


@pytest.mark.parametrize("pick", [slice(2, 3), slice(1, 6, 4), slice(-2, -1)], ids=["one", "two", "late"])
def test_damaged_message_pages_cost_only_their_rows(tmp_path: Path, bag: Path, capfd: pytest.CaptureFixture[str],
                                                   pick: slice) -> None:
    bad, lost = _damaged_copy(bag, tmp_path, "messages", "leaf", pick)
    assert lost and len(lost) < N
    before = digest([bad])
    with open_log(bad) as lg:
        frames = list(lg.frames())
        damaged = lg.damaged_chunks()
    want = [f.stamp_ns for i, f in enumerate(simple_spec(N).frames) if i not in lost]
    assert [f.stamp_ns for f in frames] == want
    assert all(f.world_from_camera is not None for f in frames if f.stamp_ns != want[-1])
    assert sum(d["messages_lost"] for d in damaged) >= len(lost)
    out = tmp_path / "map.mcap"
    r = run_cli(capfd, "build-map", bad, "-o", out, "--method", "thumbnail")
    assert r.code == 0, r.err
    assert "rows lost" in r.err
    r = run_cli(capfd, "localize", bad, "--map", out, "-o", tmp_path / "loc.mcap", "--poses", tmp_path / "p.txt")
    assert r.code == 0, r.err
    assert len(read_poses(tmp_path / "p.txt")) == len(want)
    assert digest([bad]) == before and sorted(p.name for p in bad.iterdir()) == sorted(p.name for p in bag.iterdir())


def test_damaged_index_page_costs_nothing(tmp_path: Path, bag: Path) -> None:
    bad, _ = _damaged_copy(bag, tmp_path, "timestamp_idx", "leaf", slice(0, 1))
    with open_log(bad) as lg:
        assert len(list(lg.frames())) == N


def test_bare_db3_file_is_read_past_damage(tmp_path: Path, bag: Path) -> None:
    bad, lost = _damaged_copy(bag, tmp_path, "messages", "leaf", slice(3, 4))
    with open_log(next(bad.glob("*.db3"))) as lg:
        assert len(list(lg.frames())) == N - len(lost)


@pytest.mark.parametrize(("table", "kind", "needle"), [("topics", "leaf", "'topics'"),
                                                      ("messages", "internal", "'messages'")])
def test_damage_that_leaves_nothing_is_one_line(tmp_path: Path, bag: Path, capfd: pytest.CaptureFixture[str],
                                                table: str, kind: str, needle: str) -> None:
    bad, _ = _damaged_copy(bag, tmp_path, table, kind, slice(0, 1))
    r = run_cli(capfd, "build-map", bad, "-o", tmp_path / "map.mcap", "--method", "thumbnail")
    assert_bad_input(r, str(bad), needle)
    assert not (tmp_path / "map.mcap").exists()


@pytest.mark.parametrize("frac", [0.55, 0.8, 0.97])
def test_cut_off_db3_gives_the_rows_before_the_cut(tmp_path: Path, bag: Path, frac: float) -> None:
    cut_bag = tmp_path / "cut"
    shutil.copytree(bag, cut_bag)
    db = next(cut_bag.glob("*.db3"))
    data = db.read_bytes()
    cut = int(len(data) * frac)
    whole_pages = cut // PAGE
    stamps = [f.stamp_ns for f in simple_spec(N).frames]
    ends = [data.find(encode_jpeg(f.image)) + len(encode_jpeg(f.image)) for f in simple_spec(N).frames]
    whole = {s for s, e in zip(stamps, ends, strict=True) if (e - 1) // PAGE + 1 <= whole_pages}  # pages kept whole
    before = {s for s, e in zip(stamps, ends, strict=True) if e <= cut}  # bytes before the cut
    assert whole
    db.write_bytes(data[:cut])
    with open_log(cut_bag) as lg:
        got = [f.stamp_ns for f in lg.frames()]
    assert got == sorted(got) and whole <= set(got) <= before


def _chunks_after_index(tmp_path: Path, n_indexed: int, n: int = N) -> Path:
    """A ROS 1 bag of ``n`` frames whose index lists the chunks of the first ``n_indexed``: the
    bag rosbags' writer makes of those, then the raw chunk and index-data records of the rest
    (from the bag of all frames, one message a chunk), appended after its index."""
    from logloc.io.bag1_recover import MAGIC, OP_CHUNK, _file_records, _records
    from tests.logfactory import LogSpec, _write_rosbags

    spec = simple_spec(n)
    tmp_path.mkdir(parents=True, exist_ok=True)
    full = _write_rosbags(tmp_path / "full.bag", spec, "ros1-bag", bag_chunk_bytes=1)
    first = _write_rosbags(tmp_path / "first.bag", LogSpec(frames=spec.frames[:n_indexed]), "ros1-bag",
                           bag_chunk_bytes=1)
    cut = spec.frames[n_indexed].stamp_ns
    data = full.read_bytes()
    tail = bytearray()
    with full.open("rb") as f:
        f.seek(len(MAGIC))
        recs = list(_file_records(f))
    ends = [at for at, _, _ in recs[1:]] + [len(data)]
    keep = False
    for (at, header, payload), end in zip(recs, ends, strict=True):
        op = header.get("op", b"")[:1]
        if op == bytes([OP_CHUNK]):
            h = next(h for h, _ in _records(payload) if h.get("op", b"")[:1] == b"\x02")
            sec, nsec = struct.unpack("<II", h["time"])
            keep = sec * 1_000_000_000 + nsec >= cut
        elif op != b"\x04":
            keep = False
        if keep:
            tail += data[at:end]
    out = tmp_path / "reindexing.bag"
    out.write_bytes(first.read_bytes() + bytes(tail))
    full.unlink()
    first.unlink()
    return out


@pytest.mark.parametrize("n_indexed", [14, 1, N - 1])
def test_ros1_chunks_after_the_index_are_used(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                              n_indexed: int) -> None:
    bag = _chunks_after_index(tmp_path / "in", n_indexed)
    before = digest([bag])
    with open_log(bag) as lg:
        frames = list(lg.frames())
    assert [f.stamp_ns for f in frames] == [f.stamp_ns for f in simple_spec(N).frames]
    assert all(f.world_from_camera is not None and f.camera_info is not None for f in frames)
    out = tmp_path / "map.mcap"
    r = run_cli(capfd, "build-map", bag, "-o", out, "--method", "thumbnail")
    assert r.code == 0 and f"{N} images" in r.out, (r.out, r.err)
    assert "not in the bag's index" in r.err
    assert digest([bag]) == before


def test_ros1_bag_with_a_whole_index_reads_through_rosbags(tmp_path: Path) -> None:
    from logloc.io.bag1_recover import unindexed_chunks
    from tests.logfactory import _write_rosbags

    bag = _write_rosbags(tmp_path / "ok.bag", simple_spec(N), "ros1-bag", bag_chunk_bytes=1)
    assert unindexed_chunks(bag) == 0
    with open_log(bag) as lg:
        assert len(list(lg.frames())) == N
