"""Mesh rasterisation for outputs and synthetic frames: Lambert + ambient shading, back-face
culling, near-plane rejection and the painter's algorithm (depth-sorted ``cv2.fillConvexPoly``),
optionally alpha-blended over an existing image."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import Intrinsics

NEAR = 0.15  # metres
SUBPIX = 4  # fixed-point bits for fillConvexPoly
LIGHT_W = np.array([0.35, 0.85, 0.4]) / np.linalg.norm([0.35, 0.85, 0.4])  # towards the sun


@dataclass
class Mesh:
    """A triangle mesh in world coordinates with one RGB colour (0-255) per face."""

    vertices: np.ndarray  # (V,3)
    faces: np.ndarray  # (F,3)
    face_colors: np.ndarray  # (F,3) float


def paint_meshes(
    img: np.ndarray,
    meshes: list[Mesh],
    K: Intrinsics,
    T_CW: np.ndarray,
    ambient: float = 0.38,
    light_W: np.ndarray = LIGHT_W,
    alpha: float = 1.0,
) -> np.ndarray:
    """Draw ``meshes`` (world coordinates) into ``img`` (H,W,3, modified in place) as seen by a
    camera with intrinsics K and pose T_CW; ``alpha`` < 1 blends them over the image."""
    R, t = T_CW[:3, :3], T_CW[:3, 3]
    cam_W = -R.T @ t
    tris, cols, depth = [], [], []
    for mesh in meshes:
        v, f = mesh.vertices, mesh.faces
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        n = np.cross(b - a, c - a)
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        front = (n * (cam_W - a)).sum(1) > 0  # back-face culling
        tri_C = (v @ R.T + t)[f[front]]
        ok = (tri_C[..., 2] > NEAR).all(1)
        tri_C = tri_C[ok]
        if len(tri_C) == 0:
            continue
        shade = ambient + (1 - ambient) * np.clip(n[front][ok] @ light_W, 0, 1)
        uv = K.project(tri_C)
        tris.append(uv)
        cols.append(np.clip(mesh.face_colors[front][ok] * shade[:, None], 0, 255))
        depth.append(tri_C[..., 2].mean(1))
    if not tris:
        return img
    uv, col, d = np.concatenate(tris), np.concatenate(cols), np.concatenate(depth)
    inside = (uv[..., 0].max(1) >= 0) & (uv[..., 0].min(1) < K.width) & (uv[..., 1].max(1) >= 0) & (uv[..., 1].min(1) < K.height)
    uv, col, d = uv[inside], col[inside], d[inside]
    order = np.argsort(-d, kind="stable")
    pts = np.round(uv[order] * (1 << SUBPIX)).astype(np.int32)
    target = img if alpha >= 1 else img.copy()
    for p, cc in zip(pts, col[order].tolist()):
        cv2.fillConvexPoly(target, p, cc, cv2.LINE_8, SUBPIX)
    if alpha < 1:
        cv2.addWeighted(target, alpha, img, 1 - alpha, 0, dst=img)
    return img
