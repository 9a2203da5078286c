"""The `logloc` command's conventions: tables that fit, errors a user can act on, the command
list, global options on either side of the command, `info DIR`, a warning said once."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest

from logloc import __version__
from logloc.cli import main
from logloc.pipeline import build_map, localize
from tests.logfactory import simple_spec, write_log


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("cli")
    spec = simple_spec(6)
    maplog = write_log(tmp, "ros2-mcap", spec, name="maplog")
    query = write_log(tmp, "ros1-bag", spec, name="query")
    build_map([maplog], tmp / "map.mcap", method="thumbnail", local_features="none")
    localize([query], tmp / "map.mcap", tmp / "loc.mcap", tmp / "poses.txt")
    return {"tmp": tmp, "map_log": maplog, "query": query, "map": tmp / "map.mcap", "loc": tmp / "loc.mcap",
            "poses": tmp / "poses.txt"}


def _one_error_line(capsys: pytest.CaptureFixture[str], *names: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("logloc: error:")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    for n in names:
        assert n in errors[0]
    return errors[0]


def test_evaluate_tables_fit_in_100_columns(run: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-q", "evaluate", str(run["poses"]), "--gt", str(run["query"]), "--gt", str(run["map_log"]),
                 "--localized", str(run["loc"])]) == 0
    out = capsys.readouterr().out
    assert "APE" in out and "rmse" in out and "median" in out and "per query log" in out
    assert max(len(line) for line in out.splitlines()) <= 100


def test_evaluate_json_carries_every_table(run: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--json", "evaluate", str(run["poses"]), "--gt", str(run["query"]), "--gt", str(run["map_log"])]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"groups", "per_log", "ape", "ape_per_log", "thresholds"} <= set(out)
    overall = out["ape"][-1]
    assert overall["poses"] == 6 and overall["trans_rmse_m"] >= overall["trans_median_m"] >= 0


def test_no_matching_stamps_is_an_error_naming_the_pose_file(run: dict[str, Path], tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other.txt"
    other.write_text("cam0/5.jpg 1 0 0 0 0 0 0\ncam0/6.jpg 1 0 0 0 0 0 0\n")
    assert main(["evaluate", str(other), "--gt", str(run["query"])]) == 2
    assert "none of its 2 poses" in _one_error_line(capsys, str(other))
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    assert main(["evaluate", str(empty), "--gt", str(run["query"])]) == 2
    assert "holds no poses" in _one_error_line(capsys, str(empty))


def test_a_log_given_as_pose_file_and_the_reverse(run: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", str(run["map"]), "--gt", str(run["query"])]) == 2
    assert "a map (build-map's output), not a pose file" in _one_error_line(capsys, str(run["map"]))
    assert main(["evaluate", str(run["query"]), "--gt", str(run["query"])]) == 2
    assert "ROS 1 bag, not a pose file" in _one_error_line(capsys, str(run["query"]))
    binary = run["tmp"] / "photo.jpg"
    binary.write_bytes(b"\xff\xd8\xff\xe0 not text \xff\xfe")
    assert main(["evaluate", str(binary), "--gt", str(run["query"])]) == 2
    assert "not a pose file (binary content" in _one_error_line(capsys, str(binary))
    assert main(["evaluate", str(run["poses"]), "--gt", str(run["poses"])]) == 2
    assert "a pose file (vl), not a log" in _one_error_line(capsys, str(run["poses"]))
    out = run["tmp"] / "never.mcap"
    assert main(["localize", str(run["poses"]), "--map", str(run["map"]), "-o", str(out), "--poses",
                 str(run["tmp"] / "never.txt")]) == 2
    assert "a pose file (vl), not a log" in _one_error_line(capsys, str(run["poses"]))
    assert not out.exists()


def test_a_map_given_as_a_query(run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "map_copy.mcap"
    shutil.copy(run["map"], copy)
    assert main(["localize", str(copy), "--map", str(run["map"]), "-o", str(tmp_path / "x.mcap"),
                 "--poses", str(tmp_path / "x.txt")]) == 2
    assert "a map (build-map's output), not a query log" in _one_error_line(capsys, str(copy))
    assert list(tmp_path.iterdir()) == [copy]


def test_a_folder_of_mixed_formats(run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "logs"
    folder.mkdir()
    shutil.copy(run["query"], folder / "a.bag")
    shutil.copy(run["map_log"], folder / "b.mcap")
    assert main(["describe", str(folder), "-o", str(tmp_path / "d.mcap"), "--method", "thumbnail"]) == 2
    assert "several formats (1 .bag, 1 .mcap)" in _one_error_line(capsys, str(folder))
    # info lists each log of the folder with its own summary, then the total
    assert main(["info", str(folder)]) == 0
    out = capsys.readouterr().out
    assert f"== {folder / 'a.bag'}" in out and f"== {folder / 'b.mcap'}" in out
    assert out.strip().splitlines()[-1].startswith("total: 2 logs") and "cam0: 12" in out
    assert main(["info", str(folder), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [len(i["files"]) for i in data["logs"]] == [1, 1] and data["total"]["images"] == {"cam0": 12}


def test_bare_logloc_and_help_list_the_commands(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in ([], ["help"]):
        assert main(argv) == 0
        out = capsys.readouterr().out
        for cmd in ("info", "localize", "evaluate", "build-map", "report"):
            assert any(line.split()[:1] == [cmd] for line in out.splitlines()), cmd
    assert main(["help", "evaluate"]) == 0
    assert "--errors" in capsys.readouterr().out
    assert main(["help", "nope"]) == 2
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and __version__ in capsys.readouterr().out


def test_global_options_before_or_after_the_command(run: dict[str, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["-q", "info", str(run["query"]), "--json"], ["info", str(run["query"]), "-q", "--json"],
                 ["--json", "info", str(run["query"])], ["info", "-v", "--json", str(run["query"])]):
        assert main(argv) == 0, argv
        assert json.loads(capsys.readouterr().out)["cameras"][0]["name"] == "cam0"
    assert main(["localize", str(run["query"]), "--map", str(run["map"]), "-o", str(tmp_path / "l.mcap"),
                 "--poses", str(tmp_path / "p.txt"), "-q"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["--json", "layout", "-o", str(tmp_path / "x.json")]) == 2
    assert "--json does not apply to layout" in _one_error_line(capsys)


def test_a_repeated_warning_is_said_once_with_a_count(capsys: pytest.CaptureFixture[str]) -> None:
    from logloc.cli import _finish_logging, _setup_logging

    _setup_logging(0, False)
    lg = logging.getLogger("logloc.io.test")
    for i in range(50):
        lg.warning("%s: frame %d has no pose", "x.bag", i)
    lg.warning("%s: frame %d has no pose", "y.bag", 3)  # another file: said too
    lg.warning("x.bag: something else")
    _finish_logging()
    err = capsys.readouterr().err.splitlines()
    assert err == ["logloc: WARNING: x.bag: frame 0 has no pose", "logloc: WARNING: y.bag: frame 3 has no pose",
                   "logloc: WARNING: x.bag: something else",
                   "logloc: WARNING: 49 more like: x.bag: frame 0 has no pose"]
