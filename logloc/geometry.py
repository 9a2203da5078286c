"""Rotation and rigid-transform math on numpy arrays; quaternions are (w, x, y, z)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def quat_normalize(q: ArrayLike) -> F64:
    """Unit quaternion with w >= 0 (one canonical sign per rotation)."""
    arr = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(n)):
        raise ValueError(f"quaternion has zero or non-finite norm: {arr}")
    arr = arr / n
    sign = np.where(arr[..., :1] < 0, -1.0, 1.0)
    return np.asarray(arr * sign, dtype=np.float64)


def quat_multiply(a: ArrayLike, b: ArrayLike) -> F64:
    """Hamilton product a*b (rotation b first, then a)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> F64:
    arr = np.array(q, dtype=np.float64)
    arr[..., 1:] *= -1.0
    return arr


def quat_to_matrix(q: ArrayLike) -> F64:
    """3x3 rotation matrix (or a stack of them) from unit quaternion(s)."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quat(m: ArrayLike) -> F64:
    """Unit quaternion (w >= 0) from a 3x3 rotation matrix (Shepperd's method)."""
    r = np.asarray(m, dtype=np.float64)
    if r.shape != (3, 3):
        raise ValueError(f"expected a 3x3 matrix, got shape {r.shape}")
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return quat_normalize(q)


def slerp(q0: ArrayLike, q1: ArrayLike, t: float) -> F64:
    """Spherical linear interpolation between unit quaternions, t in [0, 1]."""
    a = quat_normalize(q0)
    b = quat_normalize(q1)
    dot = float(np.dot(a, b))
    if dot < 0.0:  # take the short way round
        b = -b
        dot = -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact enough and avoids 0/0
        return quat_normalize(a + t * (b - a))
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    return quat_normalize((np.sin((1 - t) * theta) / s) * a + (np.sin(t * theta) / s) * b)


def rotation_angle_deg(r_a: ArrayLike, r_b: ArrayLike) -> float:
    """Angle in degrees of the relative rotation R_a · R_bᵀ."""
    rel = np.asarray(r_a, dtype=np.float64) @ np.asarray(r_b, dtype=np.float64).T
    c = (np.trace(rel) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


# World coordinates beyond this many metres from zero lose centimetres in float32 (1e9 m: 64 m,
# 1e12 m: 65 km). Maps there keep float64 points, lift depth relative to each camera centre and
# solve about a local origin (logloc.refine); maps nearer zero are written exactly as before.
FAR_M = 1e5


def is_far(xyz: NDArray[np.floating]) -> bool:
    """Whether coordinates (any shape, last axis x y z) reach beyond FAR_M."""
    a = np.asarray(xyz, np.float64)
    return bool(a.size) and bool(np.nanmax(np.abs(a)) > FAR_M)
