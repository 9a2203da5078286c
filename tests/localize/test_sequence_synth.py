"""Sequences on synthetic logs that stop, change speed and drive the route backwards: never
worse than single frames, and well ahead where single frames are weak (night, snow)."""

from __future__ import annotations

from pathlib import Path

import pytest

from logloc.pipeline import build_map, evaluate, localize
from logloc.synth import SynthConfig, generate

WEAK = ("night", "snow+no_foliage+snow_cover")


def _recall(q: Path, mp: Path, out: Path, n: int) -> float:
    loc, poses = out / f"{q.stem}_{n}.mcap", out / f"{q.stem}_{n}.txt"
    localize([q], mp, loc, poses, sequence=n)
    table = evaluate(poses, [q], localized=[loc])
    return float(table.filter(table["condition"] == "all")["recall@1"][0])


@pytest.fixture(scope="module")
def motion_world(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path]]:
    root = tmp_path_factory.mktemp("motion")
    paths = generate(root, SynthConfig(frames=80, width=160, height=120,
                                       query_conditions=("sunny", *WEAK),
                                       query_motion=("stops", "speed", "reverse")))
    build_map([paths[0]], root / "map.mcap", method="thumbnail")
    queries = {cond: next(q for q in paths[1:] if cond in q.name) for cond in ("sunny", *WEAK)}
    return root, queries


@pytest.mark.slow
@pytest.mark.parametrize("condition", ["sunny", *WEAK])
def test_sequences_with_stops_speed_changes_and_reversed_route(
        motion_world: tuple[Path, dict[str, Path]], condition: str) -> None:
    root, queries = motion_world
    q = queries[condition]
    single = _recall(q, root / "map.mcap", root, 1)
    seq = _recall(q, root / "map.mcap", root, 10)
    assert seq >= single, (q.name, single, seq)
    if condition in WEAK:
        assert seq >= single + 0.10, f"{q.name}: {single:.3f} -> {seq:.3f}"


@pytest.mark.slow
def test_query_motion_plans(tmp_path: Path) -> None:
    """The motions are in the ground truth: a stop holds the pose, reverse runs backwards."""
    from logloc.io.log import PoseSpec, open_log

    paths = generate(tmp_path, SynthConfig(frames=40, width=64, height=48, query_conditions=("sunny",),
                                           query_motion=("stops", "reverse"), dynamic=False))
    with open_log([paths[1]]) as lg:
        xs = [f.world_from_camera.t_xyz for f in lg.frames(poses=PoseSpec(), decode=False)
              if f.world_from_camera is not None]
    with open_log([paths[0]]) as lg:
        ref = [f.world_from_camera.t_xyz for f in lg.frames(poses=PoseSpec(), decode=False)
               if f.world_from_camera is not None]
    import numpy as np

    steps = np.linalg.norm(np.diff(np.array(xs), axis=0), axis=1)
    assert np.sum(steps < 1e-6) >= 4  # standing still
    # driving backwards: the query starts near the map's end and ends near its start
    assert np.linalg.norm(xs[0] - ref[-1]) < np.linalg.norm(xs[0] - ref[0])
    assert np.linalg.norm(xs[-1] - ref[0]) < np.linalg.norm(xs[-1] - ref[-1])
