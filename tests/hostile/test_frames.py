"""One bad image never costs a log: damaged frames are skipped, counted per camera and reason."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from logloc.errors import ImageDecodeError
from logloc.io.images import encode_jpeg
from logloc.io.log import open_log
from logloc.io.posefile import read_poses
from tests.hostile.helpers import GARBAGE, assert_bad_input, digest, run_cli, spec_with
from tests.logfactory import FrameSpec, simple_spec, smooth_image, write_log

N = 12
GOOD = encode_jpeg(smooth_image(5))


def _huge_header() -> bytes:
    b = bytearray(GOOD)
    i = b.find(b"\xff\xc0")
    struct.pack_into(">HH", b, i + 5, 60000, 60000)
    return bytes(b)


def _flipped() -> bytes:
    """A JPEG that libjpeg decodes with a 'Corrupt JPEG data' warning."""
    big = encode_jpeg(smooth_image(3, 240, 320))
    b = bytearray(big)
    b[len(b) // 2] ^= 0xFF
    return bytes(b)


CASES = {
    "garbage": (GARBAGE, "undecodable"),
    "empty": (b"", "empty"),
    "half-cut": (GOOD[: len(GOOD) // 2], "undecodable"),
    "huge-header": (_huge_header(), "too-large"),
}


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros1-bag", "foxglove-mcap"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_damaged_jpeg_is_skipped_and_counted(tmp_path: Path, fmt: str, case: str) -> None:
    payload, reason = CASES[case]
    path = write_log(tmp_path, fmt, spec_with(N, {4: payload}))
    with open_log(path) as lg:
        stream = lg.frames()
        frames = list(stream)
        assert len(frames) == N - 1
        assert simple_spec(N).frames[4].stamp_ns not in {f.stamp_ns for f in frames}
        assert stream.stats.damaged_by_camera() == {"cam0": {reason: 1}}
        with pytest.raises(ImageDecodeError, match=r"image 4 \(stamp \d+ ns\)"):
            list(lg.frames(strict=True))


def test_libjpeg_warning_is_a_damaged_frame(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                            caplog: pytest.LogCaptureFixture) -> None:
    spec = simple_spec(N)
    spec.frames[6] = FrameSpec(spec.frames[6].stamp_ns, spec.frames[6].image, spec.frames[6].world_from_camera,
                               payload=_flipped())
    path = write_log(tmp_path, "ros2-mcap", spec)
    capfd.readouterr()
    with open_log(path) as lg:
        stream = lg.frames()
        assert len(list(stream)) == N - 1
    assert stream.stats.damaged_by_camera() == {"cam0": {"corrupt": 1}}
    raw_lines = [ln for ln in capfd.readouterr().err.splitlines() if ln.startswith("Corrupt JPEG")]
    assert raw_lines == []  # never raw on the terminal
    assert any("Corrupt JPEG data" in r.message and str(path) in r.message and "image 6" in r.message
               for r in caplog.records)  # but said once, with file, topic and image


@pytest.mark.parametrize("problem", ["short-data", "step-too-small"])
def test_raw_frame_whose_size_disagrees_with_data(tmp_path: Path, problem: str) -> None:
    spec = simple_spec(N, compressed=False, raw_encoding="rgb8")
    f = spec.frames[2]
    h, w = f.image.shape[:2]
    if problem == "short-data":
        bad = FrameSpec(f.stamp_ns, f.image, f.world_from_camera, payload=f.image.tobytes()[: w * 3 * (h - 3)])
    else:
        bad = FrameSpec(f.stamp_ns, f.image, f.world_from_camera, raw_step=w)
    spec.frames[2] = bad
    path = write_log(tmp_path, "ros2-mcap", spec)
    with open_log(path) as lg:
        stream = lg.frames()
        assert len(list(stream)) == N - 1
        assert stream.stats.damaged_by_camera() == {"cam0": {"size-mismatch": 1}}


def test_bad_first_frame_keeps_the_camera_size(tmp_path: Path) -> None:
    path = write_log(tmp_path, "ros2-mcap", spec_with(N, {0: GARBAGE, 1: b""}))
    with open_log(path) as lg:
        (cam,) = lg.cameras()
        assert (cam.width, cam.height) == (64, 48)
        assert len(list(lg.frames())) == N - 2


def test_cli_build_map_and_localize_skip_damaged(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    maplog = write_log(tmp_path / "m", "ros2-mcap", spec_with(N, {3: GARBAGE}))
    query = write_log(tmp_path / "q", "ros2-mcap", spec_with(N, {5: b"", 7: GARBAGE}))
    before = digest([maplog, query])
    mp = tmp_path / "map.mcap"
    r = run_cli(capfd, "build-map", maplog, "-o", mp, "--method", "thumbnail")
    assert r.code == 0, r.err
    assert "1 damaged images skipped (cam0: undecodable 1)" in r.out
    poses = tmp_path / "poses.txt"
    r = run_cli(capfd, "localize", query, "--map", mp, "-o", tmp_path / "loc.mcap", "--poses", poses)
    assert r.code == 0, r.err
    assert "2 damaged images skipped (cam0: empty 1, undecodable 1)" in r.out
    entries = read_poses(poses)
    stamps = [f.stamp_ns for f in simple_spec(N).frames]
    assert sorted(e.stamp_ns for e in entries) == [s for i, s in enumerate(stamps) if i not in (5, 7)]
    # evaluate counts the two skipped queries as failures: 10 of 12 can be right at best
    r = run_cli(capfd, "evaluate", poses, "--gt", query, "--json")
    assert r.code == 0, r.err
    groups = {g["condition"]: g for g in json.loads(r.out)["groups"]}
    assert (groups["all"]["queries"], groups["all"]["localized"]) == (12, 10)
    assert groups["all"]["5m_10deg"] == pytest.approx(10 / 12)
    # --strict restores fail-fast: one line naming the file and the image
    r = run_cli(capfd, "build-map", maplog, "-o", tmp_path / "strict.mcap", "--method", "thumbnail", "--strict")
    assert_bad_input(r, str(maplog), "image 3")
    assert not (tmp_path / "strict.mcap").exists()
    assert digest([maplog, query]) == before


def test_info_check_reports_damaged_images(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path = write_log(tmp_path, "ros2-mcap", spec_with(N, {2: GARBAGE, 9: b""}))
    r = run_cli(capfd, "info", path, "--json", "--check")
    assert r.code == 0, r.err
    (cam,) = json.loads(r.out)["cameras"]
    assert cam["decodable"] == N - 2 and cam["damaged"] == {"empty": 1, "undecodable": 1}
    r = run_cli(capfd, "info", path, "--check")
    assert "check cam0: 10 images decode; damaged: empty 1, undecodable 1" in r.out


def test_decoding_ahead_gives_what_decoding_in_the_consumer_gives(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A pass that keeps every image decodes on the read-ahead thread; a subsampling pass
    (here a 1 ns minimum interval, which drops nothing) decodes on the consumer's. Both give
    the same frames, the same damaged counts, and the same strict error."""
    import threading

    import numpy as np

    from logloc.io import images
    from logloc.io.log import FrameFilter

    threads: list[str] = []
    real = images.decode_image

    def recording(type_name: str, msg: object) -> object:
        threads.append(threading.current_thread().name)
        return real(type_name, msg)

    monkeypatch.setattr(images, "decode_image", recording)
    path = write_log(tmp_path, "ros2-mcap", spec_with(N, {4: GARBAGE, 9: b""}))
    runs = {}
    for name, select in (("ahead", None), ("consumer", FrameFilter(min_interval_ns=1))):
        threads.clear()
        with open_log(path) as lg:
            stream = lg.frames() if select is None else lg.frames(select=select)
            frames = list(stream)
            runs[name] = (frames, stream.stats.damaged_by_camera(), set(threads))
            with pytest.raises(ImageDecodeError, match=r"image 4 \(stamp \d+ ns\)"):
                list(lg.frames(strict=True) if select is None else lg.frames(select=select, strict=True))
    (ahead, dmg_a, thr_a), (consumer, dmg_c, thr_c) = runs["ahead"], runs["consumer"]
    assert thr_a == {"logloc-prefetch"} and thr_c == {threading.current_thread().name}
    assert dmg_a == dmg_c == {"cam0": {"undecodable": 1, "empty": 1}}
    assert [f.stamp_ns for f in ahead] == [f.stamp_ns for f in consumer] and len(ahead) == N - 2
    assert all(np.array_equal(a.image, c.image) for a, c in zip(ahead, consumer, strict=True))
