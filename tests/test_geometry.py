"""Tests for logloc.geometry and the Pose type in logloc.types."""

from __future__ import annotations

import math

import numpy as np
import pytest

from logloc.geometry import (
    matrix_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    rotation_angle_deg,
    slerp,
)
from logloc.types import Pose


def rz(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def qz(deg: float) -> np.ndarray:
    h = math.radians(deg) / 2
    return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


def random_rotations(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q @ np.diag(np.sign(np.diag(r)))
        if np.linalg.det(q) < 0:
            q[:, 0] *= -1
        out.append(q)
    return out


def test_quat_normalize_unit_and_sign() -> None:
    np.testing.assert_allclose(quat_normalize([2.0, 0.0, 0.0, 0.0]), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(quat_normalize([-1.0, -1.0, 1.0, 1.0]), [0.5, 0.5, -0.5, -0.5])
    stack = quat_normalize(np.array([[0.0, 0.0, 0.0, 3.0], [-4.0, 0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(stack, [[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]])
    for bad in ([0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0], [np.inf, 0.0, 0.0, 1.0]):
        with pytest.raises(ValueError, match="zero or non-finite"):
            quat_normalize(bad)


def test_quat_multiply_hamilton_rules_and_composition() -> None:
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_allclose(quat_multiply(i, j), k)
    np.testing.assert_allclose(quat_multiply(j, i), -k)
    np.testing.assert_allclose(quat_multiply(i, i), [-1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(quat_multiply(qz(30.0), qz(60.0)), qz(90.0), atol=1e-15)
    # Quaternion product composes like matrix product: R(a*b) = R(a) R(b).
    rng = np.random.default_rng(1)
    a, b = quat_normalize(rng.normal(size=4)), quat_normalize(rng.normal(size=4))
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b)),
                               quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)
    np.testing.assert_allclose(quat_multiply(a, quat_conjugate(a)), [1.0, 0.0, 0.0, 0.0],
                               atol=1e-12)


def test_quat_to_matrix_known_rotations() -> None:
    np.testing.assert_allclose(quat_to_matrix(qz(90.0)), rz(90.0), atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(qz(90.0)) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                               atol=1e-15)
    h = math.radians(90.0) / 2
    about_x = quat_to_matrix([math.cos(h), math.sin(h), 0.0, 0.0])
    np.testing.assert_allclose(about_x @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    stack = quat_to_matrix(np.stack([qz(0.0), qz(90.0)]))
    assert stack.shape == (2, 3, 3)
    np.testing.assert_allclose(stack[1], rz(90.0), atol=1e-15)


@pytest.mark.parametrize(
    "r",
    [
        np.eye(3),
        rz(10.0),  # trace > 0 branch
        np.diag([1.0, -1.0, -1.0]),  # 180 degrees about x: r00 largest
        np.diag([-1.0, 1.0, -1.0]),  # about y: r11 largest
        np.diag([-1.0, -1.0, 1.0]),  # about z: r22 largest
        *random_rotations(20),
    ],
)
def test_matrix_to_quat_round_trip(r: np.ndarray) -> None:
    q = matrix_to_quat(r)
    assert q[0] >= 0.0
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(quat_to_matrix(q), r, atol=1e-12)


def test_matrix_to_quat_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError, match="3x3"):
        matrix_to_quat(np.eye(4))


def test_slerp_known_answers() -> None:
    np.testing.assert_allclose(slerp(qz(0.0), qz(90.0), 0.5), qz(45.0), atol=1e-12)
    np.testing.assert_allclose(slerp(qz(0.0), qz(90.0), 0.0), qz(0.0), atol=1e-12)
    np.testing.assert_allclose(slerp(qz(0.0), qz(90.0), 1.0), qz(90.0), atol=1e-12)
    np.testing.assert_allclose(slerp(qz(10.0), qz(40.0), 1 / 3), qz(20.0), atol=1e-12)
    # -q is the same rotation: slerp must still take the 45 degree way, not the 315 one.
    np.testing.assert_allclose(slerp(qz(0.0), -qz(90.0), 0.5), qz(45.0), atol=1e-12)
    # Nearly parallel inputs (the lerp branch) stay on the arc to rounding.
    np.testing.assert_allclose(slerp(qz(0.0), qz(0.002), 0.5), qz(0.001), atol=1e-12)


def test_rotation_angle_deg() -> None:
    assert rotation_angle_deg(rz(30.0), rz(0.0)) == pytest.approx(30.0)
    assert rotation_angle_deg(rz(-170.0), rz(170.0)) == pytest.approx(20.0)
    assert rotation_angle_deg(np.eye(3), np.eye(3)) == 0.0
    assert rotation_angle_deg(np.diag([1.0, -1.0, -1.0]), np.eye(3)) == pytest.approx(180.0)


# --------------------------------------------------------------------------- Pose


def test_pose_applies_rotation_then_translation() -> None:
    a_from_b = Pose(qz(90.0), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(a_from_b.transform_points([[1.0, 0.0, 0.0]]), [[1.0, 3.0, 3.0]],
                               atol=1e-15)
    m = a_from_b.matrix()
    np.testing.assert_allclose(m[:3, :3], rz(90.0), atol=1e-15)
    np.testing.assert_allclose(m[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(m[3], [0.0, 0.0, 0.0, 1.0])
    assert Pose.from_matrix(m).allclose(a_from_b)
    assert Pose.from_rt(rz(90.0), [1.0, 2.0, 3.0]).allclose(a_from_b)


def test_pose_composition_and_inverse() -> None:
    rng = np.random.default_rng(2)
    a_from_b = Pose(rng.normal(size=4), rng.normal(size=3))
    b_from_c = Pose(rng.normal(size=4), rng.normal(size=3))
    a_from_c = a_from_b @ b_from_c
    np.testing.assert_allclose(a_from_c.matrix(), a_from_b.matrix() @ b_from_c.matrix(),
                               atol=1e-12)
    assert (a_from_b @ a_from_b.inverse()).allclose(Pose.identity(), atol=1e-12)
    np.testing.assert_allclose(a_from_b.inverse().matrix(), np.linalg.inv(a_from_b.matrix()),
                               atol=1e-12)
    pts = rng.normal(size=(5, 3))
    np.testing.assert_allclose(a_from_c.transform_points(pts),
                               a_from_b.transform_points(b_from_c.transform_points(pts)),
                               atol=1e-12)


def test_pose_normalizes_and_is_read_only() -> None:
    p = Pose(np.array([-2.0, 0.0, 0.0, 0.0]), [1, 2, 3])  # type: ignore[arg-type]
    np.testing.assert_allclose(p.q_wxyz, [1.0, 0.0, 0.0, 0.0])
    assert p.t_xyz.dtype == np.float64
    with pytest.raises(ValueError):
        p.t_xyz[0] = 5.0
    with pytest.raises(ValueError):
        p.q_wxyz[0] = 5.0
    with pytest.raises(ValueError, match="not finite"):
        Pose(np.array([1.0, 0.0, 0.0, 0.0]), np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError):
        Pose(np.array([0.0, 0.0, 0.0, 0.0]), np.zeros(3))


def test_pose_allclose_treats_q_and_minus_q_alike() -> None:
    a = Pose(np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(3))  # w = 0: the sign is not fixed
    b = Pose(np.array([0.0, -1.0, 0.0, 0.0]), np.zeros(3))
    assert a.allclose(b)
    assert not a.allclose(Pose(np.array([0.0, 1.0, 0.0, 0.0]), np.array([1e-6, 0.0, 0.0])))
    assert not Pose.identity().allclose(Pose(qz(1e-3), np.zeros(3)))


def test_pose_rejects_a_three_value_quaternion() -> None:
    with pytest.raises(ValueError):
        Pose(np.array([1.0, 0.0, 0.0]), np.zeros(3))
