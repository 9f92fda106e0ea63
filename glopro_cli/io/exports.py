"""Exports of a tracks file: per-frame PLY meshes coloured by each vertex's positional standard
deviation (with a legend PNG), and smplx-ready NPZ parameters."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.model import BodyModel
from ..body.propagation import propagate_vertices
from ..errors import GloProError
from ..geometry.rotations import quat_to_rotvec
from .atomic import atomic_path
from .mesh import write_ply
from .tracks_codec import decode_file

COLORMAP = cv2.COLORMAP_TURBO
# what the colour is, in every legend (PLY export, overlay video): one number per vertex
COLOR_MEANING = "positional std (1-sigma, RMS over x y z: sqrt(tr(Sigma)/3))"


def vertex_std(cov: torch.Tensor) -> torch.Tensor:
    """Positional standard deviation of each vertex, sqrt(tr Σ / 3) (RMS over the axes), metres."""
    return (torch.diagonal(cov, dim1=-2, dim2=-1).sum(-1) / 3).clamp_min(0).sqrt()


def std_scale(stds: list[np.ndarray], q: float = 99.0) -> float:
    """The top of one colour scale for a whole export: the ``q``-th percentile of the vertex
    stds (m) of all its meshes (0.1 m when there are none, or all are 0)."""
    stds = [np.asarray(x, np.float64).ravel() for x in stds if np.size(x)]
    top = float(np.percentile(np.concatenate(stds), q)) if stds else 0.0
    return top if np.isfinite(top) and top > 0 else 0.1


def propagated_chunks(body: BodyModel, tr, chunk: int = 32):
    """(rows, vertices (n,V,3), covariances (n,V,3,3)) of a track's rows (TrackRows) in the camera
    frame, ``chunk`` rows at a time (one batched propagation each, memory bounded)."""
    for idx in np.array_split(np.arange(len(tr)), max(1, len(tr) // chunk)):
        if len(idx):
            rows = tr.select(idx)
            with torch.inference_mode():
                verts, cov = propagate_vertices(body, rows.state.map(lambda a: a.float()), rows.var.float())
            yield rows, verts, cov


def track_std_scale(tracks: dict, body: BodyModel, q: float = 99.0, max_rows: int = 256, every: int = 5) -> float:
    """:func:`std_scale` of decoded ``tracks`` (id -> TrackRows) from at most ``max_rows`` rows
    spread evenly over the file and every ``every``-th vertex: the scale of a video before its
    frames are drawn, at a cost that does not grow with the file."""
    total = sum(len(tr) for tr in tracks.values())
    stride = max(1, -(-total // max_rows))
    parts = []
    for tr in tracks.values():
        for _, _, cov in propagated_chunks(body, tr.select(np.arange(0, len(tr), stride))):
            parts.append(vertex_std(cov)[:, ::every].numpy())
    return std_scale(parts, q)


def colors_for(std: np.ndarray, vmax: float) -> np.ndarray:
    """RGB uint8 (N,3) of standard deviations through the colormap, 0 .. vmax."""
    x = np.clip(std / max(vmax, 1e-9), 0, 1)
    bgr = cv2.applyColorMap((x * 255).astype(np.uint8)[:, None], COLORMAP)[:, 0]
    return bgr[:, ::-1].copy()


def legend_image(vmax: float, h: int = 300) -> np.ndarray:
    """A colour bar (BGR uint8) from 0 to vmax metres, labelled in cm, titled with what the
    colour means (:data:`COLOR_MEANING`); the top is "vmax or more"."""
    w = 30
    img = np.full((h + 62, 190, 3), 255, np.uint8)
    ramp = cv2.applyColorMap(np.linspace(255, 0, h).astype(np.uint8)[:, None].repeat(w, 1), COLORMAP)
    top = 44
    img[top : top + h, 10 : 10 + w] = ramp
    font = cv2.FONT_HERSHEY_SIMPLEX
    for frac in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = int(top + (1 - frac) * (h - 1))
        cv2.line(img, (10 + w, y), (16 + w, y), (0, 0, 0), 1)
        more = " or more" if frac == 1.0 else ""
        cv2.putText(img, f"{frac * vmax * 100:.1f} cm{more}", (20 + w, y + 4), font, 0.4, (0, 0, 0), 1)
    for i, line in enumerate(("1-sigma position std", "of each vertex (cm),", "sqrt(tr(Sigma)/3)")):
        cv2.putText(img, line, (8, 13 + 12 * i), font, 0.38, (0, 0, 0), 1)
    return img


def write_legend(path: Path, vmax: float) -> None:
    """:func:`legend_image` as a PNG."""
    img = legend_image(vmax)
    with atomic_path(path, suffix=".part.png") as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise GloProError("cannot write the legend", path)


def export_ply(
    data: dict,
    body: BodyModel,
    out_dir: Path,
    frames: tuple[int, int] | None = None,
    tracks: list[int] | None = None,
    frame: str = "camera",
    vmax: float | None = None,
) -> int:
    """One PLY per track and frame (``track<id>_frame<k>.ply``), coloured by vertex std; returns
    the number of meshes. The colour scale (0 .. vmax metres; default: the 99th percentile over
    everything exported) is in each PLY's comments and in ``legend.png``."""
    if frame not in ("camera", "world"):
        raise GloProError(f"--frame must be camera or world, not '{frame}'")
    jobs = []
    for tid, tr in decode_file(data).items():
        if tracks is not None and tid not in tracks:
            continue
        fi = tr.frame_index
        sel = np.ones(len(fi), bool) if frames is None else (fi >= frames[0]) & (fi < frames[1])
        if sel.any():
            jobs.append((tid, tr.select(np.nonzero(sel)[0])))
    results = []
    for tid, tr in jobs:
        for rows, verts, cov in propagated_chunks(body, tr):
            if frame == "world":
                T = torch.as_tensor(rows.T_WC, dtype=torch.float64)
                if not torch.isfinite(T).all():
                    raise GloProError("some frames have no camera pose: export them with --frame camera")
                R, t = T[:, :3, :3], T[:, :3, 3]
                verts = verts.double() @ R.transpose(1, 2) + t[:, None]  # float64: far-away origins
                cov = R[:, None] @ cov.double() @ R[:, None].transpose(-1, -2)
            std = vertex_std(cov).numpy()
            for j in range(len(rows)):
                results.append((tid, int(rows.frame_index[j]), bool(rows.observed[j]), verts[j].numpy(), std[j]))
    if not results:
        raise GloProError("nothing to export: no track has rows in the chosen frames")
    out_dir.mkdir(parents=True, exist_ok=True)  # only now that there is something to write
    scale = vmax if vmax else std_scale([r[4] for r in results])
    for tid, k, observed, v, std in results:
        write_ply(
            out_dir / f"track{tid:03d}_frame{k:06d}.ply",
            v,
            body.faces,
            colors_for(std, scale),
            comments=[
                f"glopro track {tid} frame {k} ({frame} frame, metres, {'observed' if observed else 'motion only'})",
                f"vertex colour: {COLOR_MEANING}, colormap turbo, 0 m .. {scale:.5f} m (one scale for every mesh of this export)",
                f"std_min {std.min():.5f} std_max {std.max():.5f}",
            ],
        )
    write_legend(out_dir / "legend.png", scale)
    return len(results)


def export_npz(data: dict, out: Path) -> int:
    """smplx-ready parameters per track: ``track<id>_{camera,world}_{global_orient, body_pose,
    betas, transl}`` (axis-angle, SMPL's transl) plus ``track<id>_frame_index``."""
    arrays = {}
    for tid, tr in decode_file(data).items():
        p = f"track{tid:03d}"
        arrays[f"{p}_frame_index"] = tr.frame_index
        body_pose = quat_to_rotvec(tr.state.theta).numpy().reshape(len(tr), 69)
        orient = {"camera": tr.state.q_CH.numpy(), "world": tr.world["global_orient"]}
        transl = {"camera": tr.transl_C, "world": tr.world["transl"]}
        for frame in ("camera", "world"):
            arrays[f"{p}_{frame}_global_orient"] = quat_to_rotvec(torch.as_tensor(orient[frame])).numpy()
            arrays[f"{p}_{frame}_body_pose"] = body_pose
            arrays[f"{p}_{frame}_betas"] = tr.state.betas.numpy()
            arrays[f"{p}_{frame}_transl"] = transl[frame]
    with atomic_path(out, suffix=".part.npz") as tmp:
        np.savez(tmp, **arrays)
    return len(data["tracks"])
