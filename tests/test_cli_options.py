"""The commands' options are their configs' fields (logloc.options): every field has a flag or
says why not, and the CLI with no flag given builds the config's defaults."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
from pathlib import Path
from typing import Any

import pytest

from logloc.cli import build_parser
from logloc.cli_common import Parser
from logloc.cli_options import config_from_args, declared, field_default, flags_of
from logloc.options import CLI
from logloc.stages import (
    BuildMapConfig,
    DescribeConfig,
    EvaluateConfig,
    LocalizeConfig,
    SegmentConfig,
)
from logloc.stages.base import config_record
from logloc.training.seg_config import SegTrainConfig, SegTrainData

# command -> (its config, the arguments it needs besides the config's flags, the config's required
# fields: their values, given to the parser as the field's flag and the value's text)
COMMANDS: dict[str, tuple[type[Any], list[str], dict[str, Any]]] = {
    "build-map": (BuildMapConfig, ["a.mcap", "-o", "out.mcap"], {}),
    "describe": (DescribeConfig, ["a.mcap", "-o", "out.mcap"], {}),
    "evaluate": (EvaluateConfig, ["p.txt"], {"gt_logs": ("g.mcap",)}),
    "localize": (LocalizeConfig, ["q.mcap", "-o", "out.mcap", "--poses", "p.txt"], {"map_path": "m.mcap"}),
    "segment": (SegmentConfig, ["a.mcap", "-o", "out.mcap"], {}),
    "train-seg": (SegTrainConfig, ["a.mcap", "-o", "seg.pt"], {}),
    "train-seg ": (SegTrainData, ["a.mcap", "-o", "seg.pt"], {}),  # the command's second config
}
STAGE_COMMANDS = ("build-map", "describe", "localize", "segment")


def _argv(cls: type[Any], required: dict[str, Any]) -> list[str]:
    """The required fields' values as flags (a tuple: its flag once per item)."""
    out: list[str] = []
    for name, value in required.items():
        for item in value if isinstance(value, tuple) else (value,):
            out += [flags_of(cls)[name][0], str(item)]
    return out


