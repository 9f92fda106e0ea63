"""Rerun export: a tracks file as one Rerun recording (``.rrd``, open it with ``rerun run.rrd``).

Entities, all in the world frame W on the timeline ``timestamp`` (the video's frame times,
``/frames/timestamp``, in seconds):

    world                          view coordinates: the up axis the tracked bodies agree on
    world/camera_path              the camera centres of every frame with a pose (static)
    world/camera                   T_WC of the frame (absent while the frame has no pose)
    world/camera/image             pinhole (the file's intrinsics) and, with --video, the frame
    world/tracks/<id>/mesh         the posed mesh, vertex colours: positional std (turbo, 0..vmax)
    world/tracks/<id>/joints       the 45 joints; track colour when observed, grey when predicted
    world/tracks/<id>/sigma        the joints' 1-σ ellipsoids (world/joints_cov)
    tracks/<id>/observed           1 observed, 0 predicted (motion model only), a time series
    about                          what the colours mean and what is not in the file

There is no ground-plane estimate in the tracks file: none is logged.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import torch

from ..body.model import BodyModel
from ..errors import GloProError
from ..geometry.rotations import quat_to_rotmat, rotmat_to_quat
from .atomic import atomic_path
from .exports import colors_for, propagated_chunks, std_scale, vertex_std
from .tracks_codec import TrackRows, decode_file

TIMELINE = "timestamp"
PREDICTED_RGB = (150, 150, 150)


def blueprint(eye: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None):
    """The layout the recording opens with: the 3D world large, the camera image and the
    observed/predicted series beside it; ``eye``: (position, look target, up) of the 3D view."""
    import rerun.blueprint as rrb
    from rerun.blueprint.archetypes import EyeControls3D

    controls = None if eye is None else EyeControls3D(position=eye[0], look_target=eye[1], eye_up=eye[2])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="world (W)", eye_controls=controls),
            rrb.Vertical(
                rrb.Spatial2DView(origin="world/camera/image", name="camera"),
                rrb.TimeSeriesView(origin="tracks", name="observed (1) / predicted (0)"),
                rrb.TextDocumentView(origin="about", name="about"),
                row_shares=[3, 2, 2],
            ),
            column_shares=[3, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def track_color(tid: int) -> tuple[int, int, int]:
    """A fixed, well-separated colour per track id (golden-ratio hues)."""
    hsv = np.uint8([[[int((tid * 0.618034 % 1.0) * 180), 200, 235]]])
    return tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0])


def ellipsoids(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1-σ half sizes (N,3) and xyzw orientations (N,4) of 3×3 covariances (N,3,3)."""
    lam, vec = np.linalg.eigh(cov)
    vec = vec * np.where(np.linalg.det(vec) < 0, -1.0, 1.0)[:, None, None]  # a rotation, det +1
    q = rotmat_to_quat(torch.as_tensor(vec, dtype=torch.float64)).numpy()
    return np.sqrt(np.clip(lam, 0, None)), q


def _up_axis(tracks: dict[int, TrackRows]) -> np.ndarray | None:
    """The signed world axis (3,) closest to the bodies' mean up direction (the body model's +Y)."""
    ups = []
    for tr in tracks.values():
        q = torch.as_tensor(tr.world["global_orient"])
        ok = torch.isfinite(q).all(-1)
        if ok.any():
            ups.append(quat_to_rotmat(q[ok])[:, :, 1].mean(0).numpy())
    if not ups:
        return None
    up = np.mean(ups, 0)
    k = int(np.argmax(np.abs(up)))
    return np.eye(3)[k] * np.sign(up[k])


def _view_coordinates(up: np.ndarray) -> rr.ViewCoordinates:
    k = int(np.argmax(np.abs(up)))
    return getattr(rr.ViewCoordinates, f"RIGHT_HAND_{'XYZ'[k]}_{'UP' if up[k] > 0 else 'DOWN'}")


