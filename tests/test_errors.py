"""Errors carry fields (path, kind) as well as text; exit codes are defined once."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from logloc import cli, errors, fleet
from logloc.descriptors import create_method
from logloc.errors import KIND_EMPTY, KIND_NOT_FOUND, LoglocError, LogReadError, MapError
from logloc.io.log import NO_POSES, open_log
from logloc.io.posefile import PoseFileError, read_poses
from logloc.mapdb import load_map
from logloc.stages.method import fit_robustly
from tests.logfactory import simple_spec, write_log


def test_fields_survive_pickling_as_from_a_ray_worker(tmp_path: Path) -> None:
    err = MapError("m.mcap: no such map file", path=tmp_path / "m.mcap", kind=KIND_NOT_FOUND)
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is MapError and str(back) == str(err)
    assert back.path == tmp_path / "m.mcap" and back.kind == KIND_NOT_FOUND


def test_a_log_read_error_names_its_file_among_several(tmp_path: Path) -> None:
    good = write_log(tmp_path, "ros2-mcap", simple_spec(4), name="good")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(good.read_bytes()[:2000])  # cut inside the first chunk
    with pytest.raises(LoglocError) as info, open_log([good, bad]) as lg:
        list(lg.frames(poses=NO_POSES))
    assert info.value.path == bad


def test_missing_and_empty_inputs_say_what_kind(tmp_path: Path) -> None:
    with pytest.raises(LogReadError) as info:
        open_log([tmp_path / "nope.mcap"])
    assert info.value.path == tmp_path / "nope.mcap" and info.value.kind == KIND_NOT_FOUND
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(LogReadError) as info:
        open_log([tmp_path / "empty.mcap"])
    assert info.value.kind == KIND_EMPTY
    with pytest.raises(MapError) as m:
        load_map(tmp_path / "nomap.mcap")
    assert m.value.path == tmp_path / "nomap.mcap"
    with pytest.raises(PoseFileError) as p:
        read_poses(tmp_path / "poses.txt")
    assert p.value.path == tmp_path / "poses.txt" and p.value.kind == KIND_NOT_FOUND


def test_fleet_fit_leaves_out_the_log_the_error_names(tmp_path: Path) -> None:
    good = [write_log(tmp_path, "ros2-mcap", simple_spec(4), name=f"good{i}") for i in range(2)]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(good[0].read_bytes()[:2000])  # opens, then fails inside its first chunk
    m = create_method("densevlad", long_side=32, k=4, kmeans_iterations=2)
    fit_robustly(m, [good[0], bad, good[1]], None, 8, NO_POSES)  # by err.path, not by text
    assert m.fitted


def test_exit_codes_are_one_definition() -> None:
    assert (errors.EXIT_OK, errors.EXIT_INTERNAL, errors.EXIT_BAD_INPUT, errors.EXIT_PARTIAL) == (0, 1, 2, 3)
    assert fleet.EXIT_PARTIAL is errors.EXIT_PARTIAL
    assert cli.EXIT_PARTIAL is errors.EXIT_PARTIAL
    assert "EXIT_PARTIAL = " not in Path(fleet.__file__).read_text() + Path(cli.__file__).read_text()


def test_failure_line_names_the_log_once(tmp_path: Path) -> None:
    a = fleet.JobReport(tmp_path / "a.mcap", "failed", f"{tmp_path / 'a.mcap'}: truncated",
                        error_path=tmp_path / "a.mcap")
    b = fleet.JobReport(tmp_path / "b.mcap", "failed", f"{tmp_path / 'map.mcap'}: map was built with 'x'",
                        error_path=tmp_path / "map.mcap")
    assert fleet.failure_lines([a, b]) == [
        f"{tmp_path / 'a.mcap'}: truncated",
        f"{tmp_path / 'b.mcap'}: {tmp_path / 'map.mcap'}: map was built with 'x'",
    ]
