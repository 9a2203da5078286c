"""Sequence matching: recovers known paths (reversed, stops, speed changes, odometry, several
traversals) through noisy distance matrices; causal mode is causal; memory is the window's."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.localize.sequence import (
    SEARCH_FLEX,
    SEARCH_LINES,
    SEARCHES,
    MapRoute,
    RouteSearch,
    SequenceConfig,
    local_contrast,
    match_sequences,
)


def _dips(places: np.ndarray, n: int, noise: float = 0.7, seed: int = 0, width: float = 1.5) -> np.ndarray:
    """(T, N) distances with a dip at map index places[t] (a few images wide, as neighbouring
    map images look alike), under noise strong enough to fool most single frames."""
    rng = np.random.default_rng(seed)
    j = np.arange(n)
    d = 10.0 + noise * rng.standard_normal((len(places), n)) - np.exp(-0.5 * ((j[None, :] - places[:, None]) / width) ** 2)
    return d.astype(np.float32)


def _recall(idx: np.ndarray, truth: np.ndarray, skip: int = 0, tol: int = 2) -> float:
    return float(np.mean(np.abs(idx[skip:, 0] - truth[skip:]) <= tol))


@pytest.mark.parametrize("search", SEARCHES)
def test_sequence_recovers_path_that_single_frames_miss(search: str) -> None:
    truth = np.round(40 + 1.2 * np.arange(80)).astype(np.int64)
    d = _dips(truth.astype(float), 300)
    single = _recall(d.argmin(axis=1)[:, None], truth)
    idx, score = match_sequences(d, SequenceConfig(search=search, length=20), k=3)
    assert single < 0.4
    assert _recall(idx, truth, skip=19) >= 0.9  # once the window is full
    assert idx.shape == (80, 3)
    assert np.all(np.isfinite(score)) and score[40] < -0.5  # the path stands out


@pytest.mark.parametrize("search", SEARCHES)
def test_causal_output_does_not_change_when_frames_are_appended(search: str) -> None:
    truth = np.round(40 + np.arange(60)).astype(np.int64)
    d = _dips(truth.astype(float), 200)
    cfg = SequenceConfig(search=search, length=8)
    a, sa = match_sequences(d[:40], cfg, k=2)
    b, sb = match_sequences(d, cfg, k=2)
    np.testing.assert_array_equal(a, b[:40])
    np.testing.assert_array_equal(sa, sb[:40])


@pytest.mark.parametrize("search", SEARCHES)
def test_two_sided_uses_later_frames(search: str) -> None:
    truth = np.round(40 + np.arange(60)).astype(np.int64)
    d = _dips(truth.astype(float), 200, seed=3)
    causal, _ = match_sequences(d, SequenceConfig(search=search, length=16), k=1)
    two, _ = match_sequences(d, SequenceConfig(search=search, length=16, two_sided=True), k=1)
    # the first frames have no past: causal windows are short there, centred ones are not
    assert _recall(two[:8], truth[:8]) > _recall(causal[:8], truth[:8])
    assert _recall(two, truth) >= 0.9


@pytest.mark.parametrize("search", SEARCHES)
def test_reversed_route_matches_and_needs_reverse(search: str) -> None:
    truth = np.round(250 - 1.5 * np.arange(80)).astype(np.int64)
    d = _dips(truth.astype(float), 300)
    idx, _ = match_sequences(d, SequenceConfig(search=search, length=20), k=1)
    assert _recall(idx, truth, skip=19) >= 0.9
    forward_only, _ = match_sequences(d, SequenceConfig(search=search, length=20, reverse=False), k=1)
    assert _recall(forward_only, truth, skip=19) < 0.5


@pytest.mark.parametrize("search", SEARCHES)
def test_stops_and_double_speed_stretches(search: str) -> None:
    """The query stands still (the same frame repeated) and drives stretches at double speed."""
    places: list[int] = []
    p = 30
    for seg in range(6):
        for _ in range(15):
            places.append(p)
            p += 2 if seg % 3 == 1 else 1
        if seg % 2 == 0:
            places += [places[-1]] * 8  # a stop
    truth = np.array(places)
    d = _dips(truth.astype(float), 300, noise=0.6, seed=5)
    still = np.r_[False, truth[1:] == truth[:-1]]
    # the held frames are the very same image: same distances
    for t in np.flatnonzero(still):
        d[t] = d[t - 1]
    single = _recall(d.argmin(axis=1)[:, None], truth)
    idx, _ = match_sequences(d, SequenceConfig(search=search, length=12), still=still, k=1)
    assert _recall(idx, truth, skip=11, tol=2) >= single + 0.4
    assert _recall(idx, truth, skip=11, tol=2) >= 0.75  # misses: windows across a change of speed
    # without stop handling a stop's repeated rows are taken as motion
    no_stop, _ = match_sequences(d, SequenceConfig(search=search, length=12, stop_ratio=0.0), k=1)
    assert _recall(idx, truth, skip=11, tol=2) > _recall(no_stop, truth, skip=11, tol=2)


@pytest.mark.parametrize("search", SEARCHES)
def test_odometry_follows_speed_changes_with_drift(search: str) -> None:
    rng = np.random.default_rng(2)
    speeds = np.r_[np.full(30, 1.0), np.full(30, 2.6), np.full(30, 0.4)]  # map spacings per frame
    pos = 20 + np.cumsum(speeds)
    truth = np.round(pos).astype(np.int64)
    d = _dips(pos, 300, noise=0.6, seed=7)
    odo = np.cumsum(speeds * 1.04)  # 4% scale drift, metres (map images 1 m apart)
    with_odo, _ = match_sequences(d, SequenceConfig(search=search, length=12), odometry_m=odo, k=1)
    without, _ = match_sequences(d, SequenceConfig(search=search, length=12), k=1)
    assert _recall(with_odo, truth, skip=11, tol=2) >= 0.9
    assert _recall(with_odo, truth, skip=11, tol=2) > _recall(without, truth, skip=11, tol=2)
    del rng


@pytest.mark.parametrize("search", SEARCHES)
def test_query_at_another_frame_rate_with_gaps(search: str) -> None:
    """Map at 10 Hz; the query at 4 Hz with gaps (log time is the clock) loses <= 5 points."""
    t_full = np.arange(0, 60.0, 0.1)  # seconds; the map's rate, 1 place per 0.1 s
    rng = np.random.default_rng(3)
    t_low = np.arange(0, 60.0, 0.25)
    keep = np.ones(t_low.shape[0], bool)
    for at in rng.integers(0, t_low.shape[0] - 12, 6):
        keep[at:at + int(rng.integers(4, 12))] = False  # gaps of 1-3 s
    t_low = t_low[keep]
    n = 700
    route = MapRoute.from_poses(np.c_[np.arange(n, dtype=float), np.zeros((n, 2))],
                                np.arange(n) * 100_000_000)
    results = []
    for t in (t_full, t_low):
        places = 50 + 10.0 * t  # 1 m/s ... as the map: 10 places per second
        truth = np.round(places).astype(np.int64)
        d = _dips(places, n, noise=0.5, seed=8)
        stamps = np.round(t * 1e9).astype(np.int64)
        idx, _ = match_sequences(d, SequenceConfig(search=search, length=10), route=route, stamps_ns=stamps.tolist(), k=1)
        results.append(_recall(idx, truth, skip=9))
    assert results[0] >= 0.95
    assert results[1] >= results[0] - 0.05


@pytest.mark.parametrize("by_distance", [True, False])
def test_column_statistics_cover_travel_not_frames(by_distance: bool) -> None:
    """Each map cell's running statistics forget at the rate the query travels: a query at
    2.5 map spacings per frame keeps 2.5x fewer frames (the same stretch of route) than one
    at the map's rate; counted in frames (the old way) both keep ``column_window`` frames."""
    n, w = 300, 50
    route = MapRoute.by_index(n)  # one metre and one second apart: one cell per second
    rng = np.random.default_rng(0)
    kept = []
    for cells_per_frame in (1.0, 2.5):
        m: RouteSearch[int] = RouteSearch(SequenceConfig(length=3, column_window=w,
                                                                 column_by_distance=by_distance), route)
        for k in range(600):
            m.push(k, rng.random(n).astype(np.float32), int(k * cells_per_frame * 1e9))
        kept.append(m._col_weight if by_distance else min(m._col_n, w))
    if by_distance:
        assert kept[0] == pytest.approx(1 / (1 - np.exp(-1.0 / w)), rel=1e-3)  # ~50 frames
        assert kept[1] == pytest.approx(1 / (1 - np.exp(-2.5 / w)), rel=1e-3)  # ~20 frames
    else:
        assert kept == [w, w]


