"""Frozen value types that flow between stages: Pose, CameraInfo, ImageFrame, results."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from logloc.geometry import matrix_to_quat, quat_multiply, quat_normalize, quat_to_matrix


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform ``target_from_source``: x_target = R · x_source + t.

    Which frames it maps between is said by the name of the variable or field holding it
    (``world_from_camera``, ``camera_from_world``). Quaternions are (w, x, y, z), unit, w >= 0.
    """

    q_wxyz: NDArray[np.float64]
    t_xyz: NDArray[np.float64]

    def __post_init__(self) -> None:
        q = quat_normalize(np.asarray(self.q_wxyz, dtype=np.float64).reshape(4))
        t = np.asarray(self.t_xyz, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(t)):
            raise ValueError(f"translation is not finite: {t}")
        q.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "q_wxyz", q)
        object.__setattr__(self, "t_xyz", t)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))

    @classmethod
    def from_matrix(cls, m: ArrayLike) -> Pose:
        arr = np.asarray(m, dtype=np.float64)
        return cls(matrix_to_quat(arr[:3, :3]), arr[:3, 3])

    @classmethod
    def from_rt(cls, rotation: ArrayLike, translation: ArrayLike) -> Pose:
        return cls(matrix_to_quat(rotation), np.asarray(translation, dtype=np.float64))

    @property
    def rotation(self) -> NDArray[np.float64]:
        """3x3 rotation matrix."""
        return quat_to_matrix(self.q_wxyz)

    def matrix(self) -> NDArray[np.float64]:
        """4x4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.t_xyz
        return m

    def inverse(self) -> Pose:
        q_inv = self.q_wxyz * np.array([1.0, -1.0, -1.0, -1.0])
        return Pose(q_inv, -(quat_to_matrix(q_inv) @ self.t_xyz))

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: (a_from_b @ b_from_c) = a_from_c."""
        return Pose(
            quat_multiply(self.q_wxyz, other.q_wxyz),
            self.rotation @ other.t_xyz + self.t_xyz,
        )

    def transform_points(self, points: ArrayLike) -> NDArray[np.float64]:
        """Apply to (N, 3) points."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.rotation.T + self.t_xyz

    def allclose(self, other: Pose, atol: float = 1e-9) -> bool:
        same_rot = np.allclose(self.q_wxyz, other.q_wxyz, atol=atol) or np.allclose(
            self.q_wxyz, -other.q_wxyz, atol=atol
        )
        return bool(same_rot and np.allclose(self.t_xyz, other.t_xyz, atol=atol))

    def __repr__(self) -> str:
        q = ", ".join(f"{v:.6g}" for v in self.q_wxyz)
        t = ", ".join(f"{v:.6g}" for v in self.t_xyz)
        return f"Pose(q_wxyz=[{q}], t_xyz=[{t}])"


@dataclass(frozen=True)
class CameraInfo:
    """Intrinsics as in sensor_msgs/CameraInfo (pinhole K, distortion D)."""

    width: int
    height: int
    k: tuple[float, ...]  # row-major 3x3
    d: tuple[float, ...] = ()
    distortion_model: str = ""
    frame_id: str = ""

    @property
    def k_matrix(self) -> NDArray[np.float64]:
        return np.asarray(self.k, dtype=np.float64).reshape(3, 3)


@dataclass(frozen=True)
class ImageFrame:
    """One decoded camera image.

    ``image`` is always an (H, W, 3) uint8 C-contiguous array in RGB channel order, whatever
    the source encoding (mono is replicated, 16-bit is scaled by 1/257, alpha is dropped).
    ``stamp_ns`` is the header stamp; ``log_time_ns`` the time the log recorded the message.
    ``world_from_camera`` is the camera's pose when the log provided one at this stamp.
    ``labels`` is the per-pixel class id image (H, W) uint8 when the log has a label channel
    for this camera and it was asked for.
    """

    camera: str
    namespace: str
    topic: str
    stamp_ns: int
    log_time_ns: int
    frame_id: str
    image: NDArray[np.uint8]
    source: str = ""
    camera_info: CameraInfo | None = None
    world_from_camera: Pose | None = None
    labels: NDArray[np.uint8] | None = None
    extras: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])


QUERY_KEY_SUFFIX = ".jpg"
_KEY_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True, order=True)
class QueryKey:
    """The name of one query image across logloc's outputs: ``<camera>/<stamp_us>.jpg``.

    ``stamp_us`` is the image's header stamp in integer microseconds (floored), as the
    benchmark names images; ``camera`` is the camera's name ("" for a line of a TUM file,
    which names no camera: its name is then ``<stamp_us>.jpg``). Pose files, localized logs,
    evaluation and the report all key queries by this type; order is (camera, stamp).
    """

    camera: str
    stamp_us: int

    @classmethod
    def of(cls, camera: str, stamp_ns: int, log: str = "") -> QueryKey:
        """The key of a camera's image; with ``log`` (a query log's id, localize ``--name-by
        log``) the camera part is ``<log>/<camera>``, so two robots' images never share a key."""
        return cls(f"{log}/{camera}" if log else camera, int(stamp_ns) // 1000)

    @property
    def name(self) -> str:
        return f"{self.camera}/{self.stamp_us}{QUERY_KEY_SUFFIX}" if self.camera else f"{self.stamp_us}{QUERY_KEY_SUFFIX}"

    def __str__(self) -> str:
        return self.name

    @classmethod
    def parse(cls, name: str) -> QueryKey:
        """The key of a name: the camera is everything before the last '/', the stamp the
        stem (``.jpg``, ``.jpeg`` or ``.png``; any other suffix too, as the benchmark allows).

        Raises:
            ValueError: the stem is not an integer number of microseconds.
        """
        camera, _, base = name.rpartition("/")
        stem = base.rsplit(".", 1)[0] if "." in base else base
        try:
            stamp_us = int(stem)
        except ValueError:
            raise ValueError(f"image name {name!r} has no integer microsecond stem") from None
        return cls(camera, stamp_us)

    @staticmethod
    def looks_like(name: str) -> bool:
        """Whether a pose file's first field is an image name (a vl line) rather than a stamp."""
        return name.lower().endswith(_KEY_SUFFIXES)
