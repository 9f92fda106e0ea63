"""`glopro render`: the tracked meshes drawn over the video, coloured by vertex uncertainty, with
track ids."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import av
import cv2
import numpy as np
import torch

from ..body.model import BodyModel
from ..body.propagation import propagate_vertices
from ..errors import GloProError
from ..geometry.camera import Intrinsics
from . import video as video_io
from .atomic import atomic_path
from .exports import colors_for, legend_image, track_std_scale, vertex_std
from .outputs import verify_video
from .raster import Mesh, paint_meshes
from .tracks_codec import TrackRows, decode_file


def render_overlay(
    data: dict,
    body: BodyModel,
    video: Path,
    out: Path,
    vmax: float | None = None,
    alpha: float = 0.7,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Write ``out`` (H.264 MP4, which browsers play; frames at the source's presentation
    times): each frame with the meshes of the tracks seen at that frame (camera
    frame), faces coloured by the mean vertex std (turbo, 0 .. vmax m, one scale for the whole
    video; default: the 99th percentile of the file's vertex stds, from up to 256 rows spread over it: :func:`~glopro_cli.io.exports.track_std_scale`), ids at the head (``#3 predicted`` on unobserved, motion-only frames: their colours stay
    on the scale), and in the top-right corner the legend saying what the colour is (1-σ vertex
    position std, cm). Returns the number of frames written."""
    info = video_io.probe(video)
    kd = data["attrs"]["intrinsics"]
    import json

    kd = json.loads(kd) if isinstance(kd, str) else kd
    K = Intrinsics(kd["fx"], kd["fy"], kd["cx"], kd["cy"], kd["width"], kd["height"])
    if (K.width, K.height) != (info.width, info.height):
        raise GloProError(f"the tracks are for a {K.width}x{K.height} video, this one is {info.width}x{info.height}", video)
    tracks = decode_file(data)
    by_frame: dict[int, list[tuple[int, TrackRows, int]]] = {}
    for tid, tr in tracks.items():
        for r, k in enumerate(tr.frame_index):
            by_frame.setdefault(int(k), []).append((tid, tr, r))
    fps = float(data["attrs"].get("fps", info.fps or 30.0))
    if not vmax:
        vmax = track_std_scale(tracks, body)
    legend = _frame_legend(vmax, info.height)
    n = 0
    eye = np.eye(4)
    t0 = None
    with atomic_path(out, suffix=".part.mp4") as tmp:
        try:
            writer = video_io.H264Writer(tmp, info.width, info.height, fps)
        except (av.error.FFmpegError, OSError) as e:
            raise GloProError(f"cannot open an H.264 video writer: {e}", out) from None
        try:
            for k, t, rgb in video_io.frames(video):
                t0 = t if t0 is None else t0
                img = rgb.copy()
                labels = []
                for tid, tr, r in by_frame.get(k, []):
                    row = tr.select([r])
                    with torch.inference_mode():
                        v, cov = propagate_vertices(body, row.state.map(lambda a: a.float()), row.var.float())
                    std = vertex_std(cov)[0].numpy()
                    face_c = colors_for(std[body.faces].mean(1), vmax).astype(float)
                    verts = v[0].numpy().astype(np.float64)
                    paint_meshes(img, [Mesh(verts, body.faces, face_c)], K, eye, alpha=alpha)
                    head = verts[verts[:, 1].argmin()]
                    if head[2] > 0.1:
                        labels.append((f"#{tid}" if tr.observed[r] else f"#{tid} predicted", *K.project(head)))
                for text, u, vv in labels:
                    cv2.putText(img, text, (int(u) - 10, int(vv) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
                cv2.putText(img, f"frame {k}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
                if legend is not None and legend.shape[1] + 8 <= img.shape[1]:
                    lh, lw = legend.shape[:2]
                    img[8 : 8 + lh, -lw - 8 : -8] = legend
                writer.write(img, None if t is None or t0 is None else t - t0)
                n += 1
                if progress:
                    progress(n, info.frame_count)
            writer.close()
        except (av.error.FFmpegError, OSError) as e:
            # a full disk fails the muxer: verify_video names why, with what the file holds
            try:
                writer.box.close()
            except (av.error.FFmpegError, OSError):
                pass
            verify_video(tmp, n + 1, out)
            raise GloProError(f"cannot write the video: {e}", out) from None
        verify_video(tmp, n, out)  # the container holds every frame and its last one decodes
    return n


def _frame_legend(vmax: float, height: int) -> np.ndarray | None:
    """The colour legend (RGB) sized to at most 40 % of the frame height (None: too small a
    frame to read it)."""
    img = legend_image(vmax)[..., ::-1]
    f = min(1.0, 0.4 * height / img.shape[0])
    if f < 0.3:
        return None
    return cv2.resize(img, (int(img.shape[1] * f), int(img.shape[0] * f)), interpolation=cv2.INTER_AREA)
