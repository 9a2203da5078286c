"""Outputs that are not regular files, and arguments that must agree with their inputs.

A character device (``/dev/null``) or a FIFO given as an output is written by streaming,
never replaced by a rename; a FIFO no one reads is refused in one line, not waited on."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest

from tests.hostile.helpers import assert_bad_input, digest, leftovers, run_cli
from tests.logfactory import simple_spec, write_log

N = 8


@pytest.fixture
def logs(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> dict[str, Path]:
    m = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N), name="map_log")
    q = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N), name="query")
    mp = tmp_path / "in" / "map.mcap"
    assert run_cli(capfd, "build-map", m, "-o", mp, "--method", "thumbnail").code == 0
    return {"map_log": m, "query": q, "map": mp}


def _char_device_still(path: str) -> None:
    assert stat.S_ISCHR(os.stat(path).st_mode), f"{path} is no longer a character device"


def _read_fifo(path: Path, got: list[bytes], stop: threading.Event) -> None:
    """A reader that holds the FIFO open from the start (so a writer finds it) and keeps what
    arrives until the writer closes."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        wrote = False
        while not stop.is_set():
            try:
                chunk = os.read(fd, 1 << 16)
            except BlockingIOError:
                stop.wait(0.01)
                continue
            if chunk:
                got.append(chunk)
                wrote = True
            elif wrote:
                return  # the writer closed after writing
            else:
                stop.wait(0.01)
    finally:
        os.close(fd)


def test_poses_to_dev_null_streams_into_it(tmp_path: Path, logs: dict[str, Path],
                                           capfd: pytest.CaptureFixture[str]) -> None:
    _char_device_still(os.devnull)
    out = tmp_path / "loc.mcap"
    for fmt in ("vl", "tum"):
        r = run_cli(capfd, "localize", logs["query"], "--map", logs["map"], "-o", out, "--poses", os.devnull,
                    "--pose-format", fmt)
        assert r.code == 0, r.err
        _char_device_still(os.devnull)
        assert out.is_file()
        out.unlink()
    assert not any(p.name.startswith(".null") for p in Path(os.devnull).parent.iterdir())


@pytest.mark.parametrize("command", ["describe", "build-map"])
def test_mcap_output_to_dev_null(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str],
                                 command: str) -> None:
    before = digest(list(logs.values()))
    r = run_cli(capfd, command, logs["query"], "-o", os.devnull, "--method", "thumbnail")
    assert r.code == 0, r.err
    _char_device_still(os.devnull)
    assert digest(list(logs.values())) == before


def test_fifo_with_a_reader_gets_the_poses(tmp_path: Path, logs: dict[str, Path],
                                           capfd: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "poses.fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []
    stop = threading.Event()
    reader = threading.Thread(target=_read_fifo, args=(fifo, got, stop), daemon=True)
    reader.start()
    try:
        r = run_cli(capfd, "localize", logs["query"], "--map", logs["map"], "-o", tmp_path / "loc.mcap",
                    "--poses", fifo)
        assert r.code == 0, r.err
        reader.join(30)
    finally:
        stop.set()
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    lines = b"".join(got).decode().splitlines()
    assert len(lines) == N and all(line.startswith("cam0/") for line in lines)


def test_fifo_without_a_reader_is_refused_not_waited_on(tmp_path: Path, logs: dict[str, Path],
                                                        capfd: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "poses.fifo"
    os.mkfifo(fifo)
    r = run_cli(capfd, "localize", logs["query"], "--map", logs["map"], "-o", tmp_path / "loc.mcap",
                "--poses", fifo)
    assert_bad_input(r, str(fifo), "no process is reading")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert leftovers(tmp_path, {"in", "poses.fifo"}) == []  # no MCAP without its pose file


def test_socket_output_is_refused(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str]) -> None:
    import socket

    where = tmp_path / "s.sock"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(where))
        r = run_cli(capfd, "describe", logs["query"], "-o", where, "--method", "thumbnail")
        assert_bad_input(r, str(where), "is a socket")
        assert stat.S_ISSOCK(os.stat(where).st_mode)


@pytest.mark.parametrize("method", ["densevlad", "hybrid", "netvlad"])
def test_describe_method_must_be_the_maps(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str],
                                          method: str) -> None:
    out = tmp_path / "d.mcap"
    r = run_cli(capfd, "describe", logs["query"], "-o", out, "--method", method, "--map", logs["map"])
    assert_bad_input(r, str(logs["map"]), "'thumbnail'", f"'{method}'")
    assert not out.exists()


