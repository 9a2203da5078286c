"""Planar-polygon meshes of the synthetic world: a builder of quads/triangles and the arrays."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Polygon flags (bit set).
GROUND = 1  # lies on z = 0; drawn first, ordered by ground priority instead of depth
ROOF = 2  # upward-facing surface that snow covers
WINDOW = 4  # may be lit at dusk/night
LAMP = 8  # street lamp head: emissive at dusk/night
HEADLIGHT = 16  # car front light
TAILLIGHT = 32  # car rear light
CANOPY = 64  # foliage: takes the season's leaf colour
SIGN_FACE = 128  # retro-reflective sign plate: brighter under headlights

# Ground draw priority (higher is drawn later, on top).
PRIO_TERRAIN = 0
PRIO_SIDEWALK = 2
PRIO_ROAD = 3
PRIO_MARKING = 4


@dataclass(frozen=True, eq=False)
class PolySet:
    """N convex planar polygons, each stored as 4 vertices (a triangle repeats its last).

    ``anchor`` is the point whose camera distance orders the painter's algorithm; a decal
    shares its parent's anchor and draws after it through a higher ``level``. For ground
    polygons ``level`` is the ground priority.
    """

    verts: NDArray[np.float64]  # (N, 4, 3) world
    normals: NDArray[np.float64]  # (N, 3) unit, world
    labels: NDArray[np.uint8]  # (N,)
    albedo: NDArray[np.float32]  # (N, 3) in [0, 1]
    flags: NDArray[np.int32]  # (N,)
    level: NDArray[np.int32]  # (N,)
    anchor: NDArray[np.float64]  # (N, 3)
    rnd: NDArray[np.float32]  # (N,) per-polygon uniform random, e.g. which windows are lit

    def __len__(self) -> int:
        return int(self.verts.shape[0])

    @staticmethod
    def empty() -> PolySet:
        return PolySet(
            np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0, np.uint8),
            np.zeros((0, 3), np.float32), np.zeros(0, np.int32), np.zeros(0, np.int32),
            np.zeros((0, 3)), np.zeros(0, np.float32),
        )

    @staticmethod
    def concat(parts: list[PolySet]) -> PolySet:
        parts = [p for p in parts if len(p)]
        if not parts:
            return PolySet.empty()
        if len(parts) == 1:
            return parts[0]
        return PolySet(
            np.concatenate([p.verts for p in parts]),
            np.concatenate([p.normals for p in parts]),
            np.concatenate([p.labels for p in parts]),
            np.concatenate([p.albedo for p in parts]),
            np.concatenate([p.flags for p in parts]),
            np.concatenate([p.level for p in parts]),
            np.concatenate([p.anchor for p in parts]),
            np.concatenate([p.rnd for p in parts]),
        )

    def select(self, mask: NDArray[Any]) -> PolySet:
        """Subset by boolean mask or index array (indices keep their order)."""
        return PolySet(
            self.verts[mask], self.normals[mask], self.labels[mask], self.albedo[mask],
            self.flags[mask], self.level[mask], self.anchor[mask], self.rnd[mask],
        )


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


class MeshBuilder:
    """Accumulates polygons; ``build()`` returns them as a PolySet."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._verts: list[NDArray[np.float64]] = []
        self._normals: list[NDArray[np.float64]] = []
        self._labels: list[int] = []
        self._albedo: list[NDArray[np.float64]] = []
        self._flags: list[int] = []
        self._level: list[int] = []
        self._anchor: list[NDArray[np.float64]] = []
        self._rnd: list[float] = []
        self.casters: list[NDArray[np.float64]] = []

    def caster(self, pts: ArrayLike) -> None:
        """Record a convex solid's vertices: its projection along the sun is its shadow."""
        self.casters.append(np.asarray(pts, dtype=np.float64).reshape(-1, 3))

    def poly(
        self,
        pts: ArrayLike,
        label: int,
        albedo: ArrayLike,
        *,
        normal: ArrayLike | None = None,
        flags: int = 0,
        level: int = 0,
        anchor: ArrayLike | None = None,
    ) -> None:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        if p.shape[0] == 3:
            p = np.vstack([p, p[2:3]])
        if normal is None:
            n = _unit(np.cross(p[1] - p[0], p[2] - p[0]))
        else:
            n = _unit(np.asarray(normal, dtype=np.float64))
        self._verts.append(p)
        self._normals.append(n)
        self._labels.append(int(label))
        self._albedo.append(np.clip(np.asarray(albedo, dtype=np.float64), 0.0, 1.0))
        self._flags.append(int(flags))
        self._level.append(int(level))
        self._anchor.append(p.mean(axis=0) if anchor is None else np.asarray(anchor, float))
        self._rnd.append(float(self.rng.random()))

    def face(
        self,
        origin: ArrayLike,
        u: ArrayLike,
        v: ArrayLike,
        label: int,
        albedo: ArrayLike,
        *,
        tile: float = 3.0,
        flags: int = 0,
        jitter: float = 0.04,
        windows: WindowStyle | None = None,
    ) -> None:
        """A parallelogram face origin + a·u + b·v (a, b in [0, 1]) split into tiles.

        The normal is u × v. Tiles get a small brightness jitter (texture); with ``windows``
        each tile may carry a darker window decal, so facades differ from place to place.
        """
        o = np.asarray(origin, dtype=np.float64)
        uu = np.asarray(u, dtype=np.float64)
        vv = np.asarray(v, dtype=np.float64)
        n = _unit(np.cross(uu, vv))
        lu, lv = float(np.linalg.norm(uu)), float(np.linalg.norm(vv))
        nu = max(1, int(np.ceil(lu / tile - 1e-6)))
        if windows is not None:
            nv = max(1, int(round(lv / windows.floor_h)))
        else:
            nv = max(1, int(np.ceil(lv / tile - 1e-6)))
        base = np.asarray(albedo, dtype=np.float64)
        du, dv = uu / nu, vv / nv
        for j in range(nv):
            for i in range(nu):
                c0 = o + du * i + dv * j
                quad = [c0, c0 + du, c0 + du + dv, c0 + dv]
                shade = 1.0 + jitter * float(self.rng.standard_normal())
                anchor = c0 + 0.5 * (du + dv)
                self.poly(quad, label, base * shade, normal=n, flags=flags, anchor=anchor)
                if windows is None or self.rng.random() > windows.density:
                    continue
                shop = windows.shop and j == 0
                fw = windows.shop_w if shop else windows.w
                fh = windows.shop_h if shop else windows.h
                lo = 0.08 if shop else windows.sill
                wc = anchor + du * 0.0 - 0.5 * du * fw + dv * (lo - 0.5) + n * 0.03
                wq = [wc, wc + du * fw, wc + du * fw + dv * fh, wc + dv * fh]
                wcol = np.asarray(windows.color) * (1.0 + 0.15 * float(self.rng.standard_normal()))
                self.poly(wq, label, wcol, normal=n, flags=WINDOW, level=1, anchor=anchor)

    def box(
        self,
        center_xy: ArrayLike,
        z0: float,
        length: float,
        width: float,
        height: float,
        yaw: float,
        label: int,
        albedo: ArrayLike,
        *,
        tile: float = 3.0,
        top_flags: int = ROOF,
        windows: WindowStyle | None = None,
        top_albedo: ArrayLike | None = None,
        top: bool = True,
        jitter: float = 0.04,
    ) -> None:
        """An upright box (length along yaw, width across), bottom face omitted."""
        c = np.array([center_xy[0], center_xy[1], z0], dtype=np.float64)  # type: ignore[index]
        a = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        b = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        e = np.array([0.0, 0.0, height])
        hl, hw = 0.5 * length, 0.5 * width
        foot = [c + sa * a * hl + sb * b * hw for sa in (-1, 1) for sb in (-1, 1)]
        self.caster(foot + [f + e for f in foot])
        kw = {"tile": tile, "windows": windows, "jitter": jitter}
        self.face(c + a * hl - b * hw, b * width, e, label, albedo, **kw)  # type: ignore[arg-type]
        self.face(c - a * hl + b * hw, -b * width, e, label, albedo, **kw)  # type: ignore[arg-type]
        self.face(c + b * hw + a * hl, -a * length, e, label, albedo, **kw)  # type: ignore[arg-type]
        self.face(c - b * hw - a * hl, a * length, e, label, albedo, **kw)  # type: ignore[arg-type]
        if top:
            ta = albedo if top_albedo is None else top_albedo
            self.face(c - a * hl - b * hw + e, a * length, b * width, label, ta,
                      tile=max(tile, 6.0), flags=top_flags, jitter=jitter)

    def beam(
        self, p0: ArrayLike, p1: ArrayLike, radius: float, label: int, albedo: ArrayLike
    ) -> None:
        """A square prism from p0 to p1 (tree trunks and branches), capped at p1."""
        a = np.asarray(p0, dtype=np.float64)
        b = np.asarray(p1, dtype=np.float64)
        d = _unit(b - a)
        ref = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = _unit(np.cross(d, ref))
        e2 = np.cross(d, e1)
        offs = [radius * (np.cos(t) * e1 + np.sin(t) * e2)
                for t in np.arange(4) * (np.pi / 2) + np.pi / 4]
        self.caster([a + o for o in offs] + [b + o * 0.7 for o in offs])
        for k in range(4):
            o0, o1 = offs[k], offs[(k + 1) % 4]
            n = _unit(o0 + o1)
            self.poly([a + o0, a + o1, b + o1 * 0.7, b + o0 * 0.7], label, albedo, normal=n)
        self.poly([b + o * 0.7 for o in offs], label, albedo, normal=d)

    def blob(
        self,
        center: ArrayLike,
        radius: float,
        label: int,
        albedo: ArrayLike,
        *,
        squash: float = 0.85,
        flags: int = CANOPY,
    ) -> None:
        """A low-poly irregular icosahedron (tree canopy, bush)."""
        c = np.asarray(center, dtype=np.float64)
        radii = radius * (0.85 + 0.3 * self.rng.random(12))
        verts = _ICO_VERTS * radii[:, None] * np.array([1.0, 1.0, squash])
        base = np.asarray(albedo, dtype=np.float64)
        self.caster(verts + c)
        for f in _ICO_FACES:
            p = verts[f] + c
            n = _unit(np.cross(p[1] - p[0], p[2] - p[0]))
            if np.dot(n, p.mean(axis=0) - c) < 0:
                n = -n
            # Faces turned up catch more sky light: a cheap hint of volume.
            shade = 0.8 + 0.25 * n[2] + 0.08 * float(self.rng.standard_normal())
            self.poly(p, label, base * shade, normal=n, flags=flags)

    def build(self) -> PolySet:
        if not self._verts:
            return PolySet.empty()
        return PolySet(
            np.asarray(self._verts, dtype=np.float64),
            np.asarray(self._normals, dtype=np.float64),
            np.asarray(self._labels, dtype=np.uint8),
            np.asarray(self._albedo, dtype=np.float32),
            np.asarray(self._flags, dtype=np.int32),
            np.asarray(self._level, dtype=np.int32),
            np.asarray(self._anchor, dtype=np.float64),
            np.asarray(self._rnd, dtype=np.float32),
        )


@dataclass(frozen=True)
class WindowStyle:
    """Window grid of a facade: fractions of a tile, colour, and how many tiles have one."""

    w: float = 0.5
    h: float = 0.55
    sill: float = 0.3
    floor_h: float = 3.0
    density: float = 0.9
    color: tuple[float, float, float] = (0.16, 0.19, 0.24)
    shop: bool = False
    shop_w: float = 0.8
    shop_h: float = 0.7


def _icosahedron() -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    phi = (1.0 + 5.0**0.5) / 2.0
    v = np.array(
        [[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0],
         [0, -1, phi], [0, 1, phi], [0, -1, -phi], [0, 1, -phi],
         [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]], dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    # Rotate so no vertex sits exactly on top (a flatter, more tree-like silhouette).
    return v[:, [0, 2, 1]], f


_ICO_VERTS, _ICO_FACES = _icosahedron()
