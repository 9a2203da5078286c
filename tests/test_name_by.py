"""Several robots, one camera name: collisions refused, --name-by log names, per-log results."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from logloc.cli import main
from logloc.io.mcap_logloc import read_localizations
from logloc.io.posefile import log_ids, read_poses
from logloc.pipeline import build_map, evaluate
from logloc.report import write_report
from tests.logfactory import write_log
from tests.test_cameramap import T0, _spec


def test_log_ids_are_unique_for_same_stem_logs_in_different_folders(tmp_path: Path) -> None:
    ids = log_ids(["fleet/robotA/run.mcap", "fleet/robotB/run.mcap", "other/q 1.bag"])
    assert ids["fleet/robotA/run.mcap"] == "robotA_run" and ids["fleet/robotB/run.mcap"] == "robotB_run"
    assert ids["other/q 1.bag"] == "q_1"  # one name segment, no whitespace
    assert ids[str(Path("fleet/robotA/run.mcap").resolve())] == "robotA_run"  # resolved paths too
    deep = log_ids(["a/x/run.mcap", "b/x/run.mcap"])
    assert len(set(deep.values())) == 2


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Robots A and B, camera cam0 on both, recording at the same instants on other routes."""
    tmp = tmp_path_factory.mktemp("fleet")
    maps = [write_log(tmp / "maps", "ros2-mcap", _spec("/cam0", range(6), t0=T0 + 10**12), name="map_a"),
            write_log(tmp / "maps", "ros2-mcap", _spec("/cam0", range(50, 56), y_m=100.0, t0=T0 + 2 * 10**12), name="map_b")]
    build_map(maps, tmp / "map.mcap", method="thumbnail")
    a = write_log(tmp / "robotA", "ros2-mcap", _spec("/cam0", range(6)), name="run")
    b = write_log(tmp / "robotB", "ros1-bag", _spec("/cam0", range(50, 56), y_m=100.0), name="run")
    return {"map": tmp / "map.mcap", "a": a, "b": b, "dir": tmp}


def _localize(fleet: dict[str, Path], out: Path, *extra: str) -> int:
    return main(["-q", "localize", str(fleet["a"]), str(fleet["b"]), "--map", str(fleet["map"]),
                 "-o", str(out / "loc.mcap"), "--poses", str(out / "poses.txt"), *extra])