def test_describe_with_the_maps_method_or_none(tmp_path: Path, logs: dict[str, Path],
                                              capfd: pytest.CaptureFixture[str]) -> None:
    from logloc.io.log import open_log

    for extra in ([], ["--method", "thumbnail"]):
        out = tmp_path / f"d{len(extra)}.mcap"
        r = run_cli(capfd, "describe", logs["query"], "-o", out, "--map", logs["map"], *extra)
        assert r.code == 0, r.err
        assert "thumbnail@" in r.out
        with open_log(out) as lg:
            assert [t.topic for t in lg.topics() if t.topic.endswith("/descriptor")] == ["/cam0/logloc/descriptor"]


@pytest.mark.parametrize("namespace", ["/cam 0", "/robot/front\tcam", "/cam0 "])
@pytest.mark.parametrize("fmt", ["vl", "tum", "kapture"])
def test_camera_name_with_whitespace_names_the_log(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                                   namespace: str, fmt: str) -> None:
    q = write_log(tmp_path / "in", "ros2-mcap", simple_spec(N, namespace=namespace), name="spaced")
    mp = tmp_path / "in" / "map.mcap"
    r = run_cli(capfd, "build-map", q, "-o", mp, "--method", "thumbnail")
    assert r.code == 0, r.err  # a map keeps any camera name; only a pose file line cannot
    r = run_cli(capfd, "localize", q, "--map", mp, "-o", tmp_path / "loc.mcap", "--poses", tmp_path / "p.txt",
                "--pose-format", fmt)
    assert_bad_input(r, str(q), repr(f"{namespace}/image_raw/compressed"), "whitespace")
    assert leftovers(tmp_path, {"in"}) == []


@pytest.mark.parametrize("extra", [("--method", "thumbnail", "--method-opt", "patch=4"),
                                   ("--method", "thumbnail", "--method-opt", "width=16"),
                                   ("--method", "thumbnail", "--weights", "other.pt")])
def test_describe_options_must_be_the_maps(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str],
                                           extra: tuple[str, ...]) -> None:
    out = tmp_path / "d.mcap"
    r = run_cli(capfd, "describe", logs["query"], "-o", out, "--map", logs["map"], *extra)
    key = extra[-1].split("=")[0] if "=" in extra[-1] else "weights"
    assert_bad_input(r, str(logs["map"]), f"{key}=")
    assert not out.exists()


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/full", "/dev/tty"])
def test_other_character_devices(tmp_path: Path, logs: dict[str, Path], capfd: pytest.CaptureFixture[str],
                                 device: str) -> None:
    """A device that takes the bytes (/dev/zero), one that is full (/dev/full), one that cannot be
    opened here (/dev/tty without a terminal): streamed, or one line; never replaced."""
    if not os.path.exists(device):
        pytest.skip(f"no {device} here")
    try:
        os.close(os.open(device, os.O_WRONLY | os.O_NONBLOCK))
        opens = True
    except OSError:
        opens = False
    out = tmp_path / "loc.mcap"
    r = run_cli(capfd, "localize", logs["query"], "--map", logs["map"], "-o", out, "--poses", device)
    _char_device_still(device)
    if device == "/dev/zero" or (device == "/dev/tty" and opens):
        assert r.code == 0, r.err
    else:
        assert_bad_input(r, device)
        assert not out.exists()  # the MCAP waits for its pose file


def test_fifo_given_as_an_input_never_hangs(tmp_path: Path, logs: dict[str, Path],
                                            capfd: pytest.CaptureFixture[str]) -> None:
    """A FIFO nobody writes to, given where a log, a map or a pose file belongs: one line each
    (a log or a map is read by seeking; a pose file reads as empty), no wait for a writer."""
    fifo = tmp_path / "in.fifo"
    os.mkfifo(fifo)
    r = run_cli(capfd, "info", fifo)
    assert_bad_input(r, str(fifo), "FIFO")
    r = run_cli(capfd, "build-map", fifo, "-o", tmp_path / "m.mcap", "--method", "thumbnail")
    assert_bad_input(r, str(fifo), "FIFO")
    r = run_cli(capfd, "localize", logs["query"], "--map", fifo, "-o", tmp_path / "l.mcap", "--poses", tmp_path / "p.txt")
    assert_bad_input(r, str(fifo))
    r = run_cli(capfd, "evaluate", fifo, "--gt", logs["query"])
    assert r.code == 2 and str(fifo) in r.err, r.err
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and leftovers(tmp_path, {"in", "in.fifo"}) == []
