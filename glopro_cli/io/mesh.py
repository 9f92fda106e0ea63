"""Meshes to PLY (binary, via trimesh), written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from .atomic import atomic_path


def write_ply(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray | None = None,
    comments: list[str] | None = None,
) -> None:
    """vertices (V,3) metres, faces (F,3), optional colors (V,3|4) uint8; comments go in the header."""
    mesh = trimesh.Trimesh(
        vertices=np.asarray(vertices, dtype=np.float64),
        faces=np.asarray(faces),
        vertex_colors=colors,
        process=False,
    )
    data = trimesh.exchange.ply.export_ply(mesh, encoding="binary", vertex_normal=False)
    if comments:
        header_end = data.index(b"format ")
        line_end = data.index(b"\n", header_end) + 1
        extra = b"".join(b"comment " + c.replace("\n", " ").encode() + b"\n" for c in comments)
        data = data[:line_end] + extra + data[line_end:]
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