def test_map_spacing_in_travelled_distance() -> None:
    """A map whose images are unevenly spaced: paths are straight in metres, not rows."""
    x = np.concatenate([np.arange(0, 100, 1.0), np.arange(100, 300, 2.0), np.arange(300, 400, 0.5)])
    n = x.shape[0]
    route = MapRoute.from_poses(np.c_[x, np.zeros((n, 2))], np.arange(n) * 100_000_000)
    assert route.cell_m == pytest.approx(1.0)
    query_x = 50 + 3.0 * np.arange(100)  # constant speed in metres
    truth = np.array([int(np.argmin(np.abs(x - q))) for q in query_x])
    d = _dips(truth.astype(float), n, noise=0.5, seed=4)
    idx, _ = match_sequences(d, SequenceConfig(length=16, clock="frame", velocities=(2.5, 3.0, 3.5)), route=route, k=1)
    pos_err = np.abs(x[idx[15:, 0]] - query_x[15:])
    assert np.mean(pos_err <= 3.0) >= 0.85


@pytest.mark.parametrize("search", SEARCHES)
def test_sequences_never_cross_traversals(search: str) -> None:
    """Two traversals of one route, rows one after the other: in row order traversal 0 ends
    and traversal 1 starts again at x = 0. A path in rows would run on across the boundary."""
    n = 60
    x = np.r_[np.arange(n) * 10.0, np.arange(n) * 10.0]
    trav = np.r_[np.zeros(n, np.int64), np.ones(n, np.int64)]
    stamps = np.r_[np.arange(n), 10_000 + np.arange(n)] * 1_000_000_000
    route = MapRoute.from_poses(np.c_[x, np.zeros((2 * n, 2))], stamps, trav)
    assert len(set(route.image_cell[:n]) & set(route.image_cell[n:])) == 0
    assert route.cells >= 2 * n
    # the query drives x = 400 .. 590 of traversal 1 (rows 100..119): its window's early
    # frames must not be read off traversal 0's rows 40..59
    truth = n + 40 + np.arange(20)
    d = _dips(truth.astype(float), 2 * n, noise=0.4, seed=1)
    idx, _ = match_sequences(d, SequenceConfig(search=search, length=10), route=route,
                             stamps_ns=[i * 1_000_000_000 for i in range(20)], k=1)
    assert np.all(trav[idx[3:, 0]] == 1)  # once the window holds a few frames


