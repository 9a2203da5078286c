"""A query's pose from its retrieved map images: the top-1's, or a weighted top-k average.

Weightings follow the names kapture-localization uses for pose approximation (written
here from their definitions, not their code):

- ``ewb`` equal weighted barycenter: w_i = 1/k.
- ``bdi`` barycentric descriptor interpolation: the weights, non-negative and summing to 1,
  whose combination of the neighbours' descriptors is closest (L2) to the query's.
- ``csi`` cosine similarity interpolation: w_i proportional to max(cos(q, d_i), 0)^alpha.

Positions are the weighted mean of the neighbours' camera centres; rotations the weighted
mean of their quaternions (signs aligned to the top-1's), normalised — a good average for
the nearby rotations of neighbouring map images.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.types import Pose

POSE_TOP1 = "top1"
POSE_METHODS = (POSE_TOP1, "ewb", "bdi", "csi")
CSI_ALPHA = 8.0


def _project_simplex(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Euclidean projection onto {w >= 0, sum w = 1} (sort-based)."""
    u = np.sort(v)[::-1]
    css = np.cumsum(u) - 1.0
    ks = np.arange(1, v.size + 1)
    rho = int(np.nonzero(u - css / ks > 0)[0][-1])
    return np.maximum(v - css[rho] / (rho + 1), 0.0)


def _bdi_weights(q: NDArray[np.float64], nb: NDArray[np.float64], iters: int = 200) -> NDArray[np.float64]:
    # min |q - w @ nb|^2 on the simplex by projected gradient on the k x k Gram matrix
    gram = nb @ nb.T
    lin = nb @ q
    step = 1.0 / max(float(np.linalg.eigvalsh(gram)[-1]), 1e-12)
    w = np.full(nb.shape[0], 1.0 / nb.shape[0])
    for _ in range(iters):
        w = _project_simplex(w - step * (gram @ w - lin))
    return w


def neighbour_weights(method: str, query: NDArray[np.float32], neighbours: NDArray[np.float32]) -> NDArray[np.float64]:
    """(k,) non-negative weights summing to 1 for the neighbours (k, D) of one query (D,).

    Raises:
        UsageError: unknown method.
    """
    k = neighbours.shape[0]
    if method not in POSE_METHODS:
        raise UsageError(f"unknown pose method '{method}'; choose one of: {', '.join(POSE_METHODS)}")
    if method == POSE_TOP1 or k == 1:
        w = np.zeros(k)
        w[0] = 1.0
        return w
    q = np.asarray(query, dtype=np.float64)
    nb = np.asarray(neighbours, dtype=np.float64)
    if method == "ewb":
        return np.full(k, 1.0 / k)
    if method == "bdi":
        return _bdi_weights(q, nb)
    cos = nb @ q / np.maximum(np.linalg.norm(nb, axis=1) * np.linalg.norm(q), 1e-12)
    w = np.maximum(cos, 0.0) ** CSI_ALPHA
    if not w.sum() > 0:
        return np.full(k, 1.0 / k)
    return w / w.sum()


def interpolate_pose(positions: NDArray[np.float64], quats_wxyz: NDArray[np.float64], weights: NDArray[np.float64]) -> Pose:
    """world_from_camera from neighbours' camera centres (k, 3), rotations (k, 4) and weights."""
    w = np.asarray(weights, dtype=np.float64)
    t = (w[:, None] * positions).sum(axis=0)
    q = np.asarray(quats_wxyz, dtype=np.float64).copy()
    q[(q @ q[0]) < 0] *= -1.0  # q and -q are one rotation; align to the top-1 before averaging
    qm = (w[:, None] * q).sum(axis=0)
    norm = float(np.linalg.norm(qm))
    return Pose(q[0] if norm < 1e-12 else qm / norm, t)


def pose_from_neighbours(
    method: str,
    query: NDArray[np.float32],
    neighbour_descriptors: NDArray[np.float32],
    positions: NDArray[np.float64],
    quats_wxyz: NDArray[np.float64],
) -> Pose:
    """The query's world_from_camera from its neighbours, best first (top-1 first)."""
    w = neighbour_weights(method, query, neighbour_descriptors)
    return interpolate_pose(positions, quats_wxyz, w)
