"""--pose-format kapture with nanosecond stamps and rigs.txt, loaded by kapture itself: the
T265 bag (rig from --rig) against kapture's own export of it, a synthetic run (rig from
/tf_static); one spelling of conditions across formats."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from logloc.cli import main
from logloc.evaluation.ground_truth import log_condition
from logloc.io.kapture_rig import read_rig_file
from logloc.io.log import open_log
from logloc.synth.traversal import BASE_FROM_CAMERA

kapture = pytest.importorskip("kapture")
from kapture.io.csv import kapture_from_dir  # noqa: E402

T265 = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "t265"
BAG = T265 / "trimmed_locoffice.bag"
KAPTURE_EXPORT = T265 / "ros_kapture" / "sensors"
SENSOR_NAMES = {"cam001": "fisheye1", "cam002": "fisheye2"}  # kapture's ids -> logloc's camera names


def _rows(path: Path) -> list[list[str]]:
    return [[f.strip() for f in line.split(",")] for line in path.read_text().splitlines()
            if line.strip() and not line.startswith("#")]


@pytest.mark.skipif(not BAG.exists(), reason="needs ../shared/data/t265")
def test_t265_export_has_kaptures_stamps_and_rig(tmp_path: Path) -> None:
    rig_in = tmp_path / "rig.txt"
    rig_in.write_text("".join(", ".join([r[0], SENSOR_NAMES[r[1]], *r[2:]]) + "\n"
                              for r in _rows(KAPTURE_EXPORT / "rigs.txt")))
    assert main(["-q", "build-map", str(BAG), "-o", str(tmp_path / "map.mcap"), "--method", "thumbnail"]) == 0
    folder = tmp_path / "k"
    assert main(["-q", "localize", str(BAG), "--map", str(tmp_path / "map.mcap"), "-o", str(tmp_path / "loc.mcap"),
                 "--poses", str(folder), "--pose-format", "kapture", "--rig", str(rig_in)]) == 0
    # the record stamps are the images' header stamps in ns: those of kapture's own export
    theirs = {(int(r[0]), SENSOR_NAMES[r[1]]) for r in _rows(KAPTURE_EXPORT / "records_camera.txt")}
    ours = {(int(r[0]), r[1]) for r in _rows(folder / "sensors" / "records_camera.txt")}
    assert ours == theirs
    # rigs.txt: kapture's numbers, our camera names
    want = {(r[0], SENSOR_NAMES[r[1]]): [float(x) for x in r[2:]] for r in _rows(KAPTURE_EXPORT / "rigs.txt")}
    got = {(r[0], r[1]): [float(x) for x in r[2:]] for r in _rows(folder / "sensors" / "rigs.txt")}
    assert set(got) == set(want) and all(np.allclose(got[k], want[k]) for k in want)
    kd = kapture_from_dir(str(folder))
    assert set(kd.rigs) == {"t265"} and set(kd.rigs["t265"]) == {"fisheye1", "fisheye2"}
    assert np.allclose(kd.rigs["t265", "fisheye1"].t.ravel(), [0.032, 0, 0])
    assert len(list(kapture.flatten(kd.records_camera))) == 6 == len(list(kapture.flatten(kd.trajectories)))
    assert {t for t, _, _ in kapture.flatten(kd.records_camera)} == {t for t, _ in theirs}


def test_a_rig_file_naming_another_camera_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "rig.txt"
    bad.write_text("r, cam0, 1, 0, 0, 0, 0, 0\n")
    with pytest.raises(Exception, match=r"rig.txt:1: expected"):
        read_rig_file(bad)


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("ksynth")
    for fmt in ("ros2", "ros1"):
        subprocess.run([sys.executable, "-m", "logloc", "-q", "synth", str(tmp / fmt), "--frames", "6", "--width", "48",
                        "--height", "36", "--conditions", "night", "--format", fmt], check=True, capture_output=True)
    assert main(["-q", "build-map", str(tmp / "ros2" / "map_overcast.mcap"), "-o", str(tmp / "map.mcap"),
                 "--method", "thumbnail", "--local-features", "none"]) == 0
    return {"tmp": tmp, "map": tmp / "map.mcap", "mcap": tmp / "ros2" / "query_night.mcap",
            "bag": tmp / "ros1" / "query_night.bag"}


def test_synthetic_run_gets_its_rig_from_tf_static(synth: dict[str, Path]) -> None:
    tmp = synth["tmp"]
    folder = tmp / "k"
    assert main(["-q", "localize", str(synth["mcap"]), "--map", str(synth["map"]), "-o", str(tmp / "loc.mcap"),
                 "--poses", str(folder), "--pose-format", "kapture"]) == 0
    kd = kapture_from_dir(str(folder))
    assert len(kd.rigs) == 1
    rig_id = next(iter(kd.rigs))
    sensor_from_rig = kd.rigs[rig_id, "cam0"]
    want = BASE_FROM_CAMERA.inverse()  # the synth's /tf_static base -> optical, inverted
    assert np.allclose(sensor_from_rig.t.ravel(), want.t_xyz, atol=1e-9)
    assert np.allclose(abs(np.dot(sensor_from_rig.r_raw, want.q_wxyz)), 1.0, atol=1e-9)
    # stamps in ns, as the localized log's header stamps (not microseconds times 1000)
    from logloc.io.kapture_rig import header_stamps

    stamps = header_stamps(tmp / "loc.mcap")
    assert {t for t, _, _ in kapture.flatten(kd.records_camera)} == set(stamps.values())


def test_one_spelling_of_conditions_across_formats(synth: dict[str, Path]) -> None:
    for p in (synth["mcap"], synth["bag"]):
        with open_log([p]) as lg:
            assert log_condition(lg) == "night", p


def test_the_python_api_writes_the_same_kapture_folder(synth: dict[str, Path]) -> None:
    from logloc.pipeline import localize

    tmp = synth["tmp"]
    localize([synth["mcap"]], synth["map"], tmp / "api.mcap", tmp / "api_k", pose_format="kapture")
    if not (tmp / "k").exists():
        assert main(["-q", "localize", str(synth["mcap"]), "--map", str(synth["map"]), "-o", str(tmp / "loc.mcap"),
                     "--poses", str(tmp / "k"), "--pose-format", "kapture"]) == 0
    for name in ("rigs.txt", "records_camera.txt", "trajectories.txt", "sensors.txt"):
        assert (tmp / "api_k" / "sensors" / name).read_text() == (tmp / "k" / "sensors" / name).read_text(), name