@pytest.mark.parametrize("search", SEARCHES)
def test_two_sided_memory_is_the_window(search: str) -> None:
    n, length = 500, 9
    route = MapRoute.by_index(n)
    m: RouteSearch[int] = RouteSearch(SequenceConfig(search=search, length=length, two_sided=True), route)
    rng = np.random.default_rng(0)
    out = []
    for t in range(300):
        out += m.push(t, rng.random(n).astype(np.float32), t * 1_000_000_000)
        assert len(m._rows) <= length
        assert m._flex2 is None or len(m._flex2._held) <= length // 2 + 1
    out += m.finish()
    assert [r.token for r in out] == list(range(300))


def test_local_contrast() -> None:
    row = np.array([5.0, 5.0, 5.0, 1.0, 5.0, 5.0, 5.0])
    z = local_contrast(row, np.ones(7, bool), 2)
    assert z.argmin() == 3 and z[3] < -1.0
    flat = local_contrast(np.full(5, 3.0), np.ones(5, bool), 2)
    assert np.all(flat == 0.0)


@pytest.mark.parametrize("kw", [{"length": 0}, {"length": 5, "velocities": ()}, {"length": 5, "velocities": (0.0,)},
                                {"length": 5, "clock": "gps"}, {"length": 5, "odometry_drift": 1.5},
                                {"length": 5, "ends": -1}, {"length": 5, "search": "hmm"}])
def test_bad_config(kw: dict[str, object]) -> None:
    with pytest.raises(UsageError):
        SequenceConfig(**kw).validate()  # type: ignore[arg-type]


def test_velocity_steps_are_at_most_a_cell_at_the_window_end() -> None:
    """A window that spans more of the route (a query at a lower rate than the map) searches
    a denser set of speeds: between two searched paths, the far end is at most one cell off."""
    n = 400
    route = MapRoute.from_poses(np.c_[np.arange(n, dtype=float), np.zeros((n, 2))], np.arange(n) * 100_000_000)
    m = RouteSearch(SequenceConfig(length=10), route)
    base = m._velocities_for(9.0)  # 10 frames at the map's rate: 0.9 s, 9 cells
    assert base is m._velocities  # the configured 0.5..2.0 in 0.1 steps already suffice
    dense = m._velocities_for(22.5)  # 10 frames at 4 Hz: 2.25 s, 22.5 cells
    fwd = np.sort(dense[dense > 0])
    assert fwd[0] == pytest.approx(0.5) and fwd[-1] == pytest.approx(2.0)
    assert float(np.diff(fwd).max()) * 22.5 <= 1.0 + 1e-9
    assert np.array_equal(dense[dense < 0], -dense[dense > 0])  # reverse kept
    assert m._velocities_for(22.5) is dense  # made once per density
    assert len(m._velocities_for(1e6)) == 2 * 64  # bounded however long the window


