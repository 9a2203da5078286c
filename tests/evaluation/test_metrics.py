"""Tests for pose errors, threshold shares, recall@N and grouping in logloc.evaluation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.evaluation import (
    QueryResult,
    cumulative_error_curve,
    evaluate,
    pose_error,
    query_errors,
)
from logloc.types import Pose


def rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


# A ground truth that is not the identity, so a bug mixing up conventions shows.
GT = Pose.from_rt(rot_x(30.0) @ rot_z(-50.0), [10.0, -4.0, 2.0])


def offset(gt: Pose, shift_m: float = 0.0, rot_deg: float = 0.0) -> Pose:
    """gt moved by shift_m along world x and turned rot_deg about the camera's z axis."""
    return Pose.from_rt(gt.rotation @ rot_z(rot_deg), gt.t_xyz + np.array([shift_m, 0.0, 0.0]))


def q(
    name: str,
    est: Pose | None,
    condition: str = "day",
    retrieved: list[list[float]] | None = None,
    region: str | None = None,
    gt: Pose = GT,
) -> QueryResult:
    pos = None if retrieved is None else np.asarray(retrieved, dtype=np.float64)
    return QueryResult(name, condition, gt, est, pos, region)


def shares(result: QueryResult) -> tuple[float, float, float]:
    row = evaluate([result]).row(0, named=True)
    return row["0.25m_2deg"], row["0.5m_5deg"], row["5m_10deg"]


def test_pose_error_hand_computed() -> None:
    gt = Pose.identity()
    est = Pose.from_rt(rot_z(90.0), [1.0, 0.0, 0.0])
    pos, rot = pose_error(est, gt)
    assert pos == pytest.approx(1.0)
    assert rot == pytest.approx(90.0)


def test_pose_error_uses_camera_centres_not_camera_from_world_translation() -> None:
    # Same centre, different orientation: camera_from_world translations differ a lot,
    # camera centres do not, so the position error must be zero.
    est = Pose.from_rt(GT.rotation @ rot_z(40.0), GT.t_xyz)
    pos, rot = pose_error(est, GT)
    assert pos == pytest.approx(0.0, abs=1e-12)
    assert rot == pytest.approx(40.0)
    assert np.linalg.norm(est.inverse().t_xyz - GT.inverse().t_xyz) > 1.0


def test_pose_error_composite_shift() -> None:
    est = Pose.from_rt(GT.rotation, GT.t_xyz + np.array([3.0, 4.0, 0.0]))
    assert pose_error(est, GT)[0] == pytest.approx(5.0)


def test_batched_errors_match_pose_error() -> None:
    rng = np.random.default_rng(7)
    poses = [Pose(rng.normal(size=4), rng.normal(size=3) * 10) for _ in range(40)]
    results = [q(f"q{i}", poses[i], gt=poses[-1 - i]) for i in range(40)]
    df = query_errors(results)
    for i, row in enumerate(df.iter_rows(named=True)):
        pos, rot = pose_error(poses[i], poses[-1 - i])
        assert row["pos_err_m"] == pytest.approx(pos, abs=1e-9)
        assert row["rot_err_deg"] == pytest.approx(rot, abs=1e-6)


def test_perfect_estimate_passes_every_threshold() -> None:
    assert shares(q("a", GT)) == (1.0, 1.0, 1.0)


def test_position_error_between_first_and_second_threshold() -> None:
    assert shares(q("a", offset(GT, shift_m=0.3))) == (0.0, 1.0, 1.0)


def test_rotation_error_between_first_and_second_threshold() -> None:
    est = offset(GT, rot_deg=3.0)
    assert pose_error(est, GT) == pytest.approx((0.0, 3.0), abs=1e-9)
    assert shares(q("a", est)) == (0.0, 1.0, 1.0)


def test_large_errors_fail_everything_and_position_alone_is_not_enough() -> None:
    assert shares(q("a", offset(GT, shift_m=6.0))) == (0.0, 0.0, 0.0)
    # 0 m off but 20° wrong: a pose must meet both bounds.
    assert shares(q("a", offset(GT, rot_deg=20.0))) == (0.0, 0.0, 0.0)


