"""Fleet runs: per-log jobs equal the single-process pipeline; resume, SIGKILL, corrupt logs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from logloc import fleet, pipeline
from logloc.cli import main
from logloc.distributed import LocalExecutor
from logloc.fleet.manifest import locked
from logloc.stages import localize as stage_localize
from logloc.stages import parts as stage_parts
from tests.logfactory import FrameSpec, LogSpec, line_poses, simple_spec, smooth_image, write_log

ROOT = Path(__file__).resolve().parents[1]


def dump_mcap(path: Path) -> dict[str, Any]:
    """Everything a reader sees: messages in file order with channel/schema ids, metadata,
    attachments."""
    with path.open("rb") as f:
        reader = make_reader(f)
        messages = [(c.topic, c.id, s.id if s else 0, s.name if s else "", m.log_time,
                     m.publish_time, bytes(m.data))
                    for s, c, m in reader.iter_messages(log_time_order=False)]
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        attachments = [(a.name, bytes(a.data)) for a in reader.iter_attachments()]
    return {"messages": messages, "metadata": metadata, "attachments": attachments}


def traversal(i: int, n: int = 8, *, shift_s: float = 0.0) -> LogSpec:
    """A traversal n frames long; traversal i starts later (its own day) unless shift_s < 0."""
    t0 = 1_700_000_000_000_000_000 + int((i * 100 + shift_s) * 1e9)
    poses = line_poses(n)
    frames = [FrameSpec(t0 + k * 100_000_000, smooth_image(100 * i + k), poses[k]) for k in range(n)]
    return LogSpec(frames=frames)


@pytest.fixture
def logs(tmp_path: Path) -> list[Path]:
    """Three traversals in three formats; two overlap in time, so the merge interleaves them."""
    src = tmp_path / "logs"
    return [
        write_log(src, "ros2-mcap", traversal(0), name="t0"),
        write_log(src, "ros1-bag", traversal(1), name="t1"),
        write_log(src, "ros1-mcap", traversal(1, shift_s=0.05), name="t2"),
    ]


def test_fleet_map_equals_build_map_message_for_message(tmp_path: Path, logs: list[Path]) -> None:
    pipeline.build_map(logs, tmp_path / "ref.mcap", method="thumbnail")
    s = fleet.build_map(logs, tmp_path / "fleet.mcap", method="thumbnail", executor=LocalExecutor())
    assert s.counts() == {"done": 3} and not s.partial
    ref, got = dump_mcap(tmp_path / "ref.mcap"), dump_mcap(tmp_path / "fleet.mcap")
    assert len(ref["messages"]) == 2 * 24 + 24 + 1  # descriptor, pose, local features per image; map points
    assert got == ref
    assert s.result.frames == {"cam0": 24}


def test_merge_in_rounds_keeps_the_order(tmp_path: Path, logs: list[Path], monkeypatch: pytest.MonkeyPatch) -> None:
    more = [*logs, write_log(tmp_path / "logs", "ros2-mcap", traversal(1, shift_s=0.02), name="t3"),
            write_log(tmp_path / "logs", "foxglove-mcap", traversal(0, shift_s=0.03), name="t4")]
    monkeypatch.setattr(stage_parts, "MAX_OPEN_PARTS", 2)  # 5 parts: merged 2 + 2 + 1, then again
    pipeline.build_map(more, tmp_path / "ref.mcap", method="thumbnail")
    fleet.build_map(more, tmp_path / "fleet.mcap", method="thumbnail")
    assert dump_mcap(tmp_path / "fleet.mcap") == dump_mcap(tmp_path / "ref.mcap")
    assert not list((tmp_path / "fleet.mcap.run" / "scratch").glob("*"))


@pytest.mark.slow
def test_fitted_method_map_equals_build_map(tmp_path: Path, logs: list[Path]) -> None:
    # DenseVLAD is fitted once on all logs, as build_map fits it, and shipped as bytes.
    pipeline.build_map(logs, tmp_path / "ref.mcap", method="densevlad", fit_images=24)
    fleet.build_map(logs, tmp_path / "fleet.mcap", method="densevlad", fit_images=24)
    assert dump_mcap(tmp_path / "fleet.mcap") == dump_mcap(tmp_path / "ref.mcap")


def test_describe_and_localize_equal_the_pipeline(tmp_path: Path, logs: list[Path]) -> None:
    pipeline.build_map(logs[:1], tmp_path / "map.mcap", method="thumbnail")
    pipeline.describe(logs, tmp_path / "d_ref.mcap", method="thumbnail")
    fleet.describe(logs, tmp_path / "d.mcap", method="thumbnail")
    assert dump_mcap(tmp_path / "d.mcap") == dump_mcap(tmp_path / "d_ref.mcap")
    for fmt in ("vl", "tum"):
        pipeline.localize(logs, tmp_path / "map.mcap", tmp_path / f"l_ref_{fmt}.mcap",
                          tmp_path / f"p_ref_{fmt}.txt", pose_format=fmt, top_k=3)
        s = fleet.localize(logs, tmp_path / "map.mcap", tmp_path / f"l_{fmt}.mcap",
                           tmp_path / f"p_{fmt}.txt", pose_format=fmt, top_k=3)
        assert s.result.queries == {"cam0": 24}
        assert dump_mcap(tmp_path / f"l_{fmt}.mcap") == dump_mcap(tmp_path / f"l_ref_{fmt}.mcap")
        assert (tmp_path / f"p_{fmt}.txt").read_bytes() == (tmp_path / f"p_ref_{fmt}.txt").read_bytes()


def test_corrupt_log_fails_alone(tmp_path: Path, logs: list[Path], capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "logs" / "bad.mcap"
    bad.write_bytes(logs[0].read_bytes()[:2000])  # cut inside the first chunk: nothing usable
    garbage = tmp_path / "logs" / "garbage.bag"
    garbage.write_bytes(b"not a bag at all")
    out = tmp_path / "map.mcap"
    code = main(["build-map", str(logs[0]), str(bad), str(logs[1]), str(garbage), "-o", str(out),
                 "--method", "thumbnail", "--executor", "local", "--run-dir", str(tmp_path / "rd")])
    err = capsys.readouterr().err
    assert code == fleet.EXIT_PARTIAL == 3
    assert "bad.mcap" in err and "garbage.bag" in err and "2 failed" in err
    assert "t0.mcap" not in err.replace(f"{logs[0]}", "")  # the good ones are not blamed
    pipeline.build_map(logs[:2], tmp_path / "ref.mcap", method="thumbnail")
    assert dump_mcap(out) == dump_mcap(tmp_path / "ref.mcap")  # the good logs, all of them
    manifest = json.loads((tmp_path / "rd" / "manifest.json").read_text())
    assert sorted(j["status"] for j in manifest["jobs"].values()) == ["done", "done", "failed", "failed"]
    assert manifest["partial"] is True


def test_every_log_bad_is_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    code = main(["build-map", str(bad), "-o", str(tmp_path / "m.mcap"), "--method", "thumbnail", "--resume"])
    assert code == 2
    assert "bad.mcap" in capsys.readouterr().err
    assert not (tmp_path / "m.mcap").exists()


def test_resume_skips_done_jobs_and_redoes_changed_ones(tmp_path: Path, logs: list[Path]) -> None:
    out, rd = tmp_path / "map.mcap", tmp_path / "rd"
    first = fleet.build_map(logs, out, method="thumbnail", run_dir=rd)
    parts = sorted((rd / "parts").glob("*.mcap"))
    mtimes = {p: p.stat().st_mtime_ns for p in parts}
    again = fleet.build_map(logs, out, method="thumbnail", run_dir=rd, resume=True)
    assert again.counts() == {"skipped": 3}
    assert {p: p.stat().st_mtime_ns for p in parts} == mtimes
    assert dump_mcap(out) == dump_mcap(tmp_path / "map.mcap")
    # A changed input is redone; a damaged part is redone; other jobs are kept.
    logs[1].unlink()
    write_log(tmp_path / "logs", "ros1-bag", traversal(1, n=6), name="t1")
    damaged = next(p for p in parts if p.name.startswith("t2"))
    damaged.write_bytes(damaged.read_bytes()[:-10])
    third = fleet.build_map(logs, out, method="thumbnail", run_dir=rd, resume=True)
    assert [j.status for j in third.jobs] == ["skipped", "done", "done"]
    assert third.result.frames == {"cam0": 22}
    # Another configuration redoes everything.
    fourth = fleet.build_map(logs, out, method="thumbnail", run_dir=rd, resume=True, every_n=2)
    assert fourth.counts() == {"done": 3}
    assert first.result.frames == {"cam0": 24}


def test_unknown_executor_and_address_without_ray(tmp_path: Path, logs: list[Path]) -> None:
    from logloc.errors import UsageError

    with pytest.raises(UsageError, match="choose one of: local, ray"):
        fleet.build_map(logs, tmp_path / "m.mcap", method="thumbnail", executor="dask")
    with pytest.raises(UsageError, match="--address"):
        fleet.build_map(logs, tmp_path / "m.mcap", method="thumbnail", executor="local", address="auto")


def test_default_path_writes_no_run_folder(tmp_path: Path, logs: list[Path]) -> None:
    out = tmp_path / "map.mcap"
    assert main(["build-map", *map(str, logs), "-o", str(out), "--method", "thumbnail"]) == 0
    assert out.exists() and not (tmp_path / "map.mcap.run").exists()


def _complete_mcap(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:
        return False


def test_sigkill_mid_run_then_resume_gives_identical_outputs(tmp_path: Path) -> None:
    src = tmp_path / "logs"
    logs = [write_log(src, "ros2-mcap", traversal(i, n=40), name=f"day{i}") for i in range(6)]
    rd, out = tmp_path / "rd", tmp_path / "map.mcap"
    args = [sys.executable, "-m", "logloc", "build-map", *map(str, logs), "-o", str(out),
            "--method", "thumbnail", "--run-dir", str(rd)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    parts = rd / "parts"
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.is_dir() and any(not p.name.startswith(".") for p in parts.iterdir()):
            break
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert not out.exists()
    finals = [p for p in parts.iterdir() if not p.name.startswith(".")]
    assert 1 <= len(finals) < len(logs)
    assert all(_complete_mcap(p) for p in finals)  # nothing partial under a final name

    # A part renamed into place a moment before the kill may not be in the manifest yet: only
    # jobs the manifest records as complete can be trusted, and only they are resumed.
    manifest = rd / "manifest.json"
    recorded = len(json.loads(manifest.read_text())["jobs"]) if manifest.exists() else 0
    assert recorded <= len(finals)
    resumed = subprocess.run([*args, "--resume"], env=env, capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{recorded} resumed" in resumed.stderr
    assert "another configuration" not in resumed.stderr
    assert not [p for p in parts.iterdir() if p.name.endswith(".part")]  # stale temps cleared
    assert not list(tmp_path.glob(".map.mcap.*"))
    fleet.build_map(logs, tmp_path / "clean.mcap", method="thumbnail", run_dir=tmp_path / "rd2")
    assert out.read_bytes() == (tmp_path / "clean.mcap").read_bytes()
    pipeline.build_map(logs, tmp_path / "ref.mcap", method="thumbnail")
    assert dump_mcap(out) == dump_mcap(tmp_path / "ref.mcap")


def test_run_folder_is_locked(tmp_path: Path, logs: list[Path]) -> None:
    rd = tmp_path / "rd"
    with locked(rd), pytest.raises(fleet.FleetError, match="another fleet run"):
        fleet.build_map(logs, tmp_path / "m.mcap", method="thumbnail", run_dir=rd)


def test_simple_spec_logs_still_merge_ties_in_log_order(tmp_path: Path) -> None:
    # Same stamps in every log: ties go to the earlier log, as open_log's merge does.
    a = write_log(tmp_path, "ros2-mcap", simple_spec(4), name="a")
    b = write_log(tmp_path, "ros1-bag", simple_spec(4), name="b")
    pipeline.build_map([a, b], tmp_path / "ref.mcap", method="thumbnail")
    fleet.build_map([a, b], tmp_path / "fl.mcap", method="thumbnail")
    assert dump_mcap(tmp_path / "fl.mcap") == dump_mcap(tmp_path / "ref.mcap")


# -- time segments of long logs ---------------------------------------------------------


@pytest.fixture
def long_logs(tmp_path: Path) -> list[Path]:
    """A 3 s log (30 frames), a short one, and a 3 s log that overlaps the first in time."""
    src = tmp_path / "long"
    return [
        write_log(src, "ros2-mcap", traversal(0, n=30), name="long0"),
        write_log(src, "ros1-bag", traversal(1, n=5), name="short1"),
        write_log(src, "ros1-mcap", traversal(0, n=30, shift_s=0.55), name="long2"),
    ]


def test_segments_equal_the_pipeline_message_for_message(tmp_path: Path, long_logs: list[Path]) -> None:
    pipeline.build_map(long_logs, tmp_path / "ref.mcap", method="thumbnail")
    s = fleet.build_map(long_logs, tmp_path / "seg.mcap", method="thumbnail", segment_s=0.7)
    # 2.9 s of camera time in 0.7 s segments: 5 jobs for each long log, 1 for the short one
    assert [(j.log.name, j.segment, j.segments) for j in s.jobs][:6] == [
        ("long0.mcap", k, 5) for k in range(5)] + [("short1.bag", 0, 1)]
    assert s.counts() == {"done": 11} and s.result.frames == {"cam0": 65}
    assert dump_mcap(tmp_path / "seg.mcap") == dump_mcap(tmp_path / "ref.mcap")
    meta = dict(dump_mcap(tmp_path / "seg.mcap")["metadata"])["logloc.map"]
    assert len(json.loads(meta["sources"])) == 3  # each log once, not once per segment

    pipeline.describe(long_logs, tmp_path / "d_ref.mcap", method="thumbnail")
    fleet.describe(long_logs, tmp_path / "d.mcap", method="thumbnail", segment_s=0.7)
    assert dump_mcap(tmp_path / "d.mcap") == dump_mcap(tmp_path / "d_ref.mcap")
    for fmt in ("vl", "tum"):
        pipeline.localize(long_logs, tmp_path / "ref.mcap", tmp_path / f"l_ref_{fmt}.mcap",
                          tmp_path / f"p_ref_{fmt}.txt", pose_format=fmt, top_k=3)
        loc = fleet.localize(long_logs, tmp_path / "ref.mcap", tmp_path / f"l_{fmt}.mcap",
                             tmp_path / f"p_{fmt}.txt", pose_format=fmt, top_k=3, segment_s=0.7)
        assert len(loc.jobs) == 11 and loc.result.queries == {"cam0": 65}
        assert dump_mcap(tmp_path / f"l_{fmt}.mcap") == dump_mcap(tmp_path / f"l_ref_{fmt}.mcap")
        assert (tmp_path / f"p_{fmt}.txt").read_bytes() == (tmp_path / f"p_ref_{fmt}.txt").read_bytes()


def test_segments_resume_and_change_with_the_segment_length(tmp_path: Path, long_logs: list[Path]) -> None:
    out, rd = tmp_path / "map.mcap", tmp_path / "rd"
    fleet.build_map(long_logs, out, method="thumbnail", run_dir=rd, segment_s=1.0)
    first = out.read_bytes()
    again = fleet.build_map(long_logs, out, method="thumbnail", run_dir=rd, segment_s=1.0, resume=True)
    assert again.counts() == {"skipped": 7} and out.read_bytes() == first
    other = fleet.build_map(long_logs, out, method="thumbnail", run_dir=rd, segment_s=2.0, resume=True)
    assert other.counts() == {"done": 5}  # another segmentation is another configuration
    assert out.read_bytes() == first
    # A run without segments keeps the configuration hash runs before segments had.
    whole = fleet.build_map(long_logs, out, method="thumbnail", run_dir=rd)
    manifest = json.loads((rd / "manifest.json").read_text())
    assert "segment_ns" not in manifest["config"] and whole.counts() == {"done": 3}


def test_segment_without_poses_is_empty_and_a_log_without_any_fails_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "logs"
    half = traversal(0, n=30)
    for fr in half.frames[12:]:  # poses for the first 1.2 s only: later segments map nothing
        fr.world_from_camera = None
    none = traversal(1, n=30)
    for fr in none.frames:
        fr.world_from_camera = None
    good = write_log(src, "ros2-mcap", half, name="half")
    other = write_log(src, "ros2-mcap", traversal(2, n=10), name="other")
    blind = write_log(src, "ros2-mcap", none, name="blind")
    # every frame of "blind" lacks a pose, so the whole log fails, as it fails unsegmented
    code = main(["build-map", str(good), str(blind), str(other), "-o", str(tmp_path / "m.mcap"),
                 "--method", "thumbnail", "--segment", "0.5"])
    err = capsys.readouterr().err
    assert code == fleet.EXIT_PARTIAL, err
    errors = [line for line in err.splitlines() if line.startswith("logloc: error:")]
    assert len(errors) == 1 and "blind.mcap" in errors[0] and "in any of its 6 segments" in errors[0]
    assert "jobs done" in err and "(" + str(blind) + ")" in err
    pipeline.build_map([good, other], tmp_path / "ref.mcap", method="thumbnail")
    assert dump_mcap(tmp_path / "m.mcap") == dump_mcap(tmp_path / "ref.mcap")
    # alone, it is bad input: exit 2, one line, no map
    code = main(["build-map", str(blind), "-o", str(tmp_path / "b.mcap"), "--method", "thumbnail",
                 "--segment", "0.5"])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "b.mcap").exists()
    assert [line for line in err.splitlines() if line.startswith("logloc: error")] == [
        f"logloc: error: build_map: every log failed, nothing written: {blind}: no image has a pose, "
        "so there is nothing to map (in any of its 6 segments)"]


def test_bad_segment_length_is_a_usage_error(tmp_path: Path, logs: list[Path],
                                             capsys: pytest.CaptureFixture[str]) -> None:
    for bad in ("0", "-3", "nan", "inf"):
        code = main(["describe", str(logs[0]), "-o", str(tmp_path / "d.mcap"), "--method", "thumbnail",
                     "--segment", bad])
        err = capsys.readouterr().err
        assert code == 2 and "--segment must be a positive number of seconds" in err, err
    assert not (tmp_path / "d.mcap").exists()
    # 0.7 s of frames in 1 us segments: far too many jobs, refused before any runs
    code = main(["describe", str(logs[0]), "-o", str(tmp_path / "d.mcap"), "--method", "thumbnail",
                 "--segment", "0.000001"])
    err = capsys.readouterr().err
    assert code == 2 and "into 700001 jobs (at most 10000); choose longer segments" in err, err
    assert not (tmp_path / "d.mcap").exists()


def test_localize_workers_load_the_map_once(tmp_path: Path, long_logs: list[Path],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    pipeline.build_map(long_logs[:1], tmp_path / "map.mcap", method="thumbnail")
    loads: list[str] = []
    real = stage_localize.load_map

    def counting(path: str | Path) -> Any:
        loads.append(str(path))
        return real(path)

    monkeypatch.setattr(stage_localize, "load_map", counting)
    s = fleet.localize(long_logs, tmp_path / "map.mcap", tmp_path / "l.mcap", tmp_path / "p.txt",
                       segment_s=0.7, executor=LocalExecutor())
    assert len(s.jobs) == 11
    assert len(loads) == 1  # loaded once up front; the in-process worker uses that one
