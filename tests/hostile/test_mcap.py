"""A damaged piece of an MCAP file costs that piece only: chunks, summary, indexes, lengths."""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import pytest

from logloc.io.log import open_log
from tests import logfactory
from tests.hostile.helpers import chunk_times, digest, mcap_chunks, run_cli
from tests.logfactory import simple_spec

N = 40
TOPIC = "/cam0/image_raw/compressed"
STAMPS = [f.stamp_ns for f in simple_spec(N).frames]


def chunked(tmp_path: Path, name: str = "log.mcap") -> Path:
    """40 JPEG frames with poses in about ten 4 KiB zstd chunks (the mcap Writer's own)."""
    p = tmp_path / name
    tmp_path.mkdir(parents=True, exist_ok=True)
    logfactory._write_mcap_ros(p, simple_spec(N), ros1=False, chunk_size=4096)
    return p


def frame_stamps(path: Path) -> list[int]:
    with open_log(path) as lg:
        return [f.stamp_ns for f in lg.frames()]


def flipped(src: Path, dst: Path, offset: int, n: int = 4) -> Path:
    data = bytearray(src.read_bytes())
    for i in range(offset, min(offset + n, len(data))):
        data[i] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_each_damaged_chunk_costs_only_its_own_frames(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    src = chunked(tmp_path)
    chunks = mcap_chunks(src)
    assert len(chunks) >= 6
    for k, (offset, length) in enumerate(chunks):
        bad = flipped(src, tmp_path / f"bad{k}.mcap", offset + length // 2)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="logloc"):
            got = frame_stamps(bad)
        lost = chunk_times(src, offset, TOPIC)
        assert got == [s for s in STAMPS if s not in lost], k
        assert any(f"chunk at offset {offset}" in r.getMessage() for r in caplog.records), k


def test_damaged_summary_falls_back_to_a_linear_scan(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    src = chunked(tmp_path)
    offset, length = mcap_chunks(src)[-1]
    summary_start = offset + length + 200  # past the last chunk and its message indexes
    size = src.stat().st_size
    for k, at in enumerate(range(summary_start, size - 8, max(1, (size - 8 - summary_start) // 12))):
        bad = flipped(src, tmp_path / f"s{k}.mcap", at, 2)
        assert frame_stamps(bad) == STAMPS, at  # every intact chunk read


def test_footer_flip_reads_every_chunk(tmp_path: Path) -> None:
    src = chunked(tmp_path)
    size = src.stat().st_size
    bad = flipped(src, tmp_path / "footer.mcap", size - 8 - 20, 8)  # summary offset in the footer
    assert frame_stamps(bad) == STAMPS


def test_flipped_index_time_is_caught(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                      capfd: pytest.CaptureFixture[str]) -> None:
    src = chunked(tmp_path)
    from mcap.reader import SeekingReader

    with src.open("rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    ci = summary.chunk_indexes[2]
    index_at = next(iter(ci.message_index_offsets.values()))
    data = bytearray(src.read_bytes())
    # first entry's log time (after opcode, length, channel id, array length) + ~100 years
    struct.pack_into("<Q", data, index_at + 15, ci.message_start_time + 100 * 365 * 86400 * 10**9)
    bad = tmp_path / "index.mcap"
    bad.write_bytes(bytes(data))
    run = run_cli(capfd, "info", bad, "--json")
    assert run.code == 0, run.err
    assert "times outside its chunk's range" in run.err
    import json

    json.loads(run.out)  # stdout is only logloc's JSON
    assert str(STAMPS[-1]) in run.out
    assert str(ci.message_start_time + 100 * 365 * 86400 * 10**9) not in run.out  # no year 2123


def test_huge_record_length_is_refused_not_allocated(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    src = chunked(tmp_path)
    offset, _ = mcap_chunks(src)[3]
    data = bytearray(src.read_bytes())
    struct.pack_into("<Q", data, offset + 1, 6 * 2**30)  # a chunk claiming 6 GiB
    cut = tmp_path / "huge.mcap"
    cut.write_bytes(bytes(data[: offset + 4000]))  # and the file cut inside it: linear scan
    got = frame_stamps(cut)
    assert got == sorted(got) and 0 < len(got) < N
    lost_from = min(chunk_times(src, offset, TOPIC))
    assert got == [s for s in STAMPS if s < lost_from]
    run = run_cli(capfd, "info", cut)
    assert run.code == 0, run.err


@pytest.mark.parametrize("frac", [0.1, 0.35, 0.6, 0.95])
def test_truncation_recovers_every_complete_chunk(tmp_path: Path, frac: float) -> None:
    src = chunked(tmp_path)
    data = src.read_bytes()
    at = int(len(data) * frac)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:at])
    before = digest([cut])
    got = frame_stamps(cut)
    complete = [(o, n) for o, n in mcap_chunks(src) if o + 9 + n <= at]
    want = sorted(s for o, _ in complete for s in chunk_times(src, o, TOPIC))
    assert got == want
    assert digest([cut]) == before


def test_cli_build_map_over_a_damaged_chunk_exits_0(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    src = chunked(tmp_path)
    offset, length = mcap_chunks(src)[4]
    bad = flipped(src, tmp_path / "bad.mcap", offset + length // 2)
    run = run_cli(capfd, "build-map", bad, "-o", tmp_path / "map.mcap", "--method", "thumbnail")
    assert run.code == 0, run.err
    assert f"chunk at offset {offset}" in run.err
    lost = chunk_times(src, offset, TOPIC)
    assert f"cam0: {N - len(lost)} images" in run.out


def test_info_names_the_damaged_chunk(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    import json

    src = chunked(tmp_path)
    offset, length = mcap_chunks(src)[2]
    bad = flipped(src, tmp_path / "bad.mcap", offset + length // 2)
    run = run_cli(capfd, "info", bad, "--json", "--check")
    assert run.code == 0, run.err
    info = json.loads(run.out)
    (chunk,) = info["damaged_chunks"]
    assert chunk["offset"] == offset and chunk["messages_lost"] > 0
    (cam,) = info["cameras"]
    assert cam["decodable"] == N - len(chunk_times(src, offset, TOPIC))


@pytest.mark.parametrize("damage", ["non-utf8-metadata", "footer-gone-magic-kept"])
def test_one_rule_for_info_and_build_map(tmp_path: Path, capfd: pytest.CaptureFixture[str], damage: str) -> None:
    src = chunked(tmp_path)
    data = bytearray(src.read_bytes())
    if damage == "non-utf8-metadata":
        at = data.find(b"logloc.test")  # the metadata record's name
        assert at > 0
        data[at + 2] = 0xFF
    else:
        data = data[: len(data) - 8 - 29 - 40] + data[-8:]  # summary tail and footer lost, magic kept
    bad = tmp_path / f"{damage}.mcap"
    bad.write_bytes(bytes(data))
    info = run_cli(capfd, "info", bad)
    built = run_cli(capfd, "build-map", bad, "-o", tmp_path / "m.mcap", "--method", "thumbnail")
    assert info.code == built.code == 0, (info.err, built.err)
    assert f"cam0: {N} images" in built.out  # every chunk is intact