def test_missing_estimate_fails_everything_but_counts() -> None:
    results = [q("a", GT, retrieved=[[10.0, -4.0, 2.0]]), q("b", None, retrieved=None)]
    row = evaluate(results).row(0, named=True)
    assert row["queries"] == 2
    assert row["localized"] == 1
    assert (row["0.25m_2deg"], row["0.5m_5deg"], row["5m_10deg"]) == (0.5, 0.5, 0.5)
    assert row["recall@1"] == 0.5
    # Medians are over localized queries only, so the missing one does not make them inf.
    assert row["median_pos_err_m"] == pytest.approx(0.0)


def test_recall_hit_at_rank_three() -> None:
    far = [GT.t_xyz[0] + 100.0, 0.0, 0.0]
    near = (GT.t_xyz + np.array([20.0, 0.0, 0.0])).tolist()  # 20 m: within the 25 m radius
    row = evaluate([q("a", None, retrieved=[far, far, near, far])]).row(0, named=True)
    assert row["recall@1"] == 0.0
    assert row["recall@5"] == 1.0
    assert row["recall@10"] == 1.0
    row = evaluate([q("a", None, retrieved=[far, far, near])], recall_at=(2, 3)).row(0, named=True)
    assert (row["recall@2"], row["recall@3"]) == (0.0, 1.0)


def test_recall_radius_and_short_lists() -> None:
    just_out = (GT.t_xyz + np.array([0.0, 25.5, 0.0])).tolist()
    res = [q("a", GT, retrieved=[just_out]), q("b", GT, retrieved=[])]
    row = evaluate(res, recall_at=(1, 10)).row(0, named=True)
    assert row["recall@1"] == 0.0
    assert row["recall@10"] == 0.0
    row = evaluate(res, recall_at=(1, 10), recall_radius_m=30.0).row(0, named=True)
    assert row["recall@1"] == 0.5
    assert row["recall@10"] == 0.5


def test_recall_null_when_no_query_reports_retrieval() -> None:
    df = evaluate([q("a", GT, "day"), q("b", GT, "night", retrieved=[GT.t_xyz.tolist()])])
    rows = {r["condition"]: r for r in df.iter_rows(named=True)}
    assert rows["day"]["recall@1"] is None
    assert rows["night"]["recall@1"] == 1.0
    # Overall, the day query without retrieval counts as a miss.
    assert rows["all"]["recall@1"] == 0.5


def test_grouping_by_condition_and_all_row() -> None:
    results = [
        q("n1", offset(GT, shift_m=0.3), "night"),
        q("d1", GT, "day"),
        q("n2", None, "night"),
        q("s1", GT, "snow"),
        q("d2", offset(GT, shift_m=2.0), "day"),
    ]
    df = evaluate(results)
    assert df["condition"].to_list() == ["day", "night", "snow", "all"]
    assert df["queries"].to_list() == [2, 2, 1, 5]
    assert df["localized"].to_list() == [2, 1, 1, 4]
    assert df["0.25m_2deg"].to_list() == [0.5, 0.0, 1.0, pytest.approx(2 / 5)]
    assert df["0.5m_5deg"].to_list() == [0.5, 0.5, 1.0, pytest.approx(3 / 5)]
    assert df["5m_10deg"].to_list() == [1.0, 0.5, 1.0, pytest.approx(4 / 5)]
    assert df["median_pos_err_m"].to_list() == pytest.approx([1.0, 0.3, 0.0, 0.15])
    assert df["recall@5"].to_list() == [None] * 4
    assert df.columns == [
        "condition",
        "queries",
        "localized",
        "0.25m_2deg",
        "0.5m_5deg",
        "5m_10deg",
        "recall@1",
        "recall@5",
        "recall@10",
        "median_pos_err_m",
        "median_rot_err_deg",
    ]


def test_order_does_not_depend_on_input_order() -> None:
    results = [q(f"{c}{i}", GT, c) for i in range(3) for c in ("winter", "autumn", "dusk")]
    a = evaluate(results)
    b = evaluate(list(reversed(results)))
    assert a.equals(b)
    assert a["condition"].to_list() == ["autumn", "dusk", "winter", "all"]


