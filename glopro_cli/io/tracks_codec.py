"""The tracks-file codec: one ``encode``/``decode`` pair between a track's posteriors and its
HDF5 rows (the schema is ``io.hdf5_tracks``). The writer, the exports, the overlay and the
evaluation all go through it, so the field names and the state layout of the file are spelled
here only.

Camera-frame fields are the posterior itself (β, θ, r_CH, q_CH and the 85 diagonal variances,
SMPL's ``transl = r_CH − J_0(β)`` beside the root); world-frame fields are derived from it with
the frame's camera pose in float64 (a UTM-like world origin needs more than float32's digits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.model import BodyModel
from ..body.propagation import propagate_joints
from ..body.state import ERR_DIM, BodyState, ErrSlices, join_err, split_err
from .hdf5_tracks import TRACK_FIELDS

CAMERA = {  # the body state's parts and the camera/ fields that hold them (mean, variance)
    "betas": ("camera/betas", "camera/betas_var"),
    "theta": ("camera/body_pose", "camera/body_pose_var"),
    "r_CH": ("camera/root", "camera/transl_var"),  # transl and root share the variance
    "q_CH": ("camera/global_orient", "camera/global_orient_var"),
}
WORLD = ("transl", "root", "global_orient", "transl_cov", "global_orient_cov", "joints", "joints_cov")


@dataclass
class TrackRows:
    """R rows of one track.

    frame_index (R,) int; observed (R,) bool (False: motion-only); bbox (R,4) px; keypoints2d
    (R,33,3) x, y px, visibility; state: BodyState (R) in each frame's camera; var (R,85) the
    error-state variances (their root-position part is the diagonal of ``root_cov``); T_WC (R,4,4) float64 camera poses, NaN where a frame has none;
    world: the world-frame fields as stored (name -> (R,...) float64) and transl_C (R,3)
    SMPL's transl in the camera frame (r_CH − J_0(β)), both filled by ``decode``.
    """

    frame_index: np.ndarray
    observed: np.ndarray
    bbox: np.ndarray
    keypoints2d: np.ndarray
    state: BodyState
    var: torch.Tensor
    T_WC: np.ndarray | None = None
    world: dict[str, np.ndarray] | None = None
    transl_C: np.ndarray | None = None
    root_cov: torch.Tensor | None = None  # (R,3,3) the root position's full camera-frame covariance (None: diag of var)

    def __len__(self) -> int:
        return len(self.frame_index)

    def select(self, rows) -> TrackRows:
        """The rows ``rows`` (indices or a mask)."""
        pick = lambda a: None if a is None else a[rows]  # noqa: E731
        return TrackRows(
            self.frame_index[rows],
            self.observed[rows],
            self.bbox[rows],
            self.keypoints2d[rows],
            self.state.map(lambda a: a[torch.as_tensor(rows)]),
            self.var[torch.as_tensor(rows)],
            pick(self.T_WC),
            None if self.world is None else {k: v[rows] for k, v in self.world.items()},
            pick(self.transl_C),
            None if self.root_cov is None else self.root_cov[torch.as_tensor(rows)],
        )

    def root_covariance(self) -> torch.Tensor:
        """(R,3,3) the root position's covariance in each frame's camera."""
        if self.root_cov is not None:
            return self.root_cov
        return torch.diag_embed(self.var[:, ErrSlices.r_CH])


def encode(body: BodyModel, rows: TrackRows, timestamps: np.ndarray) -> dict[str, np.ndarray]:
    """The HDF5 fields (R, ...) of ``rows`` (every key of ``TRACK_FIELDS``): camera-frame state
    and variances, the world-frame root with full 3×3 covariances, and the 45 joints in the world
    with their 3×3 covariances; ``timestamps`` (F,) of the video's frames."""
    m, var = rows.state.map(lambda a: a.float()), rows.var.float()
    T = torch.as_tensor(rows.T_WC, dtype=torch.float64)
    bad = ~torch.isfinite(T).all(-1).all(-1)
    T = torch.where(bad[:, None, None], torch.eye(4, dtype=torch.float64), T)
    R, t = T[:, :3, :3], T[:, :3, 3]
    tens = body.tensors(torch.float32)
    J0 = tens["J_template"][0] + m.betas @ tens["dJ_dbetas"][0].T
    j_mean, j_cov = propagate_joints(body, m, var)
    root_cov = rows.root_covariance().float()
    # the root position moves every joint one to one: its off-diagonal covariance adds to each
    # joint's (the propagation above saw only the diagonal)
    j_cov = j_cov + (root_cov - torch.diag_embed(torch.diagonal(root_cov, dim1=1, dim2=2)))[:, None]
    d = lambda a: a.double()  # noqa: E731
    root_pose = m.map(d).transformed(T)  # the root pose in W
    rot = lambda cov: R @ d(cov) @ R.transpose(1, 2)  # noqa: E731
    world = {
        "world/root": root_pose.r_CH,
        "world/transl": root_pose.r_CH - d(J0),
        "world/transl_cov": rot(root_cov),
        "world/global_orient": root_pose.q_CH,
        "world/global_orient_cov": rot(torch.diag_embed(var[:, ErrSlices.q_CH])),
        "world/joints": d(j_mean) @ R.transpose(1, 2) + t[:, None],
        "world/joints_cov": R[:, None] @ d(j_cov) @ R[:, None].transpose(-1, -2),
    }
    out = {k: v.numpy().copy() for k, v in world.items()}
    for v in out.values():  # frames without a camera pose have no world-frame values
        v[bad.numpy()] = np.nan
    parts = split_err(var)
    for name, (mean_key, var_key) in CAMERA.items():
        out[mean_key] = getattr(m, name).numpy()
        out[var_key] = parts[name].numpy()
    out.update(
        {
            "camera/transl": (m.r_CH - J0).numpy(),
            "camera/root_cov": root_cov.numpy(),
            "frame_index": np.asarray(rows.frame_index, np.int64),
            "timestamp": timestamps[np.asarray(rows.frame_index)],
            "observed": np.asarray(rows.observed, bool),
            "bbox": np.asarray(rows.bbox, np.float32),
            "keypoints2d": np.asarray(rows.keypoints2d, np.float32),
        }
    )
    assert set(out) == set(TRACK_FIELDS), set(out) ^ set(TRACK_FIELDS)
    return out


