"""Sequence matching: recovers a known path through a distance matrix; causal mode is causal."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.localize.sequence import (
    CausalSequenceMatcher,
    SequenceConfig,
    contrast_normalise,
    match_sequences,
)


def _path_matrix(t: int = 80, n: int = 300, v: float = 1.25, start: int = 40, noise: float = 0.7,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(T, N) distances with a dip along map index start + v*t, under strong noise.

    The dip is a few map images wide, as neighbouring map images look alike in real logs.
    """
    rng = np.random.default_rng(seed)
    centre = start + v * np.arange(t)
    truth = np.round(centre).astype(np.int64)
    j = np.arange(n)
    d = 10.0 + noise * rng.standard_normal((t, n)) - np.exp(-0.5 * ((j[None, :] - centre[:, None]) / 1.5) ** 2)
    return d.astype(np.float32), truth


def test_sequence_recovers_path_that_single_frames_miss() -> None:
    d, truth = _path_matrix()
    single = np.mean(np.abs(d.argmin(axis=1) - truth) <= 1)
    _, idx = match_sequences(d, SequenceConfig(length=20), k=3)
    settled = slice(19, None)  # once the window is full
    seq = np.mean(np.abs(idx[settled, 0] - truth[settled]) <= 1)
    assert single < 0.3
    assert seq >= 0.9
    assert idx.shape == (80, 3)


def test_causal_output_does_not_change_when_frames_are_appended() -> None:
    d, _ = _path_matrix(t=40, seed=3)
    config = SequenceConfig(length=10)
    s_full, i_full = match_sequences(d, config, k=5)
    for t in (0, 4, 9, 25):
        s_part, i_part = match_sequences(d[: t + 1], config, k=5)
        np.testing.assert_array_equal(i_part[t], i_full[t])
        np.testing.assert_allclose(s_part[t], s_full[t])
    # the streaming matcher, fed in uneven chunks, gives the same results
    matcher = CausalSequenceMatcher(config)
    chunks = [matcher.push(d[a:b], k=5) for a, b in ((0, 1), (1, 7), (7, 23), (23, 40))]
    np.testing.assert_array_equal(np.concatenate([c[1] for c in chunks]), i_full)


def test_two_sided_uses_later_frames() -> None:
    d, truth = _path_matrix(seed=5)
    config = SequenceConfig(length=20, two_sided=True)
    _, idx = match_sequences(d, config)
    # early frames get a window from the frames after them; causal ones have few frames
    _, causal = match_sequences(d, SequenceConfig(length=20))
    assert np.mean(np.abs(idx[:10, 0] - truth[:10]) <= 2) >= 0.9
    assert np.mean(np.abs(causal[:10, 0] - truth[:10]) <= 2) <= 0.7
    # and so output at t depends on later frames: not causal
    d2 = d.copy()
    d2[15:] = d2[15:, ::-1]
    assert not np.array_equal(match_sequences(d2, config)[1][5], idx[5])


def test_reverse_velocity_matches_a_log_driven_backwards() -> None:
    d, truth = _path_matrix(v=-1.0, start=250, seed=7)
    _, fwd = match_sequences(d, SequenceConfig(length=20))
    _, both = match_sequences(d, SequenceConfig(length=20, velocities=(-1.0, 1.0)))
    assert np.mean(np.abs(both[19:, 0] - truth[19:]) <= 1) >= 0.9
    assert np.mean(np.abs(fwd[19:, 0] - truth[19:]) <= 1) < 0.5


def test_contrast_normalise() -> None:
    row = np.full((1, 50), 7.0, dtype=np.float32)
    np.testing.assert_array_equal(contrast_normalise(row, 5), 0.0)  # flat: no evidence anywhere
    row[0, 20] = 3.0
    out = contrast_normalise(row, 5)
    assert out[0].argmin() == 20 and out[0, 20] < -2.0
    np.testing.assert_array_equal(contrast_normalise(row, 0), row)


def test_bad_config() -> None:
    with pytest.raises(UsageError, match="--sequence"):
        match_sequences(np.zeros((3, 3), np.float32), SequenceConfig(length=0))
    with pytest.raises(UsageError, match="two-sided"):
        CausalSequenceMatcher(SequenceConfig(length=3, two_sided=True))