def test_grouping_by_condition_and_region() -> None:
    results = [
        q("a", GT, "night", region="suburb"),
        q("b", None, "night", region="city"),
        q("c", GT, "day", region="city"),
        q("d", GT, "night"),
    ]
    df = evaluate(results, by=("condition", "region"))
    keys = list(zip(df["condition"], df["region"], strict=True))
    assert keys == [
        ("day", "city"),
        ("night", "city"),
        ("night", "suburb"),
        ("night", None),
        ("all", "all"),
    ]
    assert df["5m_10deg"].to_list() == [1.0, 0.0, 1.0, 1.0, 0.75]


def test_custom_thresholds_name_columns() -> None:
    df = evaluate([q("a", offset(GT, shift_m=0.9))], thresholds=((1.0, 1.0),), recall_at=(3,))
    assert df.columns[3:5] == ["1m_1deg", "recall@3"]
    assert df["1m_1deg"][0] == 1.0


def test_empty_results_give_only_all_row() -> None:
    df = evaluate([])
    assert df["condition"].to_list() == ["all"]
    assert df["queries"].to_list() == [0]
    assert df["0.25m_2deg"][0] is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"thresholds": ()}, "at least one"),
        ({"thresholds": ((0.25, -1.0),)}, "threshold"),
        ({"recall_at": (0,)}, "recall_at"),
        ({"recall_radius_m": float("nan")}, "recall_radius_m"),
        ({"by": ("weather",)}, "cannot group by"),
    ],
)
def test_bad_arguments_raise(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(UsageError, match=match):
        evaluate([q("a", GT)], **kwargs)  # type: ignore[arg-type]


def test_duplicate_query_raises() -> None:
    with pytest.raises(UsageError, match=r"'cam0/1\.jpg' appears twice in condition 'day'"):
        evaluate([q("cam0/1.jpg", GT), q("cam0/1.jpg", None)])
    # The same name under another condition is a different query.
    assert evaluate([q("cam0/1.jpg", GT, "day"), q("cam0/1.jpg", GT, "night")]).height == 3


def test_condition_named_all_raises() -> None:
    with pytest.raises(UsageError, match="reserved"):
        evaluate([q("a", GT, "all")])


def test_retrieved_positions_shape_is_checked() -> None:
    with pytest.raises(UsageError, match=r"'a'.*shape \(k, 3\)"):
        q("a", GT, retrieved=[[1.0, 2.0]])
    assert q("a", GT, retrieved=[]).retrieved_positions.shape == (0, 3)  # type: ignore[union-attr]


def test_query_errors_per_query() -> None:
    far = [1000.0, 0.0, 0.0]
    df = query_errors(
        [q("a", offset(GT, shift_m=0.3), retrieved=[far, GT.t_xyz.tolist()]), q("b", None)]
    )
    assert df["name"].to_list() == ["a", "b"]
    assert df["pos_err_m"].to_list() == [pytest.approx(0.3), None]
    assert df["first_hit_rank"].to_list() == [2, None]


def test_cumulative_error_curve() -> None:
    results = [
        q("a", GT, "day"),
        q("b", offset(GT, shift_m=1.0), "day"),
        q("c", None, "night"),
        q("d", offset(GT, shift_m=3.0, rot_deg=30.0), "night"),
    ]
    curves = cumulative_error_curve(results, max_error_m=4.0, n=5)
    assert list(curves) == ["day", "night", "all"]
    grid, share = curves["day"]
    assert grid.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert share.tolist() == [0.5, 1.0, 1.0, 1.0, 1.0]
    assert curves["night"][1].tolist() == [0.0, 0.0, 0.0, 0.5, 0.5]
    assert curves["all"][1].tolist() == [0.25, 0.5, 0.5, 0.75, 0.75]
    gated = cumulative_error_curve(results, max_error_m=4.0, n=5, max_rot_deg=10.0)
    assert gated["night"][1].tolist() == [0.0] * 5
