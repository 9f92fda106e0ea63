"""A vectorised software renderer for synthetic scenes: Lambert + ambient shading, painter's
algorithm (depth-sorted ``cv2.fillConvexPoly``), back-face culling, a textured ground plane,
distant buildings, sky, and box-shaped occluders. World: Y up; cameras OpenCV."""

from __future__ import annotations

import cv2
import numpy as np

from ..geometry.camera import Intrinsics
from ..io.raster import NEAR, SUBPIX, Mesh, paint_meshes

# body parts by the SMPL joint that dominates a vertex's skinning
_PART_OF_JOINT = {
    0: "trousers",
    1: "trousers",
    2: "trousers",
    4: "trousers",
    5: "trousers",
    7: "shoes",
    8: "shoes",
    10: "shoes",
    11: "shoes",
    3: "shirt",
    6: "shirt",
    9: "shirt",
    13: "shirt",
    14: "shirt",
    16: "shirt",
    17: "shirt",
    18: "sleeve",
    19: "sleeve",
    12: "skin",
    15: "skin",
    20: "skin",
    21: "skin",
    22: "skin",
    23: "skin",
}

SKIN_TONES = np.array([[224, 189, 160], [198, 146, 110], [160, 110, 80], [110, 72, 50], [241, 210, 185]])
HAIR = np.array([[30, 25, 20], [70, 45, 25], [140, 100, 60], [200, 170, 110], [90, 90, 90]])


def person_face_colors(
    weights: np.ndarray, v_template: np.ndarray, faces: np.ndarray, head_joint_y: float, rng: np.random.Generator
) -> np.ndarray:
    """Per-face RGB of a dressed person: skin, hair, shirt (+ sleeves), trousers, shoes."""
    part = np.array([_PART_OF_JOINT[int(j)] for j in weights.argmax(1)])
    shirt = rng.uniform(20, 235, 3)
    long_sleeves = rng.uniform() < 0.5
    palette = {
        "skin": SKIN_TONES[rng.integers(len(SKIN_TONES))].astype(float),
        "shirt": shirt,
        "trousers": rng.uniform(15, 160, 3) * np.array([0.8, 0.85, 1.0]),
        "shoes": rng.uniform(10, 90, 3),
    }
    palette["sleeve"] = shirt if long_sleeves else palette["skin"]
    vc = np.stack([palette[p] for p in part])
    # hair: head vertices above the eyes and not on the face
    head = part == "skin"
    hair = head & (v_template[:, 1] > head_joint_y + 0.02) & (v_template[:, 2] < v_template[head, 2].max() - 0.06)
    vc[hair] = HAIR[rng.integers(len(HAIR))]
    return vc[faces].mean(1)


def box_mesh(centre: np.ndarray, size: np.ndarray, yaw: float, color) -> Mesh:
    """An axis-aligned box (size = x, y, z extents) turned by ``yaw`` about Y; bottom at centre y."""
    x, y, z = size / 2
    corners = np.array([[sx * x, (sy + 1) * y, sz * z] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    v = corners @ R.T + centre
    # outward-wound quads (index = 4*sx + 2*sy + sz over {0,1})
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for a, b, cc, d in quads for t in ((a, b, cc), (a, cc, d))])
    return Mesh(v, tris, np.broadcast_to(np.asarray(color, float), (len(tris), 3)).copy())


