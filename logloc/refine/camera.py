"""Camera models from sensor_msgs/CameraInfo: pinhole K with plumb_bob, rational_polynomial
or equidistant (fisheye) distortion; pixels <-> normalised image coordinates."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from logloc.errors import LoglocError
from logloc.types import CameraInfo

PINHOLE = "pinhole"
PLUMB_BOB = "plumb_bob"
RATIONAL = "rational_polynomial"
EQUIDISTANT = "equidistant"
MODELS = (PINHOLE, PLUMB_BOB, RATIONAL, EQUIDISTANT)
# Names other tools write for the same models.
_ALIASES = {"": PLUMB_BOB, "fisheye": EQUIDISTANT, "kannala_brandt": EQUIDISTANT, "radtan": PLUMB_BOB}
_N_COEFFS = {PINHOLE: 0, PLUMB_BOB: 5, RATIONAL: 8, EQUIDISTANT: 4}
_NEWTON_STEPS = 20


class CameraModelError(LoglocError):
    """A CameraInfo that cannot be used as a camera model (zero focal length, unknown model)."""


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics plus a distortion model; ``dist`` has the model's coefficient count
    (plumb_bob k1 k2 p1 p2 k3; rational_polynomial k1 k2 p1 p2 k3 k4 k5 k6; equidistant k1..k4)."""

    model: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = ()

    @property
    def k_matrix(self) -> NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def focal(self) -> float:
        return 0.5 * (self.fx + self.fy)

    @property
    def distorted(self) -> bool:
        return self.model != PINHOLE and any(v != 0.0 for v in self.dist)

    def to_dict(self) -> dict[str, object]:
        return {"model": self.model, "width": self.width, "height": self.height, "fx": self.fx,
                "fy": self.fy, "cx": self.cx, "cy": self.cy, "dist": list(self.dist)}

    @staticmethod
    def from_dict(d: dict[str, object]) -> CameraModel:
        dist = d.get("dist", [])
        assert isinstance(dist, list)
        return CameraModel(str(d["model"]), int(d["width"]), int(d["height"]),  # type: ignore[call-overload]
                           float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),  # type: ignore[arg-type]
                           tuple(float(v) for v in dist))

    def undistort(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Pixel coordinates (N, 2) -> normalised coordinates (x/z, y/z) (N, 2)."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if px.shape[0] == 0:
            return px.copy()
        if not self.distorted:
            return np.stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy], axis=1)
        # Newton's method on distort(x) = px, started at the pinhole inverse; the Jacobian by
        # central differences keeps one solver for every model.
        target = px
        xy = np.stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy], axis=1)
        if self.model == EQUIDISTANT:
            r = np.hypot(xy[:, 0], xy[:, 1])
            start = np.where(r > 1e-12, np.tan(np.minimum(r, 1.5)) / np.maximum(r, 1e-12), 1.0)
            xy = xy * start[:, None]  # undistorted radius of the undistorted-fisheye guess
        h = 1e-6
        for _ in range(_NEWTON_STEPS):
            f = self.distort(xy) - target
            jx = (self.distort(xy + [h, 0.0]) - self.distort(xy - [h, 0.0])) / (2 * h)
            jy = (self.distort(xy + [0.0, h]) - self.distort(xy - [0.0, h])) / (2 * h)
            det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
            det = np.where(np.abs(det) > 1e-12, det, 1e-12)
            dx = (jy[:, 1] * f[:, 0] - jy[:, 0] * f[:, 1]) / det
            dy = (-jx[:, 1] * f[:, 0] + jx[:, 0] * f[:, 1]) / det
            xy = xy - np.stack([dx, dy], axis=1)
            if float(np.max(np.abs(f))) < 1e-9:
                break
        return xy

    def distort(self, normalised: ArrayLike) -> NDArray[np.float64]:
        """Normalised coordinates (N, 2) -> pixel coordinates (N, 2)."""
        xy = np.asarray(normalised, dtype=np.float64).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        if self.distorted and self.model == EQUIDISTANT:
            k1, k2, k3, k4 = self.dist
            r = np.hypot(x, y)
            th = np.arctan(r)
            th2 = th * th
            thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
            scale = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
            xd, yd = x * scale, y * scale
        elif self.distorted:
            c = list(self.dist) + [0.0] * (8 - len(self.dist))
            k1, k2, p1, p2, k3, k4, k5, k6 = c
            r2 = x * x + y * y
            radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        else:
            xd, yd = x, y
        return np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=1)

    def project(self, points_camera: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Camera-frame points (N, 3) -> (pixels (N, 2), in front of the camera (N,))."""
        p = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        front = z > 1e-9
        zs = np.where(front, z, 1.0)
        return self.distort(p[:, :2] / zs[:, None]), front


def camera_model(info: CameraInfo) -> CameraModel:
    """The camera model of a CameraInfo.

    Raises:
        CameraModelError: zero or non-finite focal length, a size of zero, an unknown
            distortion model with non-zero coefficients.
    """
    k = tuple(info.k)
    if len(k) != 9:
        raise CameraModelError(f"camera info of frame '{info.frame_id}' has {len(k)} K values, not 9")
    fx, cx, fy, cy = k[0], k[2], k[4], k[5]
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise CameraModelError(
            f"camera info of frame '{info.frame_id}' has no usable intrinsics (fx={fx}, fy={fy}; all-zero K?)")
    if info.width <= 0 or info.height <= 0:
        raise CameraModelError(f"camera info of frame '{info.frame_id}' has image size {info.width}x{info.height}")
    name = info.distortion_model.strip().lower()
    name = _ALIASES.get(name, name)
    d = tuple(float(v) for v in info.d)
    if not all(math.isfinite(v) for v in d):
        raise CameraModelError(f"camera info of frame '{info.frame_id}' has non-finite distortion {d}")
    if name not in _N_COEFFS:
        if any(d):
            raise CameraModelError(
                f"camera info of frame '{info.frame_id}': unknown distortion model '{info.distortion_model}' "
                f"(known: {', '.join(m for m in MODELS if m != PINHOLE)})")
        name = PINHOLE
    n = _N_COEFFS[name]
    if name == PLUMB_BOB and len(d) > 5 and any(d[5:]):
        name, n = RATIONAL, 8  # 8 coefficients under the plumb_bob name: OpenCV's rational model
    coeffs = tuple(list(d[:n]) + [0.0] * (n - len(d[:n])))
    if not any(coeffs):
        name, coeffs = PINHOLE, ()
    return CameraModel(name, int(info.width), int(info.height), float(fx), float(fy), float(cx), float(cy), coeffs)


def scaled(model: CameraModel, width: int, height: int) -> CameraModel:
    """The model for images of another size than the CameraInfo's (same field of view)."""
    if (width, height) == (model.width, model.height):
        return model
    sx, sy = width / model.width, height / model.height
    return CameraModel(model.model, width, height, model.fx * sx, model.fy * sy,
                       (model.cx + 0.5) * sx - 0.5, (model.cy + 0.5) * sy - 0.5, model.dist)
