"""Shared pieces of the hostile suite: hostile logs written by the real writers, and a CLI
runner that checks the contract every case must keep (exit code, one line, no traceback)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import pytest

from logloc.cli import main
from tests.logfactory import FrameSpec, LogSpec, simple_spec

GARBAGE = b"\xff\xd8\xff\xe0 this is not a jpeg at all " * 4


@dataclass
class Run:
    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


def run_cli(capfd: pytest.CaptureFixture[str], *argv: str | Path) -> Run:
    """Run ``logloc -q ARGV`` in process; both Python and C-level output are captured."""
    capfd.readouterr()
    code = main(["-q", *map(str, argv)])
    out, err = capfd.readouterr()
    assert "Traceback" not in err, err
    return Run(code, out, err)


def assert_bad_input(run: Run, *needles: str) -> None:
    """Exit 2 with exactly one stderr line that says each needle (a path, the problem)."""
    assert run.code == 2, (run.code, run.err)
    assert len(run.err_lines) == 1, run.err
    for n in needles:
        assert n in run.err, (n, run.err)


def digest(paths: list[Path]) -> dict[str, str]:
    """sha256 of every file under the given paths: inputs must come out unchanged."""
    out: dict[str, str] = {}
    for p in paths:
        files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
        for f in files:
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def leftovers(folder: Path, keep: set[str]) -> list[str]:
    """Names in ``folder`` other than ``keep`` (half outputs, temporaries)."""
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def spec_with(n: int, bad: dict[int, bytes], **kw: object) -> LogSpec:
    """``simple_spec(n)`` with frame i's image message bytes replaced by ``bad[i]``."""
    spec = simple_spec(n, **kw)  # type: ignore[arg-type]
    spec.frames = [FrameSpec(f.stamp_ns, f.image, f.world_from_camera, payload=bad.get(i))
                   for i, f in enumerate(spec.frames)]
    return spec
