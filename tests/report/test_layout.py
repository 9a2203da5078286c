"""The shipped Foxglove layout: valid, complete, adapted to a namespace, written by the CLI."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import pytest

from logloc.cli import main
from logloc.errors import UsageError
from logloc.report import layout_for, read_layout, write_layout

ROOT = Path(__file__).resolve().parents[2]


def _leaves(tree: Any) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    return _leaves(tree["first"]) + _leaves(tree["second"])


def _strings(value: Any) -> list[str]:
    if isinstance(value, dict):
        return [s for k, v in value.items() for s in [k, *_strings(v)]]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    return [value] if isinstance(value, str) else []


def test_shipped_layout_has_image_3d_and_distance_plot() -> None:
    data = read_layout()
    panels = data["configById"]
    assert sorted(_leaves(data["layout"])) == sorted(panels)  # every panel placed, no dangling id
    kinds = {k.split("!")[0] for k in panels}
    assert kinds == {"Image", "3D", "Plot"}
    image = next(v for k, v in panels.items() if k.startswith("Image!"))
    assert image["imageMode"]["imageTopic"] == "/cam0/image_raw/compressed"
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert {"/cam0/logloc/pose", "/cam0/logloc/map_pose"} <= set(three_d["topics"])
    assert all(t["visible"] for t in three_d["topics"].values())
    plotted = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    assert "/cam0/logloc/localization.distances[0]" in plotted


def test_layout_json_is_shipped_as_package_data() -> None:
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "layouts/*.json" in conf["tool"]["setuptools"]["package-data"]["logloc"]
    assert (ROOT / "logloc" / "layouts" / "localized.json").is_file()


def test_namespace_and_topics_are_rewritten() -> None:
    data = layout_for("/robot/front", image_topic="/robot/front/image_color", world_frame="map")
    strings = _strings(data)
    assert not [s for s in strings if s.startswith("/cam0")]
    assert "/robot/front/logloc/localization.distances[0]" in strings
    panels = data["configById"]
    assert next(v for k, v in panels.items() if k.startswith("Image!"))["imageMode"]["imageTopic"] == "/robot/front/image_color"
    assert next(v for k, v in panels.items() if k.startswith("3D!"))["followTf"] == "map"
    with pytest.raises(UsageError, match="namespace"):
        layout_for("cam0/")


def test_cli_layout_writes_valid_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "logloc.json"
    assert main(["layout", "-o", str(out), "--namespace", "/cam1"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    data = json.loads(out.read_text())
    assert "/cam1/logloc/pose" in next(v for k, v in data["configById"].items() if k.startswith("3D!"))["topics"]
    assert main(["layout", "-o", str(tmp_path)]) == 2
    assert "folder" in capsys.readouterr().err
    assert write_layout(tmp_path / "x.json") == tmp_path / "x.json"
