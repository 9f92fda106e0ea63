"""SE(3) as 4x4 homogeneous matrices. ``T_AB`` maps coordinates in frame B to frame A.

TUM trajectories store ``T_WC`` as ``tx ty tz qx qy qz qw``; 3DPW's ``cam_poses`` are ``T_CW``.
"""

from __future__ import annotations

import torch

from .rotations import quat_normalize, quat_to_rotmat, rotmat_to_quat


def make(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Build T (..., 4, 4) from a rotation (..., 3, 3) and translation (..., 3)."""
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def from_quat_trans(q: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """T from a unit quaternion (..., 4, xyzw) and a translation (..., 3)."""
    return make(quat_to_rotmat(quat_normalize(q)), t)


def to_quat_trans(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(q xyzw (..., 4), t (..., 3)) of T (..., 4, 4)."""
    return rotmat_to_quat(T[..., :3, :3]), T[..., :3, 3]


def inverse(T: torch.Tensor) -> torch.Tensor:
    """``T_BA`` from ``T_AB`` (..., 4, 4), using the rotation's transpose."""
    Rt = T[..., :3, :3].transpose(-1, -2)
    return make(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def compose(T_AB: torch.Tensor, T_BC: torch.Tensor) -> torch.Tensor:
    """``T_AC = T_AB T_BC``."""
    return T_AB @ T_BC


def apply(T_AB: torch.Tensor, p_B: torch.Tensor) -> torch.Tensor:
    """Points (..., N, 3) in B -> A, with T_AB (..., 4, 4) broadcast over N."""
    return p_B @ T_AB[..., :3, :3].transpose(-1, -2) + T_AB[..., None, :3, 3]