def test_variable_speed_paths_follow_speed_changes_that_break_straight_ones() -> None:
    """No odometry, the speed changing every 8 frames between 0.5x, 1x and 2x the map's: a
    straight path through 12 frames fits no window across a change, a flexible one does."""
    speeds = np.tile(np.repeat([1.0, 2.0, 0.5, 1.5], 8), 4)
    pos = 20 + np.cumsum(speeds)
    truth = np.round(pos).astype(np.int64)
    d = _dips(pos, 300, noise=0.6, seed=11)
    flex, _ = match_sequences(d, SequenceConfig(length=12, search=SEARCH_FLEX), k=1)
    lines, _ = match_sequences(d, SequenceConfig(length=12, search=SEARCH_LINES), k=1)
    single = _recall(d.argmin(axis=1)[:, None], truth, skip=11)
    assert _recall(flex, truth, skip=11) >= 0.9
    assert _recall(flex, truth, skip=11) > _recall(lines, truth, skip=11) > single


def test_flex_keeps_no_window_of_rows() -> None:
    n = 500
    m: RouteSearch[int] = RouteSearch(SequenceConfig(length=9), MapRoute.by_index(n))
    rng = np.random.default_rng(0)
    for t in range(50):
        assert len(m.push(t, rng.random(n).astype(np.float32), t * 1_000_000_000)) == 1
        assert len(m._rows) == 0


@pytest.mark.parametrize("forward", [True, False])
def test_predecessors_min_against_brute_force(forward: bool) -> None:
    from logloc.localize.sequence.flex import predecessors_min

    rng = np.random.default_rng(4)
    for _ in range(100):
        n = int(rng.integers(1, 40))
        s = rng.normal(size=n).astype(np.float32)
        lo = int(rng.integers(0, 6))
        hi = lo + int(rng.integers(0, 8))
        want = np.full(n, np.inf, np.float32)
        for j in range(n):
            behind = [j - k if forward else j + k for k in range(lo, hi + 1)]
            behind = [i for i in behind if 0 <= i < n]
            if behind:
                want[j] = s[behind].min()
        np.testing.assert_array_equal(predecessors_min(s, lo, hi, forward), want)


def test_flex_advance_bands() -> None:
    from logloc.localize.sequence.flex import FlexPaths

    f = FlexPaths(np.ones(500, bool), length=10, velocities=(0.5, 2.0), penalty=0.6, reverse=True, max_jump=63)
    assert f._bands(1.0, False, None) == [(1, 1, 0.0), (0, 2, 0.6)]  # the map's rate: 1 cell free
    assert (0, 0, 0.0) in f._bands(1.0, True, None)  # a stop stands still for free
    assert f._bands(2.5, False, None) == [(2, 3, 0.0), (1, 5, 0.6)]  # 4 Hz against a 10 Hz map
    assert f._bands(40.0, False, None) == [(32, 50, 0.0), (20, 63, 0.6)]  # a gap: capped at the jump
    assert f._bands(1000.0, False, None) == []  # too long a gap to bridge: paths start afresh
    assert f._bands(10.0, False, 0.1) == [(9, 11, 0.0)]  # odometry within its drift


@pytest.mark.parametrize("search", SEARCHES)
def test_query_faster_than_the_map(search: str) -> None:
    """A map of one image a second (built with --every-n, say) and a query at 10 Hz: a
    frame's clock advances a tenth of a cell; flexible paths move once a cell has added up."""
    n = 300
    route = MapRoute.from_poses(np.c_[np.arange(n, dtype=float), np.zeros((n, 2))], np.arange(n) * 1_000_000_000)
    t = np.arange(0, 60.0, 0.1)
    places = 50 + t
    d = _dips(places, n, noise=0.6, seed=8)
    idx, _ = match_sequences(d, SequenceConfig(length=10, search=search), route=route,
                             stamps_ns=np.round(t * 1e9).astype(np.int64).tolist(), k=1)
    truth = np.round(places).astype(np.int64)
    assert _recall(d.argmin(axis=1)[:, None], truth) < 0.4
    assert _recall(idx, truth, skip=10) >= 0.92



def test_a_held_frame_is_a_stop_and_a_step_is_not() -> None:
    from logloc.localize.sequence.camera import CameraSequencer

    n, dim = 200, 16
    walk = np.cumsum(np.random.default_rng(0).normal(size=(n, dim)), axis=0).astype(np.float32)
    sq: CameraSequencer[int] = CameraSequencer(SequenceConfig(length=5), walk, "l2",
                                               np.c_[np.arange(n, dtype=float), np.zeros((n, 2))],
                                               np.arange(n, dtype=np.int64) * 1_000_000_000)
    assert not sq._still(walk[50])  # the first frame has nothing before it
    sq._prev = walk[50]
    assert sq._still(walk[50].copy())  # the same image again
    assert not sq._still(walk[51])  # a map step on