def _eye(tracks: dict[int, TrackRows], T_WC: np.ndarray, up: np.ndarray | None):
    """A 3D viewpoint behind and above the camera's mean position, looking at the people."""
    roots = [tr.world["root"][np.isfinite(tr.world["root"]).all(1)] for tr in tracks.values()]
    roots = np.concatenate(roots) if roots else np.zeros((0, 3))
    cams = T_WC[np.isfinite(T_WC).all((1, 2)), :3, 3]
    if up is None or not len(roots) or not len(cams):
        return None
    target, cam = np.median(roots, 0), cams.mean(0)
    back = cam - target
    back = back - (back @ up) * up
    dist = max(float(np.linalg.norm(back)), 1.0)
    position = target + back / dist * (dist + 2.5) + up * (0.6 * dist + 1.5)
    return position, target, up


def _video_frames(video: Path, n: int, size: tuple[int, int]):
    """JPEG bytes of the video's frames 0..n-1."""
    from .video import frames, probe

    info = probe(video)
    if (info.width, info.height) != size:
        raise GloProError(f"the video is {info.width}x{info.height}, the tracks file was made from {size[0]}x{size[1]}", video)
    for k, _, rgb in frames(video):
        if k >= n:
            break
        ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
        yield k, buf.tobytes()


def _world_meshes(body: BodyModel, tr: TrackRows):
    """(row, vertices (V,3) in W, std (V,)) for the rows of a track with a camera pose."""
    first = 0
    for rows, v, cov in propagated_chunks(body, tr):
        T = torch.as_tensor(rows.T_WC, dtype=torch.float64)
        std = vertex_std(cov).numpy()
        vw = (v.double() @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]).numpy()
        for j in range(len(rows)):
            if np.isfinite(vw[j]).all():
                yield first + j, vw[j].astype(np.float32), std[j]
        first += len(rows)


def log_recording(rec: rr.RecordingStream, data: dict, body: BodyModel, video: Path | None, vmax: float | None) -> int:
    """Log everything of a read tracks file into ``rec``; returns the number of tracks."""
    ts = np.asarray(data["frames"]["timestamp"], np.float64)
    T_WC = np.asarray(data["frames"]["T_WC"], np.float64)
    K = json.loads(data["attrs"]["intrinsics"]) if isinstance(data["attrs"]["intrinsics"], str) else data["attrs"]["intrinsics"]
    size = (int(data["attrs"]["video_width"]), int(data["attrs"]["video_height"]))
    tracks = decode_file(data)
    absolute = bool(len(ts)) and ts[0] > 1e8  # seconds since the epoch (a SLAM clock): a date

    def at(k: int) -> None:
        if absolute:
            rec.set_time(TIMELINE, timestamp=float(ts[k]))
        else:
            rec.set_time(TIMELINE, duration=float(ts[k]))

    up = _up_axis(tracks)
    if up is not None:
        rec.log("world", _view_coordinates(up), static=True)
    rec.send_blueprint(blueprint(_eye(tracks, T_WC, up)))
    valid = np.isfinite(T_WC).all((1, 2))
    if valid.any():
        rec.log("world/camera_path", rr.LineStrips3D([T_WC[valid, :3, 3]], colors=[(255, 255, 255)], radii=[0.005]), static=True)
    rec.log(
        "world/camera/image",
        rr.Pinhole(
            image_from_camera=np.array([[K["fx"], 0, K["cx"]], [0, K["fy"], K["cy"]], [0, 0, 1]]),
            resolution=list(size),
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.5,
        ),
        static=True,
    )
    for k in range(len(ts)):
        at(k)
        if valid[k]:
            rec.log("world/camera", rr.Transform3D(translation=T_WC[k, :3, 3], mat3x3=T_WC[k, :3, :3]))
        else:
            rec.log("world/camera", rr.Clear(recursive=False))
    if video is not None:
        for k, jpg in _video_frames(video, len(ts), size):
            at(k)
            rec.log("world/camera/image", rr.EncodedImage(contents=jpg, media_type="image/jpeg"))

    meshes = {tid: list(_world_meshes(body, tr)) for tid, tr in tracks.items()}
    scale = vmax if vmax else std_scale([m[2] for ms in meshes.values() for m in ms])
    rec.log("about", rr.TextDocument(rec_text(scale), media_type="text/markdown"), static=True)
    for tid, tr in tracks.items():
        base = f"world/tracks/{tid}"
        # only the faces are static: a static component would hide the per-frame vertices
        rec.log(f"{base}/mesh", rr.Mesh3D.from_fields(triangle_indices=np.asarray(body.faces, np.uint32)), static=True)
        color = track_color(tid)
        for r, v, std in meshes[tid]:
            at(int(tr.frame_index[r]))
            rec.log(f"{base}/mesh", rr.Mesh3D.from_fields(vertex_positions=v, vertex_colors=colors_for(std, scale)))
        J, C = tr.world["joints"], tr.world["joints_cov"]
        for r in range(len(tr)):
            k = int(tr.frame_index[r])
            at(k)
            observed = bool(tr.observed[r])
            rec.log(f"tracks/{tid}/observed", rr.Scalars(1.0 if observed else 0.0))
            if not np.isfinite(J[r]).all():
                continue
            rgb = color if observed else PREDICTED_RGB
            labels = [f"track {tid} ({'observed' if observed else 'predicted'})"] + [""] * (len(J[r]) - 1)
            rec.log(f"{base}/joints", rr.Points3D(J[r], colors=[rgb], radii=[0.012], labels=labels, show_labels=True))
            half, q = ellipsoids(C[r])
            rec.log(
                f"{base}/sigma",
                rr.Ellipsoids3D(
                    centers=J[r],
                    half_sizes=half,
                    quaternions=q,
                    colors=[(*rgb, 120)],
                    line_radii=[0.0015],
                    fill_mode="MajorWireframe",
                ),
            )
        last = int(tr.frame_index[-1]) + 1
        if last < len(ts):  # the track ended: its entities leave the view
            at(last)
            rec.log(base, rr.Clear(recursive=True))
    return len(tracks)


