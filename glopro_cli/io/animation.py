"""A track as a skeleton animation: the body model's 24-joint tree with each frame's rest
offsets (β varies per frame), the posture as parent-relative rotations and the root's path in
the camera or the world frame. The BVH and glTF exports both read it from here.

FK of an ``Animation`` is SMPL's kinematic chain (``body.lbs.pose_chain``): joint k sits at
``p_parent + R_parent · offsets[k]`` with ``R_k = R_parent · R(local[k])`` and the root at
``root_position`` with orientation ``local[0]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.joints import N_SMPL_JOINTS, SMPL_JOINT_NAMES
from ..body.model import BodyModel
from ..errors import GloProError
from ..geometry.rotations import quat_canonical
from .tracks_codec import TrackRows


@dataclass
class Animation:
    """T frames of one track.

    frame_index (T,) video frames; times (T,) s, the video's timestamps; observed (T,) bool;
    offsets (T,24,3) m, each joint's rest position relative to its parent (the root's: its rest
    position J_0(β)); local (T,24,4) xyzw, the root orientation in the chosen frame then θ;
    root_position (T,3) m, the pelvis in the chosen frame (float64); betas (T,10).
    """

    frame_index: np.ndarray
    times: np.ndarray
    observed: np.ndarray
    offsets: np.ndarray
    local: np.ndarray
    root_position: np.ndarray
    betas: np.ndarray
    parents: np.ndarray
    names: tuple[str, ...] = SMPL_JOINT_NAMES


def rest_joints(body: BodyModel, betas: torch.Tensor) -> torch.Tensor:
    """The regressed rest joints J(β) (T,24,3), float64."""
    tens = body.tensors(torch.float64)
    return tens["J_template"] + torch.einsum("jcb,nb->njc", tens["dJ_dbetas"], betas.double())


def track_animation(body: BodyModel, tr: TrackRows, timestamps: np.ndarray, frame: str) -> Animation:
    """The animation of one decoded track in ``frame`` (``camera``: each frame's camera C_k;
    ``world``: W through T_WC, refused when a row has no camera pose)."""
    if frame not in ("camera", "world"):
        raise GloProError(f"--frame must be camera or world, not '{frame}'")
    st = tr.state.map(lambda a: a.double())
    J = rest_joints(body, st.betas)
    par = torch.as_tensor(np.asarray(body.parents[1:N_SMPL_JOINTS]), dtype=torch.long)
    offsets = torch.cat([J[:, :1], J[:, 1:] - J[:, par]], 1)
    q_root, r_root = st.q_CH, st.r_CH
    if frame == "world":
        T = torch.as_tensor(tr.T_WC, dtype=torch.float64)
        if not torch.isfinite(T).all():
            raise GloProError("some frames of this track have no camera pose: export it with --frame camera")
        in_W = st.transformed(T)  # the root pose in W, as the tracks file's world/* fields
        q_root, r_root = in_W.q_CH, in_W.r_CH
    local = quat_canonical(torch.cat([q_root[:, None], st.theta], 1))
    local = local / local.norm(dim=-1, keepdim=True)
    fi = np.asarray(tr.frame_index)
    return Animation(
        frame_index=fi,
        times=np.asarray(timestamps, np.float64)[fi],
        observed=np.asarray(tr.observed, bool),
        offsets=offsets.numpy(),
        local=local.numpy(),
        root_position=r_root.numpy(),
        betas=st.betas.numpy(),
        parents=np.asarray(body.parents[:N_SMPL_JOINTS], np.int64),
    )


def contiguous_parts(tid: int, tr) -> list[tuple[str, object]]:
    """Animation formats sample at one rate, so a track is exported as runs of consecutive
    frames: ``[("track<id>", rows)]``, or ``track<id>_part<n>`` per run where the track skips
    frames (a person re-identified after a gap keeps the id, with no rows while unseen)."""
    fi = np.asarray(tr.frame_index)
    cuts = np.nonzero(np.diff(fi) != 1)[0] + 1
    if not len(cuts):
        return [(f"track{tid:03d}", tr)]
    bounds = [0, *cuts.tolist(), len(fi)]
    return [(f"track{tid:03d}_part{j + 1}", tr.select(np.arange(a, b))) for j, (a, b) in enumerate(zip(bounds, bounds[1:]))]
