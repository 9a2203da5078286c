"""Tests for the terminal table and JSON rendering of evaluation results."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest

from logloc.errors import UsageError
from logloc.evaluation import QueryResult, evaluate, format_table, thresholds_of, to_json
from logloc.types import Pose

GT = Pose.identity()


def shifted(shift_m: float) -> Pose:
    return Pose(np.array([1.0, 0.0, 0.0, 0.0]), np.array([shift_m, 0.0, 0.0]))


@pytest.fixture
def table() -> pl.DataFrame:
    here = np.zeros((1, 3))
    results = [
        QueryResult("cam0/1.jpg", "overcast-summer", GT, GT, here),
        QueryResult("cam0/2.jpg", "overcast-summer", GT, shifted(0.3), here),
        QueryResult("cam0/3.jpg", "overcast-summer", GT, shifted(3.0), None),
        QueryResult("cam0/4.jpg", "night-rain", GT, None, None),
        QueryResult("cam0/5.jpg", "night-rain", GT, shifted(0.1), here),
    ]
    return evaluate(results)


def test_to_json_shape_and_values(table: pl.DataFrame) -> None:
    out = to_json(table)
    assert out["thresholds"] == [[0.25, 2.0], [0.5, 5.0], [5.0, 10.0]]
    assert out["recall_radius_m"] == 25.0
    assert [g["condition"] for g in out["groups"]] == ["night-rain", "overcast-summer", "all"]
    night = out["groups"][0]
    assert night["queries"] == 2
    assert night["0.25m_2deg"] == 0.5
    assert night["recall@1"] == 0.5
    # Strict JSON: NaN/inf would make json.dumps(allow_nan=False) fail.
    assert json.loads(json.dumps(out, allow_nan=False)) == out


def test_to_json_turns_nan_into_none() -> None:
    df = pl.DataFrame(
        {"condition": ["all"], "queries": [0], "0.25m_2deg": [float("nan")], "recall@1": [None]}
    )
    out = to_json(df, recall_radius_m=10.0)
    assert out["thresholds"] == [[0.25, 2.0]]
    assert out["recall_radius_m"] == 10.0
    assert out["groups"] == [
        {"condition": "all", "queries": 0, "0.25m_2deg": None, "recall@1": None}
    ]


def test_format_table_has_conditions_and_benchmark_style_percentages(
    table: pl.DataFrame,
) -> None:
    text = format_table(table)
    lines = text.splitlines()
    assert "(0.25m,2°) / (0.5m,5°) / (5m,10°)" in lines[0]
    for name in ("night-rain", "overcast-summer", "all"):
        assert any(line.startswith(name) for line in lines)
    summer = next(line for line in lines if line.startswith("overcast-summer"))
    assert "33.3 / 66.7 / 100.0" in summer
    night = next(line for line in lines if line.startswith("night-rain"))
    assert "50.0 / 50.0 / 50.0" in night
    everything = lines[-1]
    assert everything.startswith("all")
    assert "40.0 / 60.0 / 80.0" in everything
    # The overall row is set off by a rule, and no line is truncated with an ellipsis.
    assert set(lines[-2].replace(" ", "")) == {"-"}
    assert "…" not in text


def test_format_table_columns_line_up(table: pl.DataFrame) -> None:
    lines = format_table(table).splitlines()
    # Right-aligned numeric columns end where the header's column ends.
    end = lines[0].index("queries") + len("queries")
    for line in lines[2:]:
        if set(line.replace(" ", "")) != {"-"}:
            assert line[end - 1].isdigit()
            assert line[end] == " "


def test_format_table_shows_missing_values_as_dash() -> None:
    df = evaluate([QueryResult("a", "day", GT, None, None)])
    day = format_table(df).splitlines()[2]
    assert "0.0 / 0.0 / 0.0" in day
    assert day.rstrip().endswith("-")


def test_thresholds_of_reads_custom_columns() -> None:
    df = evaluate([QueryResult("a", "day", GT, GT, None)], thresholds=((1.0, 1.5), (10.0, 20.0)))
    assert thresholds_of(df) == ((1.0, 1.5), (10.0, 20.0))
    assert "(1m,1.5°) / (10m,20°)" in format_table(df)


def test_not_an_evaluation_table_raises() -> None:
    with pytest.raises(UsageError, match="not an evaluation table"):
        format_table(pl.DataFrame({"x": [1]}))
