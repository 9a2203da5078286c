"""Environment errors end in one line and exit 2 naming the path, with nothing left behind."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from logloc.io import atomic
from tests.hostile.helpers import assert_bad_input, digest, leftovers, run_cli
from tests.logfactory import simple_spec, write_log

ROOT = Path(__file__).resolve().parents[2]
N = 8


@pytest.fixture
def logs(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> dict[str, Path]:
    m = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N), name="map_log")
    q = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N), name="query")
    mp = tmp_path / "in" / "map.mcap"
    assert run_cli(capfd, "build-map", m, "-o", mp, "--method", "thumbnail").code == 0
    return {"map_log": m, "query": q, "map": mp}


def _localize(capfd: pytest.CaptureFixture[str], logs: dict[str, Path], out: Path, poses: Path,
              *extra: str) -> object:
    return run_cli(capfd, "localize", logs["query"], "--map", logs["map"], "-o", out, "--poses", poses, *extra)


def test_output_is_an_existing_folder(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    before = digest(list(logs.values()))
    r = _localize(capfd, logs, out, tmp_path / "poses.txt")
    assert_bad_input(r, str(out), "is a folder")  # type: ignore[arg-type]
    assert not (tmp_path / "poses.txt").exists() and leftovers(out, set()) == []
    r = run_cli(capfd, "build-map", logs["map_log"], "-o", out, "--method", "thumbnail")
    assert_bad_input(r, str(out), "is a folder")
    assert digest(list(logs.values())) == before


def test_parent_is_a_file(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    r = _localize(capfd, logs, tmp_path / "loc.mcap", blocker / "sub" / "poses.txt")
    assert_bad_input(r, str(blocker), "is a file")  # type: ignore[arg-type]
    assert leftovers(tmp_path, {"in", "blocker"}) == []
    r = run_cli(capfd, "describe", logs["query"], "-o", blocker / "d.mcap", "--method", "thumbnail")
    assert_bad_input(r, str(blocker), "is a file")


def test_run_dir_that_is_not_a_folder(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    for rd in (blocker, Path(os.devnull)):
        r = _localize(capfd, logs, tmp_path / "loc.mcap", tmp_path / "poses.txt", "--run-dir", rd)
        assert_bad_input(r, str(rd), "not a folder")  # type: ignore[arg-type]
        assert not (tmp_path / "poses.txt").exists() and not (tmp_path / "loc.mcap").exists()
    assert blocker.read_text() == "x"


def test_file_name_too_long(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    long = tmp_path / ("m" * 300 + ".mcap")
    r = run_cli(capfd, "build-map", logs["map_log"], "-o", long, "--method", "thumbnail")
    assert_bad_input(r, "file name too long")
    assert leftovers(tmp_path, {"in"}) == []


def test_per_camera_tum_names_too_long(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    long_ns = "/" + "c" * 240
    a = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N), name="a")
    b = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N, namespace=long_ns), name="b")
    mp = tmp_path / "in" / "map.mcap"
    assert run_cli(capfd, "build-map", a, b, "-o", mp, "--method", "thumbnail").code == 0
    poses = tmp_path / "poses.txt"
    r = run_cli(capfd, "localize", a, b, "--map", mp, "-o", tmp_path / "loc.mcap", "--poses", poses,
                "--pose-format", "tum")
    assert_bad_input(r, "file name too long")
    assert leftovers(tmp_path, {"in"}) == []  # neither the MCAP nor the other camera's file


def test_poses_equal_to_output(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    same = tmp_path / "same.mcap"
    r = _localize(capfd, logs, same, same)
    assert_bad_input(r, str(same), "two outputs")  # type: ignore[arg-type]
    assert not same.exists()


def test_same_log_twice_is_refused(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    m = logs["map_log"]
    r = run_cli(capfd, "build-map", m, str(m).replace("/in/", "/in/./"), "-o", tmp_path / "x.mcap",
                "--method", "thumbnail")
    assert_bad_input(r, "given twice")
    assert not (tmp_path / "x.mcap").exists()
    r = run_cli(capfd, "build-map", m, m, "-o", tmp_path / "x.mcap", "--method", "thumbnail", "--run-dir",
                tmp_path / "run")
    assert r.code == 2 and "twice" in r.err


@pytest.mark.parametrize("flag", [("--every-n", "0"), ("--every-n", "-3"), ("--min-distance", "nan"),
                                  ("--min-distance", "-1"), ("--min-distance", "inf")])
def test_bad_numbers(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str],
                     flag: tuple[str, str]) -> None:
    r = run_cli(capfd, "build-map", logs["map_log"], "-o", tmp_path / "x.mcap", "--method", "thumbnail", *flag)
    assert_bad_input(r, flag[0])
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("text", ["just a string\n", "- a\n- list\n", "rosbag2_bagfile_information: 3\n",
                                  "rosbag2_bagfile_information:\n  relative_file_paths: nope\n", ": : :\n"])
def test_rosbag2_metadata_not_a_mapping(tmp_path: Path, capfd: pytest.CaptureFixture[str], text: str) -> None:
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_text(text)
    r = run_cli(capfd, "info", folder)
    assert_bad_input(r, str(folder / "metadata.yaml"))


def test_rosbag2_listed_file_missing(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    folder = write_log(tmp_path, "rosbag2-db3", simple_spec(3))
    for f in folder.glob("*.db3"):
        f.unlink()
    r = run_cli(capfd, "info", folder)
    assert_bad_input(r, "is missing", "metadata.yaml")


def test_stale_part_of_a_killed_run_is_removed(tmp_path: Path, logs: dict[str, Path],
                                              capfd: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "map2.mcap"
    stale = tmp_path / f".{out.name}.k1ll3d00.part"
    stale.write_bytes(b"half a map")
    other = tmp_path / ".other.mcap.abcdefgh.part"
    other.write_bytes(b"not ours")
    assert run_cli(capfd, "build-map", logs["map_log"], "-o", out, "--method", "thumbnail").code == 0
    assert not stale.exists() and other.exists() and out.exists()


def test_a_part_still_being_written_is_kept(tmp_path: Path) -> None:
    out = tmp_path / "x.txt"
    with atomic.atomic_path(out) as first:
        first.write_text("still writing")
        with atomic.atomic_path(tmp_path / "x.txt") as second:  # a second run of the same output
            second.write_text("done")
        assert first.exists()  # locked by its live writer: not taken for stale
    assert out.read_text() == "still writing"


def _two_outputs_second_fails(folder: Path) -> None:
    with atomic.output_group():
        with atomic.atomic_path(folder / "a.mcap") as a:
            a.write_text("complete")
        with atomic.atomic_path(folder / "b.txt") as b:
            b.write_text("half")
            raise OSError(errno.ENOSPC, "disk full")


def test_group_renames_nothing_when_one_output_fails(tmp_path: Path) -> None:
    with pytest.raises(OSError, match="disk") as info:
        _two_outputs_second_fails(tmp_path)
    assert info.value.filename == str(tmp_path / "b.txt")  # the failed write is named
    assert leftovers(tmp_path, set()) == []


@contextlib.contextmanager
def _small_disk(path: Path, size: str) -> Iterator[Path]:
    path.mkdir(parents=True, exist_ok=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                      capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _logloc(*argv: str | Path, user: bool = False, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "logloc", "-q", *map(str, argv)]
    if user:
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd, timeout=300)


def _one_line(p: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in p.stderr, (n, p.stderr)


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("mount") is None, reason="needs root for a tmpfs")
def test_disk_full_during_build_map_and_localize(tmp_path: Path, logs: dict[str, Path]) -> None:
    with _small_disk(tmp_path / "disk", "24k") as disk:
        before = digest(list(logs.values()))
        big = write_log(tmp_path / "big", "ros2-mcap", simple_spec(60), name="big")
        p = _logloc("build-map", big, "-o", disk / "map.mcap", "--method", "thumbnail")
        _one_line(p, str(disk / "map.mcap"), "no space left")
        assert leftovers(disk, set()) == []
        st = os.statvfs(disk)
        (disk / "filler").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - 6000))  # leave ~6 kB
        p = _logloc("localize", big, "--map", logs["map"], "-o", disk / "loc.mcap", "--poses", disk / "p.txt")
        _one_line(p, "no space left")
        assert leftovers(disk, {"filler"}) == []  # neither the MCAP nor the pose file
        (disk / "filler").unlink()
        p = _logloc("build-map", big, "-o", disk / "map.mcap", "--method", "thumbnail", "--run-dir", tmp_path / "run")
        assert p.returncode in (2, 3) and "Traceback" not in p.stderr and "no space left" in p.stderr, p.stderr
        assert leftovers(disk, set()) == []
        p = _logloc("synth", disk / "synth", "--frames", "30")
        _one_line(p, "no space left")
        assert not (disk / "synth").exists()  # no log of the set, complete or half, nor its folder
        assert digest(list(logs.values())) == before


def _user_can_run_logloc() -> bool:
    """The unprivileged user must reach this checkout and its venv (a clone in a 0700 folder,
    as ``mktemp -d`` makes, is out of its reach: then the case cannot be set up here)."""
    probe = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", sys.executable, "-c", "import logloc"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(probe, capture_output=True, env=env, cwd="/", timeout=60).returncode == 0


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None, reason="needs root to drop to a user")
def test_unwritable_folder_as_a_user() -> None:
    if not _user_can_run_logloc():
        pytest.skip("an unprivileged user cannot read this checkout or its venv")
    base = Path(tempfile.mkdtemp(prefix="logloc-perm-"))
    try:
        base.chmod(0o755)
        log = write_log(base / "in", "ros2-mcap", simple_spec(N), name="log")
        (base / "in").chmod(0o755)
        locked = base / "locked"
        locked.mkdir(mode=0o755)  # owned by root: the user cannot write here
        p = _logloc("build-map", log, "-o", locked / "map.mcap", "--method", "thumbnail", user=True, cwd=base)
        _one_line(p, str(locked), "not writable")
        p = _logloc("build-map", log, "-o", locked / "new" / "map.mcap", "--method", "thumbnail", user=True, cwd=base)
        _one_line(p, str(locked), "not writable")
        assert leftovers(locked, set()) == []
    finally:
        shutil.rmtree(base, ignore_errors=True)


def test_part_folder_of_a_killed_single_process_run_is_removed(tmp_path: Path, logs: dict[str, Path],
                                                              capfd: pytest.CaptureFixture[str]) -> None:
    """A single-process run writes its parts to '.<output>.<rand>.run/' beside the output; a
    SIGKILL leaves it, and the next run of the same output removes it (not a live one's)."""
    import fcntl
    import os

    out = tmp_path / "map3.mcap"
    stale = tmp_path / f".{out.name}.k1ll3d00.run"
    stale.mkdir()
    (stale / ".lock").write_text("")
    (stale / "part.mcap").write_bytes(b"half a part")
    live = tmp_path / f".{out.name}.l1ve0000.run"
    live.mkdir()
    fd = os.open(live / ".lock", os.O_CREAT | os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert run_cli(capfd, "build-map", logs["map_log"], "-o", out, "--method", "thumbnail").code == 0
        assert not stale.exists() and live.exists() and out.exists()
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(f".{out.name}")) == [live.name]
    finally:
        os.close(fd)
