"""The report's "where sequences helped and where they hurt": a single-frame run against a
sequence run, query by query, by recall@1's rule."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from logloc.evaluation.ground_truth import GroundTruth
from logloc.pipeline import localize
from logloc.report import write_report
from logloc.report.data import HELPED, HURT, RIGHT, WRONG, QueryRecord, RunData, sequence_effects
from logloc.types import Pose
from tests.report.conftest import Run


def _run(label: str, ranks: list[int | None], seq: int | None) -> RunData:
    records = [
        QueryRecord(gt=GroundTruth(f"cam0/{i}.jpg", "cam0", i, "night" if i % 2 else "sunny", Path("q.mcap"),
                                   Pose.identity()),
                    est_world_from_camera=None, pos_err_m=None, rot_err_deg=None, matched=None, correct=None,
                    first_hit_rank=r)
        for i, r in enumerate(ranks)
    ]
    return RunData(label, Path(f"{label}.txt"), [], pl.DataFrame(), records, sequence_length=seq)


def test_outcomes_query_by_query() -> None:
    single = _run("single", [1, 1, 2, None, 3, 1], 0)
    seq = _run("seq", [1, 4, 1, 1, None, 1], 10)
    (effect,) = sequence_effects([single, seq])
    assert effect.base is single and effect.run is seq
    assert effect.outcome == [RIGHT, HURT, HELPED, HELPED, WRONG, RIGHT]
    assert effect.counts() == {HELPED: 2, HURT: 1, RIGHT: 2, WRONG: 1}
    assert effect.counts("night") == {HELPED: 1, HURT: 1, RIGHT: 1, WRONG: 0}


def test_no_effect_without_both_kinds_of_run() -> None:
    single = _run("single", [1, 2], 0)
    assert sequence_effects([single, _run("other", [2, 1], 0)]) == []
    assert sequence_effects([_run("a", [1, 2], 5), _run("b", [2, 1], 10)]) == []
    # no localized log: whether the run used sequences is unknown
    assert sequence_effects([_run("unknown", [1, 2], None), _run("seq", [2, 1], 5)]) == []
    # the sequence run is compared with the single-frame run, whichever comes first
    (e,) = sequence_effects([_run("seq", [2, 1], 5), single])
    assert e.base is single and e.outcome == [HURT, HELPED]


def test_report_shows_where_sequences_helped_and_hurt(run: Run, tmp_path: Path) -> None:
    loc, poses = tmp_path / "seq.mcap", tmp_path / "seq.txt"
    localize([run.query], run.map, loc, poses, sequence=3)
    out = tmp_path / "rep"
    summary = write_report([run.poses, poses], [run.query], run.map, out, localized=[run.localized, loc],
                           labels=["single", "seq3"], worst=1)
    page = summary.path.read_text()
    assert "<h2>Where sequences helped and where they hurt</h2>" in page
    assert 'src="run2_sequence_effect.png"' in page and (out / "run2_sequence_effect.png").is_file()
    data = json.loads((out / "report.json").read_text())
    (eff,) = data["sequence_effects"]
    assert (eff["run"], eff["single_frame"], eff["sequence_length"]) == ("seq3", "single", 3)
    counts = eff["counts"]["all"]
    r1 = [r["evaluation"]["groups"][-1]["recall@1"] for r in data["runs"]]
    n = sum(counts.values())
    assert n == data["runs"][0]["evaluation"]["groups"][-1]["queries"]
    # the outcomes add up to each run's recall@1
    assert (counts[RIGHT] + counts[HURT]) / n == pytest.approx(r1[0])
    assert (counts[RIGHT] + counts[HELPED]) / n == pytest.approx(r1[1])
    table = page[page.index("<h2>Where sequences"):]
    table = table[table.index('<table class="eval">'):table.index("</table>")]
    last = re.findall(r"<td>(.*?)</td>", re.findall(r"<tr class=\"all[^\"]*\">(.*?)</tr>", table, flags=re.S)[-1])
    assert last[1:4] == ["seq3", "single", str(n)]
    assert float(last[-1]) == pytest.approx(100 * (r1[1] - r1[0]), abs=0.051)
    # a report of single-frame runs has no such section
    plain = write_report([run.poses], [run.query], run.map, tmp_path / "plain", localized=[run.localized])
    assert "Where sequences" not in plain.path.read_text()
    assert not np.any([p.name.endswith("sequence_effect.png") for p in (tmp_path / "plain").iterdir()])
