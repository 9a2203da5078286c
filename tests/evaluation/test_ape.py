"""evo-style APE statistics: equal to evo's own (its Python API, and evo_ape on TUM files)."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from logloc.cli import main
from logloc.evaluation import QueryResult
from logloc.evaluation.ape import STATS, ape_table, column, format_ape_table
from logloc.evaluation.ground_truth import read_ground_truth
from logloc.io.posefile import PoseFileEntry, write_poses
from logloc.pipeline import build_map, localize
from logloc.types import Pose
from tests.logfactory import simple_spec, write_log

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402


def _random_pose(rng: np.random.Generator, scale: float) -> Pose:
    q = rng.normal(size=4)
    return Pose(q / np.linalg.norm(q), rng.normal(scale=scale, size=3))


def _traj(poses: list[Pose]) -> PoseTrajectory3D:
    return PoseTrajectory3D(positions_xyz=np.stack([p.t_xyz for p in poses]),
                            orientations_quat_wxyz=np.stack([p.q_wxyz for p in poses]),
                            timestamps=np.arange(len(poses), dtype=np.float64))


def _evo(kind: str, gt: list[Pose], est: list[Pose]) -> tuple[dict[str, float], np.ndarray]:
    relation = evo_metrics.PoseRelation.translation_part if kind == "trans" else evo_metrics.PoseRelation.rotation_angle_deg
    ape = evo_metrics.APE(relation)
    ape.process_data((_traj(gt), _traj(est)))
    return ape.get_all_statistics(), np.asarray(ape.error)


def test_statistics_equal_evos_per_group_and_overall() -> None:
    rng = np.random.default_rng(7)
    gt = [_random_pose(rng, 20.0) for _ in range(30)]
    # small and large errors, one query not localized (APE sees only estimated poses)
    est = [Pose(_random_pose(rng, 0.3).q_wxyz if i % 3 else g.q_wxyz, g.t_xyz + rng.normal(scale=1 + i, size=3))
           for i, g in enumerate(gt)]
    results = [QueryResult(f"cam0/{i}.jpg", "day" if i < 12 else "night", g, None if i == 5 else e, None)
               for i, (g, e) in enumerate(zip(gt, est, strict=True))]
    table = ape_table(results)
    rows = {r["condition"]: r for r in table.iter_rows(named=True)}
    assert list(rows) == ["day", "night", "all"]
    for cond, idx in (("day", range(12)), ("night", range(12, 30)), ("all", range(30))):
        keep = [i for i in idx if i != 5]
        assert rows[cond]["poses"] == len(keep)
        for kind in ("trans", "rot"):
            stats, _ = _evo(kind, [gt[i] for i in keep], [est[i] for i in keep])
            for s in STATS:
                assert rows[cond][column(kind, s)] == pytest.approx(stats[s], rel=1e-9, abs=1e-6), (cond, kind, s)


def test_a_group_without_estimates_has_a_row_of_nothing() -> None:
    gt = Pose.identity()
    table = ape_table([QueryResult("a/1.jpg", "day", gt, gt, None), QueryResult("a/2.jpg", "night", gt, None, None)])
    night = table.row(1, named=True)
    assert night["condition"] == "night" and night["poses"] == 0 and night["trans_rmse_m"] is None
    text = format_ape_table(table)
    assert all(len(line) <= 100 for line in text.splitlines())
    assert "night" in text and "-" in text.splitlines()[4]


def test_a_long_group_name_goes_on_its_own_line_within_100_columns() -> None:
    gt = Pose.identity()
    name = "snow+no_foliage+snow_cover+at_dusk_in_the_rain"
    table = ape_table([QueryResult("a/1.jpg", name, gt, gt, None)])
    lines = format_ape_table(table).splitlines()
    assert max(map(len, lines)) <= 100
    assert name in lines and "all" in lines


@pytest.fixture
def tum_run(tmp_path: Path) -> dict[str, Path]:
    """A map, a query log with ground truth, the estimates as TUM and the ground truth as TUM."""
    spec = simple_spec(10)
    maplog = write_log(tmp_path, "ros2-mcap", spec, name="maplog")
    qspec = simple_spec(10)
    for i, f in enumerate(qspec.frames):  # the query drives 0.3 m beside the map's route, a bit turned
        assert f.world_from_camera is not None
        f.world_from_camera = Pose(f.world_from_camera.q_wxyz + np.array([0, 0.02 * i, 0, 0.01]),
                                   f.world_from_camera.t_xyz + np.array([0.0, 0.3, 0.05 * i]))
    query = write_log(tmp_path, "ros2-mcap", qspec, name="query")
    build_map([maplog], tmp_path / "map.mcap", method="thumbnail", local_features="none")
    localize([query], tmp_path / "map.mcap", tmp_path / "loc.mcap", tmp_path / "est.tum", pose_format="tum")
    truth = read_ground_truth([query])
    write_poses(tmp_path / "gt.tum", [PoseFileEntry("", g.stamp_ns, g.world_from_camera) for g in truth], fmt="tum")
    return {"query": query, "est": tmp_path / "est.tum", "gt": tmp_path / "gt.tum", "loc": tmp_path / "loc.mcap"}


def _evo_ape_cli(gt: Path, est: Path, relation: str, home: Path) -> dict[str, float]:
    exe = Path(sys.executable).with_name("evo_ape")
    env = {**os.environ, "HOME": str(home)}  # evo writes its settings under ~/.evo
    out = subprocess.run([str(exe), "tum", str(gt), str(est), "--pose_relation", relation, "--no_warnings"],
                         capture_output=True, text=True, check=True, env=env, timeout=120).stdout
    # "      rmse\t0.123456" lines
    return {m[1]: float(m[2]) for m in re.finditer(r"^\s*(\w+)\s+([-0-9.e+]+)\s*$", out, re.M)}


@pytest.mark.slow
def test_evaluate_equals_evo_ape_on_the_same_tum_files(tum_run: dict[str, Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    errors = tmp_path / "errors.csv"
    assert main(["evaluate", str(tum_run["est"]), "--gt", str(tum_run["query"]), "--localized", str(tum_run["loc"]),
                 "--errors", str(errors), "--json"]) == 0
    ours = json.loads(capsys.readouterr().out)["ape"][-1]
    assert ours["condition"] == "all" and ours["poses"] == 10
    trans = _evo_ape_cli(tum_run["gt"], tum_run["est"], "trans_part", tmp_path)
    rot = _evo_ape_cli(tum_run["gt"], tum_run["est"], "angle_deg", tmp_path)
    for s in ("rmse", "mean", "median", "max"):
        assert abs(ours[f"trans_{s}_m"] - trans[s]) <= 1e-3, s
        assert abs(ours[f"rot_{s}_deg"] - rot[s]) <= 1e-2, s
    assert trans["max"] > 0.1 and rot["max"] > 0.5  # errors worth comparing, not all zero
    rows = list(csv.DictReader(errors.open()))
    assert max(float(r["trans_err_m"]) for r in rows) == pytest.approx(trans["max"], abs=1e-3)


def test_per_pose_rows_are_evos_errors(tum_run: dict[str, Path], tmp_path: Path) -> None:
    errors = tmp_path / "errors.csv"
    assert main(["-q", "evaluate", str(tum_run["est"]), "--gt", str(tum_run["query"]),
                 "--localized", str(tum_run["loc"]), "--errors", str(errors)]) == 0
    rows = list(csv.DictReader(errors.open()))
    assert list(rows[0]) == ["name", "stamp_ns", "condition", "log", "localized", "trans_err_m", "rot_err_deg", "refined"]
    truth = read_ground_truth([tum_run["query"]])
    from logloc.io.posefile import read_poses

    est = {e.stamp_ns: e.world_from_camera for e in read_poses(tum_run["est"])}
    gt = [g.world_from_camera for g in truth]
    _, trans = _evo("trans", gt, [est[g.stamp_ns] for g in truth])
    _, rot = _evo("rot", gt, [est[g.stamp_ns] for g in truth])
    assert [int(r["stamp_ns"]) for r in rows] == [g.stamp_ns for g in truth]
    assert [r["name"] for r in rows] == [g.name for g in truth]
    assert np.allclose([float(r["trans_err_m"]) for r in rows], trans, atol=1e-9)
    assert np.allclose([float(r["rot_err_deg"]) for r in rows], rot, atol=1e-6)
    assert {r["refined"] for r in rows} == {"false"}  # a map without local features: retrieval only
    assert not list(tmp_path.glob(".errors.csv.*"))  # written under a temporary name, then renamed
