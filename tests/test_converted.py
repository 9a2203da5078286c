"""logloc's outputs after `rosbags-convert` (the real tool): a localized log still evaluates,
in every format the readers support; a converted map is refused in one clear line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from logloc.cli import main
from logloc.pipeline import build_map, evaluate, localize
from tests.logfactory import simple_spec, write_log


def rosbags_convert(src: Path, dst: Path, *extra: str) -> Path:
    """Run the rosbags-convert command installed with rosbags (the one users run)."""
    exe = Path(sys.executable).with_name("rosbags-convert")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "rosbags.convert"]
    done = subprocess.run([*cmd, "--src", str(src), "--dst", str(dst), *extra],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return dst


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("converted")
    spec = simple_spec(8)
    map_log = write_log(tmp, "ros2-mcap", spec, name="maplog")
    query = write_log(tmp, "ros2-mcap", spec, name="query")
    build_map([map_log], tmp / "map.mcap", method="thumbnail")
    localize([query], tmp / "map.mcap", tmp / "loc.mcap", tmp / "poses.txt", top_k=3)
    return {"query": query, "map": tmp / "map.mcap", "loc": tmp / "loc.mcap", "poses": tmp / "poses.txt",
            "loc.bag": rosbags_convert(tmp / "loc.mcap", tmp / "loc.bag"),
            "loc_db3": rosbags_convert(tmp / "loc.mcap", tmp / "loc_db3"),
            "map.bag": rosbags_convert(tmp / "map.mcap", tmp / "map.bag"),
            "map_mcap": rosbags_convert(tmp / "map.mcap", tmp / "map_mcap", "--dst-storage", "mcap")}


@pytest.mark.parametrize("converted", ["loc.bag", "loc_db3"])
def test_converted_localized_log_gives_the_same_recall(outputs: dict[str, Path], converted: str) -> None:
    ref = evaluate(outputs["poses"], [outputs["query"]], localized=[outputs["loc"]])
    got = evaluate(outputs["poses"], [outputs["query"]], localized=[outputs[converted]])
    assert ref["recall@1"][-1] == 1.0  # the map is the query itself
    assert got.equals(ref)


def test_cli_evaluate_reads_a_converted_ros1_bag(outputs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", str(outputs["poses"]), "--gt", str(outputs["query"]),
                 "--localized", str(outputs["loc.bag"]), "--json"]) == 0
    assert '"recall@1": 1.0' in capsys.readouterr().out


@pytest.mark.parametrize(("converted", "says"), [
    ("map.bag", "a ROS 1 bag, not a logloc map"),
    ("map_mcap", "a folder (a rosbag2 bag?), not a logloc map"),
])
def test_converted_map_is_refused_in_one_line(outputs: dict[str, Path], tmp_path: Path, converted: str, says: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    args = ["localize", str(outputs["query"]), "--map", str(outputs[converted]),
            "-o", str(tmp_path / "o.mcap"), "--poses", str(tmp_path / "p.txt")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0] and "rosbags-convert" in err[0] and "give the original map" in err[0]
    assert not list(tmp_path.iterdir())


def test_map_mcap_inside_a_converted_folder_is_refused(outputs: dict[str, Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    inner = next(outputs["map_mcap"].glob("*.mcap"))  # MCAP again, but without the map's records
    args = ["localize", str(outputs["query"]), "--map", str(inner), "-o", str(tmp_path / "o.mcap"),
            "--poses", str(tmp_path / "p.txt")]
    assert main(args) == 2
    assert "has map channels but no 'logloc.map' metadata record" in capsys.readouterr().err
