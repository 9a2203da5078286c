"""The truncation and byte-flip sweeps: damage real logs at many offsets, read each back, and
account for every frame (used by tests/hostile/test_sweeps.py and experiments/hostile_sweep.py).

A case is *clean* when reading ends normally or with one of logloc's own errors (which the
CLI turns into one line and exit 2); anything else is a *traceback*. *Frames lost beyond the
damaged piece* counts images that a correct reader must still give and did not: for a cut,
the images of every chunk that lies wholly before the cut; for a flipped byte, every image
outside the chunk the byte fell in (none may be lost when it fell in an index, the summary or
the footer); for a rosbag2 .db3, every image on a page left whole, unless the damage hit a
page that every row is found through (the schema, the topics, the messages table's root).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from logloc.errors import LoglocError
from logloc.io.log import open_log
from tests import logfactory
from tests.hostile.helpers import GARBAGE, chunk_times, mcap_chunks, spec_with
from tests.logfactory import simple_spec, write_log

N_FRAMES = 40
TOPIC = "/cam0/image_raw/compressed"


@dataclass
class Tally:
    """One row of the summary table."""

    name: str
    cases: int = 0
    clean: int = 0
    tracebacks: int = 0
    lost_beyond: int = 0
    examples: list[str] = field(default_factory=list)

    def add(self, outcome: Outcome) -> None:
        self.cases += 1
        if outcome.traceback:
            self.tracebacks += 1
            if len(self.examples) < 3:
                self.examples.append(f"{outcome.where}: {outcome.traceback}")
        else:
            self.clean += 1
        self.lost_beyond += outcome.lost_beyond
        if outcome.lost_beyond and len(self.examples) < 3:
            self.examples.append(f"{outcome.where}: {outcome.lost_beyond} frames lost beyond the damage")


@dataclass
class Outcome:
    where: str
    got: list[int]
    traceback: str = ""
    lost_beyond: int = 0


def read_stamps(path: Path, where: str) -> Outcome:
    """Every frame a user would get (listing, cameras, frames with poses): stamps, or why not."""
    try:
        with open_log(path) as lg:
            lg.topics()
            lg.metadata()
            lg.cameras()
            return Outcome(where, [f.stamp_ns for f in lg.frames()])
    except LoglocError:
        return Outcome(where, [])
    except Exception as err:  # what the sweep is looking for
        return Outcome(where, [], traceback=f"{type(err).__name__}: {err}")


def _mcap_original(folder: Path) -> Path:
    p = folder / "original.mcap"
    logfactory._write_mcap_ros(p, simple_spec(N_FRAMES), ros1=False, chunk_size=4096)
    return p


def _offsets(size: int, n: int, lo: int = 0) -> list[int]:
    return sorted({int(x) for x in np.linspace(lo, size - 1, n)})


def mcap_truncations(folder: Path, n: int) -> Iterator[Outcome]:
    src = _mcap_original(folder)
    data = src.read_bytes()
    chunks = mcap_chunks(src)
    stamps = [f.stamp_ns for f in simple_spec(N_FRAMES).frames]
    for at in _offsets(len(data), n, 9):
        cut = folder / "cut.mcap"
        cut.write_bytes(data[:at])
        out = read_stamps(cut, f"mcap cut at {at}")
        whole = {s for o, ln in chunks if o + ln <= at for s in chunk_times(src, o, TOPIC)}
        out.lost_beyond = len(whole - set(out.got))
        assert set(out.got) <= set(stamps)
        yield out


def mcap_flips(folder: Path, n: int) -> Iterator[Outcome]:
    src = _mcap_original(folder)
    data = src.read_bytes()
    chunks = mcap_chunks(src)
    stamps = {f.stamp_ns for f in simple_spec(N_FRAMES).frames}
    # The leading magic says what the file is: a file whose magic is flipped is not an MCAP.
    for at in _offsets(len(data), n, 8):
        bad = bytearray(data)
        bad[at] ^= 0xFF
        path = folder / "flip.mcap"
        path.write_bytes(bytes(bad))
        out = read_stamps(path, f"mcap byte {at} flipped")
        hit = [o for o, ln in chunks if o <= at < o + ln]
        allowed = chunk_times(src, hit[0], TOPIC) if hit else set()
        out.lost_beyond = len((stamps - allowed) - set(out.got))
        yield out


def bag_truncations(folder: Path, n: int) -> Iterator[Outcome]:
    """ROS 1 bags: a cut keeps every message before the cut's chunk (rosbags' writer)."""
    src = write_log(folder, "ros1-bag", simple_spec(N_FRAMES), name="original")
    data = src.read_bytes()
    from rosbags.rosbag1 import Reader

    with Reader(src) as r:
        ends = [(ci.pos, ci.end_time) for ci in r.chunk_infos]
    for at in _offsets(len(data), n, 14):
        cut = folder / "cut.bag"
        cut.write_bytes(data[:at])
        out = read_stamps(cut, f"bag cut at {at}")
        # a chunk is whole when the next chunk (or the index) starts before the cut
        starts = [p for p, _ in ends[1:]]
        whole_end = max((t for (p, t), nxt in zip(ends, starts, strict=False) if nxt <= at), default=-1)
        want = {f.stamp_ns for f in simple_spec(N_FRAMES).frames if f.stamp_ns <= whole_end}
        out.lost_beyond = len(want - set(out.got))
        yield out


def bag_flips(folder: Path, n: int) -> Iterator[Outcome]:
    """ROS 1 bags: no traceback, and no frame lost outside the chunk the byte fell in (bags
    carry no CRCs, so a flip inside a chunk may cost any of that chunk's frames; a flip in
    the header or the index may cost none). Chunks of ~8 kB, so the bag has several."""
    src = logfactory._write_rosbags(folder / "original.bag", simple_spec(N_FRAMES), "ros1-bag", bag_chunk_bytes=8192)
    data = src.read_bytes()
    from rosbags.rosbag1 import Reader

    with Reader(src) as r:
        infos = [(ci.pos, ci.start_time, ci.end_time) for ci in r.chunk_infos]
    # a chunk runs to the next chunk, the last one to its index records (before the next chunk)
    bounds = [(p, nxt) for (p, _, _), nxt in zip(infos, [*(q for q, _, _ in infos[1:]), len(data)], strict=True)]
    stamps = {f.stamp_ns for f in simple_spec(N_FRAMES).frames}
    for at in _offsets(len(data), n, 13):
        bad = bytearray(data)
        bad[at] ^= 0xFF
        path = folder / "flip.bag"
        path.write_bytes(bytes(bad))
        out = read_stamps(path, f"bag byte {at} flipped")
        hit = [k for k, (lo, hi) in enumerate(bounds) if lo <= at < hi]
        allowed = {s for s in stamps if hit and infos[hit[0]][1] <= s <= infos[hit[0]][2]}
        out.lost_beyond = len((stamps - allowed) - set(out.got))
        yield out


def bad_frames(folder: Path) -> Iterator[Outcome]:
    """One damaged image among 40 in each format: exactly that frame is lost."""
    stamps = [f.stamp_ns for f in simple_spec(N_FRAMES).frames]
    good = logfactory.encode_jpeg(logfactory.smooth_image(1))
    payloads = {"garbage": GARBAGE, "empty": b"", "half": good[: len(good) // 2], "tail-cut": good[:-30]}
    for fmt in ("ros2-mcap", "ros1-mcap", "foxglove-mcap", "ros1-bag", "rosbag2-db3"):
        for name, payload in payloads.items():
            for k in (0, 17, N_FRAMES - 1):
                path = write_log(folder / f"{fmt}-{name}-{k}", fmt, spec_with(N_FRAMES, {k: payload}))
                out = read_stamps(path, f"{fmt} {name} image {k}")
                out.lost_beyond = len(set(stamps) - {stamps[k]} - set(out.got))
                yield out


def _db3_original(folder: Path) -> tuple[Path, dict[int, str], dict[int, int]]:
    """A rosbag2 .db3 bag; each page's b-tree ('messages leaf', 'timestamp_idx', ...) and the
    page each image's bytes lie on (sqlite's dbstat)."""
    import sqlite3

    bag = write_log(folder, "rosbag2-db3", simple_spec(N_FRAMES), name="original")
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(f"{db.as_uri()}?mode=ro", uri=True) as con:
        kinds = {int(p): f"{n} {t}" for n, p, t in con.execute("SELECT name, pageno, pagetype FROM dbstat")}
    data = db.read_bytes()
    page_of = {}
    for f in simple_spec(N_FRAMES).frames:
        jpeg = logfactory.encode_jpeg(f.image)
        at = data.find(jpeg)
        first, last = at // DB3_PAGE + 1, (at + len(jpeg) - 1) // DB3_PAGE + 1
        assert first == last, "an image on two pages: make the test images smaller"
        page_of[f.stamp_ns] = first
    return bag, kinds, page_of


DB3_PAGE = 4096
# Pages whose loss leaves no message to name or find: everything behind them may be lost.
_DB3_VITAL = ("sqlite_schema", "topics", "messages internal", "schema", "metadata")


def _db3_allowed(pages: set[int], kinds: dict[int, str], page_of: dict[int, int]) -> set[int]:
    if any(kinds.get(p, "").startswith(_DB3_VITAL) or p == 1 for p in pages):
        return set(page_of)
    return {s for s, p in page_of.items() if p in pages}


def db3_pages(folder: Path, n: int) -> Iterator[Outcome]:
    """rosbag2 .db3: garbage over one page (and over two): only the rows on those pages are
    lost, unless a page the rows are found through is."""
    import shutil

    src, kinds, page_of = _db3_original(folder / "src")
    db = next(src.glob("*.db3"))
    data = db.read_bytes()
    npages = len(data) // DB3_PAGE
    picks = [{p} for p in range(1, npages + 1)] + [{p, p + 3} for p in range(2, npages - 2, 3)]
    for pages in picks[: max(n, 1) * 2]:
        bad = folder / "bad"
        shutil.rmtree(bad, ignore_errors=True)
        shutil.copytree(src, bad)
        b = bytearray(data)
        for p in pages:
            b[(p - 1) * DB3_PAGE : p * DB3_PAGE] = b"\xde\xad\xbe\xef" * (DB3_PAGE // 4)
        (bad / db.name).write_bytes(bytes(b))
        out = read_stamps(bad, f"db3 pages {sorted(pages)} ({', '.join(kinds.get(p, '?') for p in sorted(pages))})")
        out.lost_beyond = len(set(page_of) - _db3_allowed(pages, kinds, page_of) - set(out.got))
        yield out


def db3_truncations(folder: Path, n: int) -> Iterator[Outcome]:
    """rosbag2 .db3 cut off: every row on a page wholly before the cut is read."""
    import shutil

    src, kinds, page_of = _db3_original(folder / "src")
    db = next(src.glob("*.db3"))
    data = db.read_bytes()
    for at in _offsets(len(data), n, 100):
        cut = folder / "cut"
        shutil.rmtree(cut, ignore_errors=True)
        shutil.copytree(src, cut)
        (cut / db.name).write_bytes(data[:at])
        out = read_stamps(cut, f"db3 cut at {at}")
        lost_pages = set(range(at // DB3_PAGE + 1, len(data) // DB3_PAGE + 1))
        out.lost_beyond = len(set(page_of) - _db3_allowed(lost_pages, kinds, page_of) - set(out.got))
        yield out


SWEEPS = {
    "bad image (5 formats x 4 kinds x 3 places)": lambda d, n: bad_frames(d),
    "MCAP truncation": mcap_truncations,
    "MCAP byte flip": mcap_flips,
    "ROS 1 bag truncation": bag_truncations,
    "ROS 1 bag byte flip": bag_flips,
    "rosbag2 db3 page garbage": db3_pages,
    "rosbag2 db3 truncation": db3_truncations,
}


def run(n: int, only: list[str] | None = None) -> list[Tally]:
    """Every sweep with ``n`` offsets each; one Tally per sweep."""
    rows = []
    for name, sweep in SWEEPS.items():
        if only and not any(o in name for o in only):
            continue
        tally = Tally(name)
        with tempfile.TemporaryDirectory(prefix="logloc-sweep-") as tmp:
            for outcome in sweep(Path(tmp), n):
                tally.add(outcome)
        rows.append(tally)
    return rows
