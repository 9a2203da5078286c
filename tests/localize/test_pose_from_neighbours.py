"""Pose from top-k neighbours: EWB / BDI / CSI weights and the weighted pose."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.geometry import rotation_angle_deg
from logloc.localize.pose_from_neighbours import (
    interpolate_pose,
    neighbour_weights,
    pose_from_neighbours,
)
from logloc.types import Pose


def _descs() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.standard_normal((4, 32)).astype(np.float32)


def test_weights() -> None:
    nb = _descs()
    q = 0.3 * nb[0] + 0.7 * nb[1]
    np.testing.assert_allclose(neighbour_weights("ewb", q, nb), 0.25)
    np.testing.assert_allclose(neighbour_weights("bdi", q, nb), [0.3, 0.7, 0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(neighbour_weights("top1", q, nb), [1, 0, 0, 0])
    csi = neighbour_weights("csi", nb[2], nb)
    assert csi.argmax() == 2 and csi[2] > 0.99
    for m in ("ewb", "bdi", "csi"):
        w = neighbour_weights(m, q, nb)
        assert w.min() >= 0 and w.sum() == pytest.approx(1.0)
    with pytest.raises(UsageError, match="choose one of"):
        neighbour_weights("median", q, nb)


def test_interpolated_pose() -> None:
    r = np.eye(3)
    a = Pose.from_rt(r, [0.0, 0.0, 0.0])
    yaw = np.array([[np.cos(0.2), -np.sin(0.2), 0], [np.sin(0.2), np.cos(0.2), 0], [0, 0, 1]])
    b = Pose.from_rt(yaw, [2.0, 0.0, 0.0])
    quats = np.stack([a.q_wxyz, -b.q_wxyz])  # the second with its sign flipped: same rotation
    pose = interpolate_pose(np.stack([a.t_xyz, b.t_xyz]), quats, np.array([0.5, 0.5]))
    np.testing.assert_allclose(pose.t_xyz, [1.0, 0.0, 0.0])
    assert rotation_angle_deg(pose.rotation, yaw) == pytest.approx(np.degrees(0.1), abs=1e-6)
    top1 = pose_from_neighbours("top1", _descs()[0], _descs()[:2], np.stack([a.t_xyz, b.t_xyz]), quats)
    np.testing.assert_allclose(top1.t_xyz, a.t_xyz)