def decode(fields: dict[str, np.ndarray], T_WC_frames: np.ndarray | None = None) -> TrackRows:
    """The rows of one track from its fields (as ``read_tracks`` returns them);
    ``T_WC_frames`` (F,4,4): the file's ``/frames/T_WC``, to give each row its camera pose."""
    st = {name: torch.as_tensor(fields[mean_key]) for name, (mean_key, _) in CAMERA.items()}
    var = join_err(*(torch.as_tensor(fields[var_key]) for _, var_key in CAMERA.values()))
    assert var.shape[-1] == ERR_DIM
    fi = np.asarray(fields["frame_index"])
    return TrackRows(
        frame_index=fi,
        observed=np.asarray(fields["observed"], bool),
        bbox=np.asarray(fields["bbox"]),
        keypoints2d=np.asarray(fields["keypoints2d"]),
        state=BodyState(st["betas"], st["theta"], st["r_CH"], st["q_CH"]),
        var=var,
        T_WC=None if T_WC_frames is None else np.asarray(T_WC_frames)[fi],
        world={k: np.asarray(fields[f"world/{k}"]) for k in WORLD},
        transl_C=np.asarray(fields["camera/transl"]),
        root_cov=torch.as_tensor(fields["camera/root_cov"]),
    )


def decode_file(data: dict) -> dict[int, TrackRows]:
    """Every track of a file read by ``read_tracks``, with its rows' camera poses."""
    return {tid: decode(tr, data["frames"]["T_WC"]) for tid, tr in data["tracks"].items()}
