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


def _lab(colour: str) -> tuple[float, float, float]:
    """CIE L*a*b* (D65) of an sRGB '#rrggbb[aa]' colour."""
    assert colour.startswith("#") and len(colour) in (7, 9), colour

    def linear(c: float) -> float:
        return ((c + 0.055) / 1.055) ** 2.4 if c > 0.04045 else c / 12.92

    r, g, b = (linear(int(colour[i:i + 2], 16) / 255) for i in (1, 3, 5))
    x = (0.4124 * r + 0.3576 * g + 0.1805 * b) / 0.95047
    y = 0.2126 * r + 0.7152 * g + 0.0722 * b
    z = (0.0193 * r + 0.1192 * g + 0.9505 * b) / 1.08883

    def f(v: float) -> float:
        return v ** (1 / 3) if v > 0.008856 else 7.787 * v + 16 / 116

    return 116 * f(y) - 16, 500 * (f(x) - f(y)), 200 * (f(y) - f(z))


def test_estimate_truth_and_map_are_arrows_of_colours_a_person_tells_apart() -> None:
    from logloc.report.layout import POSE_COLOURS

    three_d = next(v for k, v in read_layout()["configById"].items() if k.startswith("3D!"))
    topics = three_d["topics"]
    drawn = {"estimate": topics["/cam0/logloc/pose"], "ground truth": topics["/cam0/pose"],
             "map": topics["/cam0/logloc/map_pose"]}
    assert all(s["type"] == "arrow" for s in drawn.values())
    assert {k: s["color"] for k, s in drawn.items()} == POSE_COLOURS
    colours = [_lab(c) for c in POSE_COLOURS.values()]
    for i, a in enumerate(colours):
        for b in colours[i + 1:]:
            # CIE76 delta E: about 2 is just noticeable, above 50 they are different colours
            assert sum((x - y) ** 2 for x, y in zip(a, b, strict=True)) ** 0.5 > 50, (a, b)


def test_gt_topic_names_the_ground_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "layout.json"
    assert main(["layout", "-o", str(out), "--namespace", "/front", "--gt-topic", "/odom"]) == 0
    three_d = next(v for k, v in json.loads(out.read_text())["configById"].items() if k.startswith("3D!"))
    assert set(three_d["topics"]) == {"/front/logloc/pose", "/odom", "/front/logloc/map_pose", "/front/logloc/map_path",
                                      "/front/logloc/map_points"}
    assert three_d["topics"]["/odom"]["color"] == "#009e73ff"
    assert main(["layout", "-o", str(out), "--gt-topic", "odom"]) == 2
    assert "ground-truth topic 'odom'" in capsys.readouterr().err
    with pytest.raises(UsageError, match="logloc's own"):
        layout_for("/cam0", gt_topic="/cam0/logloc/pose")