class Background:
    """Sky, a checker-textured ground plane and a ring of distant buildings for one scene."""

    def __init__(self, rng: np.random.Generator):
        self.sky_top = rng.uniform([90, 130, 190], [160, 190, 240])
        self.sky_bottom = rng.uniform([180, 190, 200], [235, 235, 240])
        base = rng.uniform(60, 170, 3)
        self.ground = np.stack([base, base * rng.uniform(0.75, 0.92)])
        self.tile = rng.uniform(0.6, 1.6)
        # ground tiles over a 50 m square, with per-tile brightness noise
        n = int(50 / self.tile)
        gx, gz = np.meshgrid(np.arange(n) - n // 2, np.arange(n) - n // 2, indexing="ij")
        self.tiles_ij = np.stack([gx.ravel(), gz.ravel()], 1)
        self.tile_shade = rng.uniform(0.9, 1.1, len(self.tiles_ij))
        buildings = []
        for a in np.linspace(0, 2 * np.pi, int(rng.integers(7, 12)), endpoint=False):
            a += rng.uniform(-0.2, 0.2)
            d = rng.uniform(16, 24)
            size = rng.uniform([5, 4, 4], [12, 14, 8])
            col = rng.uniform(70, 220, 3)
            buildings.append(box_mesh(np.array([d * np.sin(a), 0.0, d * np.cos(a)]), size, a, col))
        self.buildings = buildings

    def ground_polygons(self):
        """(N,4,3) world corners and (N,3) colours of the ground tiles."""
        i, j = self.tiles_ij[:, 0], self.tiles_ij[:, 1]
        t = self.tile
        corners = np.stack(
            [
                np.stack([i * t, 0 * i, j * t], 1),
                np.stack([(i + 1) * t, 0 * i, j * t], 1),
                np.stack([(i + 1) * t, 0 * i, (j + 1) * t], 1),
                np.stack([i * t, 0 * i, (j + 1) * t], 1),
            ],
            1,
        )
        colors = self.ground[(i + j) % 2] * self.tile_shade[:, None]
        return corners.astype(float), colors


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Clip a convex polygon (N,3), camera coordinates, against z = NEAR (Sutherland-Hodgman)."""
    out = []
    n = len(poly)
    for k in range(n):
        a, b = poly[k], poly[(k + 1) % n]
        ina, inb = a[2] >= NEAR, b[2] >= NEAR
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


class Renderer:
    """Renders frames of one scene: ``render(T_CW, meshes)`` -> RGB uint8 (H,W,3)."""

    def __init__(self, K: Intrinsics, background: Background, ambient: float = 0.38):
        self.K = K
        self.bg = background
        self.ambient = ambient

    def _project(self, p_C: np.ndarray) -> np.ndarray:
        K = self.K
        return K.project(p_C)

    def _fill(self, img: np.ndarray, uv: np.ndarray, color) -> None:
        pts = np.round(uv * (1 << SUBPIX)).astype(np.int32)
        cv2.fillConvexPoly(img, pts, tuple(float(c) for c in color), cv2.LINE_8, SUBPIX)

    def _background(self, img: np.ndarray, T_CW: np.ndarray) -> None:
        K = self.K
        R, t = T_CW[:3, :3], T_CW[:3, 3]
        # sky: vertical gradient by each row's elevation above the horizon
        v = (np.arange(K.height) - K.cy) / K.fy
        up_C = R @ np.array([0.0, 1.0, 0.0])
        elev = np.clip((-(v * up_C[1]) - up_C[2]) * 0.8 + 0.5, 0, 1)[:, None]
        sky = (self.bg.sky_bottom * (1 - elev) + self.bg.sky_top * elev).astype(np.uint8)
        img[:] = sky[:, None, :]
        corners, colors = self.bg.ground_polygons()
        c_C = corners @ R.T + t
        visible = (c_C[..., 2] > NEAR).any(1)
        uv_all = self._project(np.where(c_C[..., 2:3] > NEAR, c_C, np.nan))
        inside = np.nan_to_num(uv_all, nan=-1e9)
        on = visible & ~(((inside[..., 0] < -50).all(1)) | ((inside[..., 0] > K.width + 50).all(1)))
        order = np.argsort(-c_C[..., 2].mean(1))
        for k in order:
            if not on[k]:
                continue
            poly = c_C[k] if (c_C[k, :, 2] > NEAR).all() else _clip_near(c_C[k])
            if len(poly) < 3:
                continue
            uv = self._project(poly)
            if np.abs(uv).max() > 1e5:
                continue
            self._fill(img, uv, colors[k])

    def render(self, T_CW: np.ndarray, meshes: list[Mesh]) -> np.ndarray:
        """Frame (H,W,3) RGB uint8 of ``meshes`` (and the background) seen from ``T_CW``."""
        K = self.K
        img = np.empty((K.height, K.width, 3), np.uint8)
        self._background(img, T_CW)
        paint_meshes(img, list(self.bg.buildings) + list(meshes), K, T_CW, self.ambient)
        return img
