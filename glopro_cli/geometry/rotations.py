"""Rotations in the project's conventions, on top of roma.

Quaternions are Hamilton, unit, stored ``x y z w``. Rotation errors are rotation vectors ``dphi``
(radians) in the left-perturbation convention of the paper (Sec. III-A, ``δq = q̃ ⊗ q⁻¹``):

    q_true = Exp(dphi) ⊗ q_hat          (boxplus)
    dphi   = Log(q_true ⊗ q_hat⁻¹)      (boxminus)

so ``dphi ≈ 2 δq_{1:3}`` for small errors.
"""

from __future__ import annotations

import roma
import torch

quat_product = roma.quat_product
quat_to_rotmat = roma.unitquat_to_rotmat
rotmat_to_quat = roma.rotmat_to_unitquat
rotvec_to_quat = roma.rotvec_to_unitquat
quat_slerp = roma.unitquat_slerp


def quat_to_rotvec(q: torch.Tensor) -> torch.Tensor:
    """Shortest-arc rotation vector of a unit quaternion (..., 4) -> (..., 3)."""
    return roma.unitquat_to_rotvec(q, shortest_arc=True)


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Inverse of a unit quaternion (..., 4)."""
    return roma.quat_conjugation(q)


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def quat_canonical(q: torch.Tensor) -> torch.Tensor:
    """The sign of ``q`` with w >= 0 (q and -q are the same rotation)."""
    return torch.where(q[..., 3:4] < 0, -q, q)


def quat_identity(*shape: int, dtype=torch.float32, device=None) -> torch.Tensor:
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 3] = 1.0
    return q


def quat_boxplus(q: torch.Tensor, dphi: torch.Tensor) -> torch.Tensor:
    """``Exp(dphi) ⊗ q``: perturb q (..., 4) on the left by a rotation vector (..., 3)."""
    return quat_product(rotvec_to_quat(dphi), q)


def quat_boxminus(q1: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
    """``Log(q1 ⊗ q0⁻¹)``: the rotation vector that takes q0 to q1 (left convention)."""
    return quat_to_rotvec(quat_product(q1, quat_conj(q0)))


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix ``[v]×`` of (..., 3) vectors -> (..., 3, 3)."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2)
