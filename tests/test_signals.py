"""SIGTERM ends a run as Ctrl-C does: one line, exit 143 (130 for SIGINT), nothing half-written,
a fleet run folder that --resume completes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from logloc.cli import EXIT_SIGINT, EXIT_SIGTERM

# about 8 s on a quiet 2-core AMD EPYC: the mid-run signals (3 s) must land before it ends
# on a faster machine too
SYNTH = ["--frames", "200", "--width", "48", "--height", "36", "--conditions", "night"]


def _logloc(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "logloc", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _stop(proc: subprocess.Popen[str], sig: int, after_s: float) -> tuple[int, str]:
    time.sleep(after_s)
    assert proc.poll() is None, "the run ended before the signal: make it longer"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


@pytest.mark.parametrize(("sig", "code", "line", "after_s"), [
    (signal.SIGTERM, EXIT_SIGTERM, "logloc: terminated (SIGTERM)", 1.0),  # while starting up (loading)
    (signal.SIGTERM, EXIT_SIGTERM, "logloc: terminated (SIGTERM)", 3.0),  # mid-run
    (signal.SIGINT, EXIT_SIGINT, "logloc: interrupted", 3.0),
])
def test_a_signal_ends_synth_with_one_line_and_nothing_written(tmp_path: Path, sig: int, code: int, line: str,
                                                               after_s: float) -> None:
    out = tmp_path / "logs"
    code_got, err = _stop(_logloc("synth", str(out), *SYNTH), sig, after_s)
    assert code_got == code, err
    assert err.strip().splitlines() == [line]
    # synth writes its logs as a group: none appears until all are complete, no temporary stays
    assert not out.exists() or not list(out.iterdir())


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("sig") / "logs"
    subprocess.run([sys.executable, "-m", "logloc", "-q", "synth", str(out), *SYNTH], check=True,
                   capture_output=True)
    return sorted(out.glob("*.mcap"))


@pytest.mark.slow
def test_sigterm_leaves_a_fleet_run_folder_that_resume_completes(tmp_path: Path, logs: list[Path]) -> None:
    out, rd = tmp_path / "desc.mcap", tmp_path / "run"
    argv = ["describe", *map(str, logs), "-o", str(out), "--method", "thumbnail", "--run-dir", str(rd),
            "--segment", "8"]
    proc = _logloc(*argv)
    deadline = time.monotonic() + 120
    done = 0
    while time.monotonic() < deadline and proc.poll() is None:  # wait for a few finished jobs
        try:
            jobs = json.loads((rd / "manifest.json").read_text())["jobs"].values()
            done = sum(j["status"] == "done" for j in jobs)
        except (OSError, ValueError, KeyError):
            done = 0
        if done >= 3:
            break
        time.sleep(0.05)
    code, err = _stop(proc, signal.SIGTERM, 0.0)
    assert code == EXIT_SIGTERM, err
    assert err.strip().splitlines()[-1] == "logloc: terminated (SIGTERM)" and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".desc.mcap.*"))
    resumed = subprocess.run([sys.executable, "-m", "logloc", *argv, "--resume"], capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    skipped = int(resumed.stderr.split(" resumed")[0].rsplit(" ", 1)[1])
    assert skipped >= done >= 3 and out.exists()  # the jobs finished before the signal are not redone


def test_a_fleet_run_keeps_the_callers_sigterm_handler(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                       logs: list[Path]) -> None:
    """ray.init installs its own SIGTERM handler (sys.exit); the fleet puts the caller's back."""
    from logloc import fleet
    from logloc.distributed.local import LocalExecutor
    from logloc.fleet import run as fleet_run

    def like_ray_init(executor: object, address: object) -> tuple[LocalExecutor, bool]:
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(signum))
        return LocalExecutor(), True

    seen: list[object] = []
    mine = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(fleet_run, "resolve_executor", like_ray_init)
    fleet.describe(logs[:1], tmp_path / "d.mcap", method="thumbnail",
                   progress=lambda done, total=None: seen.append(signal.getsignal(signal.SIGTERM)))
    assert seen and all(h is mine for h in seen)
