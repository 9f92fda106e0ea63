"""`glopro render`: the tracked meshes drawn over the video, coloured by vertex uncertainty, with
track ids."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch

from ..body.model import BodyModel
from ..body.propagation import propagate_vertices
from ..errors import GloProError
from ..geometry.camera import Intrinsics
from . import video as video_io
from .atomic import atomic_path
from .outputs import verify_video
from .exports import colors_for, vertex_std
from .raster import Mesh, paint_meshes
from .tracks_codec import TrackRows, decode_file


def render_overlay(
    data: dict,
    body: BodyModel,
    video: Path,
    out: Path,
    vmax: float = 0.1,
    alpha: float = 0.7,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Write ``out`` (mp4): each frame with the meshes of the tracks seen at that frame (camera
    frame), faces coloured by the mean vertex std (turbo, 0 .. vmax m), unobserved (motion-only)
    frames drawn lighter, ids at the head. Returns the number of frames written."""
    info = video_io.probe(video)
    kd = data["attrs"]["intrinsics"]
    import json

    kd = json.loads(kd) if isinstance(kd, str) else kd
    K = Intrinsics(kd["fx"], kd["fy"], kd["cx"], kd["cy"], kd["width"], kd["height"])
    if (K.width, K.height) != (info.width, info.height):
        raise GloProError(f"the tracks are for a {K.width}x{K.height} video, this one is {info.width}x{info.height}", video)
    by_frame: dict[int, list[tuple[int, TrackRows, int]]] = {}
    for tid, tr in decode_file(data).items():
        for r, k in enumerate(tr.frame_index):
            by_frame.setdefault(int(k), []).append((tid, tr, r))
    fps = float(data["attrs"].get("fps", info.fps or 30.0))
    n = 0
    eye = np.eye(4)
    with atomic_path(out, suffix=".part.mp4") as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (info.width, info.height))
        if not writer.isOpened():
            raise GloProError("OpenCV cannot open an mp4 video writer", out)
        try:
            for k, _t, rgb in video_io.frames(video):
                img = rgb.copy()
                labels = []
                for tid, tr, r in by_frame.get(k, []):
                    row = tr.select([r])
                    with torch.inference_mode():
                        v, cov = propagate_vertices(body, row.state.map(lambda a: a.float()), row.var.float())
                    std = vertex_std(cov)[0].numpy()
                    face_c = colors_for(std[body.faces].mean(1), vmax).astype(float)
                    if not tr.observed[r]:
                        face_c = 0.5 * face_c + 0.5 * 255
                    verts = v[0].numpy().astype(np.float64)
                    paint_meshes(img, [Mesh(verts, body.faces, face_c)], K, eye, alpha=alpha)
                    head = verts[verts[:, 1].argmin()]
                    if head[2] > 0.1:
                        labels.append((tid, *K.project(head)))
                for tid, u, vv in labels:
                    cv2.putText(img, f"#{tid}", (int(u) - 10, int(vv) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
                cv2.putText(img, f"frame {k}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
                writer.write(np.ascontiguousarray(img[..., ::-1]))
                n += 1
                if progress:
                    progress(n, info.frame_count)
        finally:
            writer.release()
        verify_video(tmp, n, out)  # OpenCV drops frames silently on a full disk
    return n
