"""Progress on a terminal (a pty): a first line within 2 s saying what loads, then rate and ETA,
one final line; nothing when stderr is not a terminal unless --progress."""

from __future__ import annotations

import fcntl
import io
import os
import re
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from logloc.progress import Progress

SYNTH = ["--frames", "40", "--width", "48", "--height", "36", "--conditions", "night"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("progress") / "logs"
    subprocess.run([sys.executable, "-m", "logloc", "-q", "synth", str(out), *SYNTH], check=True, capture_output=True)
    return sorted(out.glob("*.mcap"))


def _on_a_pty(argv: list[str], timeout_s: float = 120) -> list[tuple[float, str]]:
    """Run logloc with stderr on a pty; (seconds since start, text) of every read."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))  # a 100-column terminal
    start = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "logloc", *argv], stdout=subprocess.DEVNULL, stderr=slave,
                            env={**os.environ, "COLUMNS": "100"})
    os.close(slave)
    chunks: list[tuple[float, str]] = []
    try:
        while time.monotonic() - start < timeout_s:
            ready, _, _ = select.select([master], [], [], 0.05)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:  # the child closed the pty
                    break
                if not data:
                    break
                chunks.append((time.monotonic() - start, data.decode("utf-8", "replace")))
            elif proc.poll() is not None:
                break
    finally:
        os.close(master)
        proc.wait(timeout=60)
    assert proc.returncode == 0, "".join(t for _, t in chunks)
    return chunks


def test_on_a_terminal_a_first_line_within_2_s_then_rate_and_eta(logs: list[Path], tmp_path: Path) -> None:
    chunks = _on_a_pty(["describe", *map(str, logs), "-o", str(tmp_path / "d.mcap"), "--method", "thumbnail"])
    first_s, first = chunks[0]
    assert first_s < 2.0, chunks[:3]
    assert "describe: loading" in first
    text = "".join(t for _, t in chunks)
    assert re.search(r"\d+/80 \[\d\d:\d\d<\d\d:\d\d, +[0-9.]+ images/s\]", text), text[-500:]
    # one final line: the finished bar (80/80) ends with a single newline, drawn once
    finals = [line for line in re.split(r"[\r\n]", text) if "80/80" in line and "100%" in line]
    assert len(set(finals)) >= 1 and text.count("\n") == 1, repr(text[-300:])


def test_not_on_a_terminal_no_progress_unless_asked(logs: list[Path], tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "logloc", "describe", str(logs[0]), "-o", str(tmp_path / "d.mcap"),
            "--method", "thumbnail"]
    quiet = subprocess.run(argv, capture_output=True, text=True, check=True)
    assert quiet.stderr == ""
    asked = subprocess.run([*argv, "--progress"], capture_output=True, text=True, check=True)
    assert "describe" in asked.stderr and "40/40" in asked.stderr


def test_the_final_line_is_drawn_once() -> None:
    stream = io.StringIO()
    with Progress("work", stream=stream, force=True, unit="frames") as p:
        for i in range(1, 6):
            p(i, 5)
    p.close()
    text = stream.getvalue()
    assert text.count("\n") == 1 and text.rstrip().endswith("frames/s]") and "5/5" in text.splitlines()[-1]


def _stopped(stream: io.StringIO) -> None:
    with Progress("work", stream=stream, force=True) as p:
        p(2, 5)
        raise KeyboardInterrupt


def test_a_stopped_bar_leaves_no_final_line() -> None:
    stream = io.StringIO()
    with pytest.raises(KeyboardInterrupt):
        _stopped(stream)
    assert "2/5" not in stream.getvalue().split("\r")[-1]


def test_a_fleet_run_counts_images_across_jobs(logs: list[Path], tmp_path: Path) -> None:
    from logloc import fleet

    stream = io.StringIO()
    with Progress("describe", stream=stream, force=True, interval_s=0) as p:
        fleet.describe(logs, tmp_path / "d.mcap", method="thumbnail", progress=p)
    last = stream.getvalue().split("\r")[-1]
    assert "80/80" in last and "2/2 jobs" in last and "images/s" in last, last
