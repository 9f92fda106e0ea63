"""Ground truth from 3DPW-format sequences (real 3DPW or the project's synthetic ones): per
person and frame the body state in the camera frame, camera poses and 2D observations."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..body.model import BodyModel
from ..body.state import BodyState
from ..geometry.camera import Intrinsics
from ..geometry.rotations import rotvec_to_quat
from ..io.threedpw import Sequence3DPW, read_3dpw


@dataclass
class PersonTrack:
    """One person of one sequence, N frames.

    gt_C: BodyState (N) in the camera frames; T_WC (N,4,4); K (3,3); valid (N,) camera pose
    valid; poses2d (N,3,18) the sequence's 2D keypoints; name, person index.
    """

    name: str
    person: int
    gt_C: BodyState
    T_WC: torch.Tensor
    K: torch.Tensor
    valid: torch.Tensor
    poses2d: np.ndarray
    intrinsics: Intrinsics
    gender: str = "n"

    @property
    def n_frames(self) -> int:
        return self.T_WC.shape[0]


def world_states(seq: Sequence3DPW, body: BodyModel, i: int) -> BodyState:
    """Person i's states in the world frame: ``global_orient`` = q_WH, pelvis r_WH = trans + J_0(β)."""
    poses = torch.as_tensor(seq.poses[i], dtype=torch.float64)
    N = poses.shape[0]
    betas = torch.as_tensor(seq.betas[i], dtype=torch.float64)
    J0 = torch.as_tensor(body.J_regressor[0] @ (body.v_template + body.shapedirs @ seq.betas[i]))
    return BodyState(
        betas=betas.expand(N, 10).clone(),
        theta=rotvec_to_quat(poses[:, 3:].reshape(N, 23, 3)),
        r_CH=torch.as_tensor(seq.trans[i], dtype=torch.float64) + J0,
        q_CH=rotvec_to_quat(poses[:, :3]),
    ).normalized()


def to_camera(state_W: BodyState, T_CW: torch.Tensor) -> BodyState:
    """Root pose from W into C_k per frame (T_CW (N,4,4))."""
    return state_W.transformed(T_CW).normalized()


def load_tracks(seq_path: str | Path, body: BodyModel, bodies_by_gender: dict[str, BodyModel] | None = None) -> list[PersonTrack]:
    """Every person of a sequence; the GT states use the body model of the person's gender
    from ``bodies_by_gender`` ('m', 'f', 'n': real 3DPW's gendered SMPL files) where given."""
    seq = read_3dpw(seq_path)
    T_CW = torch.as_tensor(seq.cam_poses, dtype=torch.float64)
    T_WC = torch.linalg.inv(T_CW)
    K = torch.as_tensor(seq.K, dtype=torch.float64)
    intr = sequence_intrinsics(seq)
    out = []
    for i in range(seq.n_persons):
        g = seq.genders[i][:1].lower() if seq.genders[i] else "n"
        gt_body = (bodies_by_gender or {}).get(g, body)
        out.append(
            PersonTrack(
                name=seq.name,
                person=i,
                gt_C=to_camera(world_states(seq, gt_body, i), T_CW),
                T_WC=T_WC,
                K=K,
                valid=torch.as_tensor(seq.campose_valid[i]),
                poses2d=seq.poses2d[i],
                intrinsics=intr,
                gender=g,
            )
        )
    return out


def sequence_intrinsics(seq: Sequence3DPW) -> Intrinsics:
    """The sequence's intrinsics with its image size (from intrinsics.json beside a synthetic
    sequence; real 3DPW: 1080x1920 portrait, else a size that centres the principal point)."""
    from ..models.inputs import intrinsics_from_matrix

    video = seq.video_path() if seq.path is not None else None
    side = video.parent / "intrinsics.json" if video is not None else None
    if side is not None and side.is_file():
        from ..io.intrinsics import read_intrinsics

        return read_intrinsics(side)
    K = seq.K
    if abs(K[0, 2] - 540) < 60 and abs(K[1, 2] - 960) < 100:
        return intrinsics_from_matrix(K, 1080, 1920)
    return intrinsics_from_matrix(K)


def sequence_files(root: str | Path, split: str) -> list[Path]:
    """The sequence pickles of a split of a 3DPW-layout dataset, sorted."""
    return sorted((Path(root) / "sequenceFiles" / split).glob("*.pkl"))
