"""The commands still write what they wrote before the stage redesign (tests/golden_outputs.py)."""

from __future__ import annotations

import json

import pytest

from tests.golden_outputs import GOLDEN, comparable_evaluation, generate


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return generate(tmp_path_factory.mktemp("golden"))


@pytest.fixture(scope="module")
def golden() -> dict:
    return json.loads(GOLDEN.read_text(encoding="utf-8"))


def test_same_commands_and_logs(outputs: dict, golden: dict) -> None:
    assert outputs["synth"] == golden["synth"]
    assert set(outputs["files"]) == set(golden["files"])


@pytest.mark.parametrize("name", sorted(json.loads(GOLDEN.read_text(encoding="utf-8"))["files"]))
def test_output_file_matches_golden(outputs: dict, golden: dict, name: str) -> None:
    got, want = outputs["files"][name], golden["files"][name]
    if "messages" in want:
        assert len(got["messages"]) == len(want["messages"]), name
        for i, (g, w) in enumerate(zip(got["messages"], want["messages"], strict=True)):
            assert g == w, f"{name}: message {i} differs"
        assert got["metadata"] == want["metadata"]
        assert got["attachments"] == want["attachments"]
    else:
        assert got == want, f"{name}: pose file differs"


def test_evaluate_and_summaries_match_golden(outputs: dict, golden: dict) -> None:
    assert outputs["evaluate"] == {k: comparable_evaluation(v) for k, v in golden["evaluate"].items()}
    assert outputs["stdout"] == golden["stdout"]


def test_golden_would_catch_a_change(outputs: dict, golden: dict) -> None:
    # the digests are of the content: one pose line changed changes the file's digest
    assert golden["files"]["poses.txt"]["sha256"] != golden["files"]["poses_seq.txt"]["sha256"]
    assert all(len(f["messages"]) > 0 for f in golden["files"].values() if "messages" in f)