def _subparser(command: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    p = sub.choices[command.strip()]
    assert isinstance(p, Parser)
    return p.complete()  # the config's options are added on first use


@pytest.mark.parametrize("cls", [c for c, _, _ in COMMANDS.values()], ids=lambda c: c.__name__)
def test_every_config_field_declares_its_flag_or_why_not(cls: type[Any]) -> None:
    for f in dataclasses.fields(cls):
        assert CLI in f.metadata, f"{cls.__name__}.{f.name}: declare it with option() or internal()"
        if f.metadata[CLI] is None:
            assert f.metadata.get("why"), f"{cls.__name__}.{f.name}: internal() needs a reason"
        else:
            assert str(f.metadata[CLI]["flag"]).startswith("-") and f.metadata[CLI].get("help")


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_the_cli_exposes_every_flag_and_the_configs_defaults(command: str) -> None:
    cls, argv, required = COMMANDS[command]
    p = _subparser(command)
    strings = {s for a in p._actions for s in a.option_strings}
    for name, flags in flags_of(cls).items():
        for flag in flags:
            assert flag in strings, f"{command}: {cls.__name__}.{name} declares {flag}, the parser lacks it"
    for a in p._actions:  # each generated flag's parser default is the field's (none for built values)
        for f, spec in declared(cls):
            if spec is not None and a.dest == spec.get("dest", f.name) and "built" not in spec \
                    and spec.get("action") != "append" and field_default(f) is not dataclasses.MISSING:
                assert a.default == field_default(f), f"{command} {a.option_strings}: {a.default!r} != {f.name}"
    args = p.parse_args([*argv, *_argv(cls, required)])
    got = config_from_args(cls, args, args.__dict__.get("logs") or args.__dict__.get("queries") or [])
    assert got == cls(**required), f"{command} with no flag given builds another config than the Python API's"


def test_a_field_without_a_declaration_is_refused() -> None:
    @dataclasses.dataclass(frozen=True)
    class Loose:
        knob: int = 3

    with pytest.raises(TypeError, match=r"Loose\.knob"):
        declared(Loose)


def test_flags_given_reach_the_config() -> None:
    p = _subparser("segment")
    args = p.parse_args(["a.mcap", "-o", "o.mcap", "--camera", "front", "--camera", "rear", "--every-n", "3",
                         "--no-colour", "--threads", "2", "--strict", "--checkpoint", "synth"])
    assert config_from_args(SegmentConfig, args, args.logs) == SegmentConfig(
        checkpoint="synth", cameras=("front", "rear"), every_n=3, colour=False, threads=2, strict=True)


def test_evaluate_and_train_seg_flags_reach_their_configs() -> None:
    p = _subparser("evaluate")
    args = p.parse_args(["p.txt", "--gt", "a.mcap", "--gt", "b.mcap", "--localized", "l.mcap", "--by-region",
                         "--name-by", "log", "--gt-topic", "/odom"])
    assert config_from_args(EvaluateConfig, args, []) == EvaluateConfig(
        gt_logs=("a.mcap", "b.mcap"), localized=("l.mcap",), by_region=True, name_by="log", gt_topic="/odom")
    auto = p.parse_args(["p.txt", "--gt", "a.mcap", "--name-by", "auto"])
    assert config_from_args(EvaluateConfig, auto, []).name_by is None  # auto: detected from the pose file
    p = _subparser("train-seg")
    args = p.parse_args(["a.mcap", "-o", "s.pt", "--size", "48x32", "--batch", "2", "--pairs", "1", "--steps", "5",
                         "--label-log", "a.mcap", "--every-n", "2", "--correspondences", "sift"])
    assert config_from_args(SegTrainConfig, args, args.logs) == SegTrainConfig(
        input_size=(48, 32), batch_labeled=2, batch_pairs=1, steps=5)
    assert config_from_args(SegTrainData, args, args.logs) == SegTrainData(
        label_logs=("a.mcap",), every_n=2, correspondences="sift")


def test_train_seg_keywords_default_to_the_declared_options() -> None:
    from logloc.training.segmentation import train_seg

    params = inspect.signature(train_seg).parameters
    for f in dataclasses.fields(SegTrainData):
        assert params[f.name].default == field_default(f), f"train_seg's {f.name} and SegTrainData's disagree"
    assert set(SegTrainData().keywords()) <= set(params)


@pytest.mark.parametrize("command", STAGE_COMMANDS)
def test_the_fleet_config_hash_covers_every_field(command: str) -> None:
    cls, _, required = COMMANDS[command]
    record = config_record(cls(**required))
    assert set(record) == {f.name for f in dataclasses.fields(cls)}
    assert json.loads(json.dumps(record)) == record == config_record(cls(**required))  # JSON, and stable


def test_a_nested_config_or_object_is_recorded_stably() -> None:
    from logloc.refine.localizer import RefineConfig

    a = config_record(LocalizeConfig(map_path="m.mcap", refine_config=RefineConfig(), camera_map={"b": "x", "a": "y"}))
    b = config_record(LocalizeConfig(map_path="m.mcap", refine_config=RefineConfig(), camera_map={"a": "y", "b": "x"}))
    assert a == b and a["refine_config"]["type"] == "RefineConfig" and list(a["camera_map"]) == ["a", "b"]
    assert config_record(DescribeConfig(fit_images=7))["fit_images"] == 7  # not listed by fleet_config, still hashed


def test_a_field_no_fleet_config_lists_still_redoes_the_jobs(tmp_path: Path) -> None:
    from logloc import fleet
    from tests.logfactory import simple_spec, write_log

    logs = [write_log(tmp_path / "logs", "ros2-mcap", simple_spec(n=4), name=f"t{i}") for i in range(2)]
    out, rd = tmp_path / "d.mcap", tmp_path / "rd"
    assert fleet.describe(logs, out, method="thumbnail", run_dir=rd).counts() == {"done": 2}
    assert fleet.describe(logs, out, method="thumbnail", run_dir=rd, resume=True).counts() == {"skipped": 2}
    # DescribeStage.fleet_config does not name batch_size; the config record does
    again = fleet.describe(logs, out, method="thumbnail", run_dir=rd, resume=True, batch_size=3)
    assert again.counts() == {"done": 2}


def test_the_stage_modules_load_only_for_a_stage_command() -> None:
    import subprocess
    import sys

    code = ("import sys; from logloc.cli import build_parser; p = build_parser(); "
            "p.parse_args(['info', 'x.mcap']); print('logloc.stages' in sys.modules); "
            "p.parse_args(['segment', 'x.mcap', '-o', 'y.mcap']); print('logloc.stages' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True"]


def test_report_reads_the_ground_truth_as_evaluate_does() -> None:
    from logloc.cli_eval import REPORT_FIELDS

    def actions(command: str) -> dict[str, tuple[Any, ...]]:
        return {a.dest: (tuple(a.option_strings), a.default, a.choices, a.required)
                for a in _subparser(command)._actions}

    report, evaluate = actions("report"), actions("evaluate")
    for name, spec in declared(EvaluateConfig):
        dest = (spec or {}).get("dest", name)
        if name in REPORT_FIELDS:
            assert report[dest] == evaluate[dest], f"report's {dest} is not evaluate's"
    args = _subparser("report").parse_args(["p.txt", "--map", "m.mcap", "-o", "r", "--gt", "g.mcap",
                                            "--name-by", "auto", "--localized", "l.mcap"])
    assert config_from_args(EvaluateConfig, args, [], only=REPORT_FIELDS) == EvaluateConfig(gt_logs=("g.mcap",))
