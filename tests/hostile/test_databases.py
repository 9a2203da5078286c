"""Damaged databases: a rosbag2 .db3 with garbage in some sqlite pages is read row by row past
the damage (each row lost is counted); a ROS 1 bag whose last chunks come after its index."""

from __future__ import annotations

import shutil
import sqlite3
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