def rec_text(vmax: float) -> str:
    return (
        f"Mesh colours: each vertex's positional std sqrt(tr Σ / 3), turbo colormap from 0 (blue) to "
        f"{vmax:.3f} m (red). Joints: the track's colour while observed, grey while only predicted by "
        "the motion model; ellipsoids: 1-σ of each joint's 3×3 covariance (world/joints_cov). The "
        "tracks file holds no ground-plane estimate, so none is shown."
    )


def export_rrd(data: dict, body: BodyModel, out: Path, video: Path | None = None, vmax: float | None = None) -> int:
    """Write the recording of a read tracks file to ``out`` (atomically); returns the tracks."""
    rec = rr.RecordingStream("glopro", recording_id=str(data["attrs"].get("created_utc", "glopro")), send_properties=False)
    rec.set_log_tick_enabled(False)  # one timeline: the video's
    rec.set_log_time_enabled(False)
    with atomic_path(out, suffix=".part.rrd") as tmp:
        rec.save(str(tmp))
        try:
            n = log_recording(rec, data, body, video, vmax)
        finally:
            rec.flush()
            rec.disconnect()
    return n


def export_rrd_file(
    tracks_file: Path, out: Path, video: Path | None, body_model: Path | None, vmax: float | None, overwrite: bool = True
) -> int:
    """``glopro export rrd``: read, check and claim, then write (see ``export_rrd``)."""
    from ..body.model import default_model_path, load_body_model
    from .hdf5_tracks import read_tracks
    from .outputs import claim_output

    if video is not None and not Path(video).is_file():
        raise GloProError("video not found", video)
    data = read_tracks(tracks_file)
    body = load_body_model(body_model)
    with claim_output(out, [tracks_file, video, body_model or default_model_path()], overwrite):
        return export_rrd(data, body, out, video, vmax)