def test_colliding_names_are_refused_in_one_line(fleet: dict[str, Path], tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert _localize(fleet, tmp_path) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pose-file names would collide; give --name-by log" in err[0]
    assert str(fleet["a"]) in err[0] and str(fleet["b"]) in err[0]
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_colliding_names_across_fleet_jobs_are_refused(fleet: dict[str, Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Each log is its own job there, so only the merge sees both robots' names."""
    out = tmp_path / "out"
    out.mkdir()
    assert _localize(fleet, out, "--executor", "local", "--run-dir", str(tmp_path / "run")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pose-file names would collide; give --name-by log" in err[0], err
    assert not list(out.iterdir())  # neither pose file nor localized log left behind


def test_kapture_in_a_fleet_run_equals_the_single_process_one(fleet: dict[str, Path], tmp_path: Path) -> None:
    pytest.importorskip("kapture")
    one, many = tmp_path / "one", tmp_path / "many"
    one.mkdir()
    many.mkdir()
    assert _localize(fleet, one, "--name-by", "log", "--pose-format", "kapture") == 0
    assert _localize(fleet, many, "--name-by", "log", "--pose-format", "kapture",
                     "--executor", "local", "--run-dir", str(tmp_path / "run")) == 0
    a, b = read_poses(one / "poses.txt"), read_poses(many / "poses.txt")
    assert sorted(e.name for e in a) == sorted(e.name for e in b) and len(a) == 12


def test_name_by_log_localizes_and_evaluates_each_robot(fleet: dict[str, Path], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert _localize(fleet, tmp_path, "--name-by", "log") == 0
    names = {e.name for e in read_poses(tmp_path / "poses.txt")}
    assert len(names) == 12
    assert {n.rsplit("/", 1)[0] for n in names} == {"robotA_run/cam0", "robotB_run/cam0"}
    # each robot's channels apart, and the localized log keys them as the pose file does
    assert set(read_localizations([tmp_path / "loc.mcap"])) == names
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "poses.txt"), "--gt", str(fleet["a"]), "--gt", str(fleet["b"]),
                 "--localized", str(tmp_path / "loc.mcap"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    overall = out["groups"][-1]
    assert overall["queries"] == 12 and overall["0.25m_2deg"] == 1.0 and overall["recall@1"] == 1.0
    assert [(g["log"], g["queries"], g["0.25m_2deg"]) for g in out["per_log"]] == [
        ("robotA_run", 6, 1.0), ("robotB_run", 6, 1.0), ("all", 12, 1.0)]
    # read as camera names, nothing matches: the detection is what makes it score
    assert evaluate(tmp_path / "poses.txt", [fleet["a"], fleet["b"]], name_by="camera")["localized"][-1] == 0


def test_name_by_log_in_the_report(fleet: dict[str, Path], tmp_path: Path) -> None:
    assert _localize(fleet, tmp_path, "--name-by", "log") == 0
    summary = write_report([tmp_path / "poses.txt"], [fleet["a"], fleet["b"]], fleet["map"], tmp_path / "rep",
                           localized=[tmp_path / "loc.mcap"], worst=0)
    data = json.loads((tmp_path / "rep" / "report.json").read_text())
    run = data["runs"][0]
    assert run["evaluation"]["groups"][-1]["0.25m_2deg"] == 1.0
    assert [g["log"] for g in run["per_log"]] == ["robotA_run", "robotB_run", "all"]
    page = summary.path.read_text()
    assert "Results per query log" in page and "<td>robotB_run</td>" in page


def test_name_by_log_as_kapture_keeps_robots_apart(fleet: dict[str, Path], tmp_path: Path) -> None:
    kapture_csv = pytest.importorskip("kapture.io.csv")
    assert _localize(fleet, tmp_path, "--name-by", "log", "--pose-format", "kapture") == 0
    kd = kapture_csv.kapture_from_dir(str(tmp_path / "poses.txt"))
    assert set(kd.sensors) == {"robotA_run/cam0", "robotB_run/cam0"}
    assert len(kd.trajectories.key_pairs()) == 12  # same stamps, two devices
    assert evaluate(tmp_path / "poses.txt", [fleet["a"], fleet["b"]])["0.25m_2deg"][-1] == 1.0


def test_fleet_run_names_by_log_alike(fleet: dict[str, Path], tmp_path: Path) -> None:
    """One job per log: the ids still come from all the query logs, and the merged log keeps its mark."""
    assert _localize(fleet, tmp_path, "--name-by", "log", "--executor", "local") == 0
    names = {e.name for e in read_poses(tmp_path / "poses.txt")}
    assert {n.rsplit("/", 1)[0] for n in names} == {"robotA_run/cam0", "robotB_run/cam0"} and len(names) == 12
    assert set(read_localizations([tmp_path / "loc.mcap"])) == names


def test_name_by_log_as_tum_writes_a_file_per_robot_camera(fleet: dict[str, Path], tmp_path: Path) -> None:
    """evo reads one trajectory per file: one per robot and camera, evaluated back by logloc."""
    assert _localize(fleet, tmp_path, "--name-by", "log", "--pose-format", "tum") == 0
    files = sorted(p.name for p in tmp_path.glob("poses.*.txt"))
    assert files == ["poses.robotA_run_cam0.txt", "poses.robotB_run_cam0.txt"]
    assert all(len(p.read_text().splitlines()) == 6 for p in tmp_path.glob("poses.*.txt"))
    table = evaluate(tmp_path / "poses.txt", [fleet["a"], fleet["b"]], by=("log",))
    assert table["0.25m_2deg"].to_list() == [1.0, 1.0, 1.0] and table["queries"][-1] == 12


def test_two_images_of_one_log_within_a_microsecond_are_refused(fleet: dict[str, Path], tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """One log, one camera, two images 400 ns apart: one pose-file name. Single process and a
    fleet whose time segments split the pair each refuse it in one line naming the log."""
    spec = _spec("/cam0", range(6), t0=T0 + 500)  # segments cut at T0 + 500 + k s
    t = T0 + 10**9 + 300  # the pair straddles the first cut, within one microsecond
    spec.frames[2] = replace(spec.frames[2], stamp_ns=t)
    spec.frames[3] = replace(spec.frames[3], stamp_ns=t + 400)
    spec.frames[4:] = [replace(f, stamp_ns=T0 + 2 * 10**9 + i * 10**8) for i, f in enumerate(spec.frames[4:])]
    log = write_log(tmp_path / "in", "ros2-mcap", spec, name="fast")
    for extra in ([], ["--executor", "local", "--run-dir", str(tmp_path / "run"), "--segment", "1"]):
        out = tmp_path / f"out{len(extra)}"
        out.mkdir()
        code = main(["-q", "localize", str(log), "--map", str(fleet["map"]), "-o", str(out / "loc.mcap"),
                     "--poses", str(out / "poses.txt"), *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and "pose-file names would collide" in err[0], err
        assert str(log) in err[0] and "within one microsecond" in err[0], err
        assert "different logs" not in err[0] and not list(out.iterdir())
