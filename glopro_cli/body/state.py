"""The body state ξ and its error state (paper Sec. III-B) — the one owner of this layout.

Glossary (the paper's symbols, spelled the same everywhere in the code):
    xi        body state mean, 109 numbers: [β (10), θ (23×4), r_CH (3), q_CH (4)]
    dxi       error state / tangent vector, 85 numbers: [β (10), θ (23×3), r_CH (3), q_CH (3)]
    Sigma     covariance of dxi; diagonal, stored as 85 variances (paper Sec. IV)
    beta      SMPL shape coefficients
    theta     23 parent-relative joint rotations (SMPL joints 1..23) as unit quaternions xyzw
    r_CH      pelvis (root joint) position in camera coordinates, metres
    q_CH      root orientation: rotation of the body frame H in the camera frame C
    xi_I      image-model prior, xi_M motion-model prior (both mean + Sigma)
    T_AB      4x4 transform mapping coordinates in frame B to frame A (W world, C camera, H body)

Rotation errors are rotation vectors ``dphi`` with ``q_true = Exp(dphi) ⊗ q_hat`` (rad; variances
in rad²). Mapping to SMPL's own parameters: ``global_orient = q_CH``,
``transl = r_CH − J_0(β)``, ``body_pose = rotvec(θ)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry.rotations import (
    quat_boxminus,
    quat_boxplus,
    quat_canonical,
    quat_identity,
    quat_normalize,
    quat_product,
    quat_to_rotvec,
    rotmat_to_quat,
)

N_BETAS = 10
N_BODY_JOINTS = 23

MEAN_DIM = 109
ERR_DIM = 85


class MeanSlices:
    """Where each part sits in the 109-number mean."""

    betas = slice(0, 10)
    theta = slice(10, 102)  # 23 x 4
    r_CH = slice(102, 105)
    q_CH = slice(105, 109)


class ErrSlices:
    """Where each part sits in the 85-number error state (and in Sigma's diagonal)."""

    betas = slice(0, 10)
    theta = slice(10, 79)  # 23 x 3
    r_CH = slice(79, 82)
    q_CH = slice(82, 85)


STATE_FIELDS = ("betas", "theta", "r_CH", "q_CH")  # BodyState's fields, in the layout's order
ERR_PART_SHAPES = {"betas": (10,), "theta": (23, 3), "r_CH": (3,), "q_CH": (3,)}


@dataclass
class BodyState:
    """A batch of body-state means. Shapes: betas (..., 10), theta (..., 23, 4), r_CH (..., 3),
    q_CH (..., 4); quaternions xyzw, unit."""

    betas: torch.Tensor
    theta: torch.Tensor
    r_CH: torch.Tensor
    q_CH: torch.Tensor

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def neutral(cls, *batch: int, dtype=torch.float32, device=None, depth: float = 0.0) -> BodyState:
        """Mean shape, zero posture, identity orientation, pelvis at (0, 0, depth)."""
        r = torch.zeros(*batch, 3, dtype=dtype, device=device)
        r[..., 2] = depth
        return cls(
            betas=torch.zeros(*batch, N_BETAS, dtype=dtype, device=device),
            theta=quat_identity(*batch, N_BODY_JOINTS, dtype=dtype, device=device),
            r_CH=r,
            q_CH=quat_identity(*batch, dtype=dtype, device=device),
        )

    @classmethod
    def unpack(cls, xi: torch.Tensor) -> BodyState:
        """From the flat mean (..., 109)."""
        if xi.shape[-1] != MEAN_DIM:
            raise ValueError(f"a body-state mean has {MEAN_DIM} numbers, got {xi.shape[-1]}")
        S = MeanSlices
        return cls(
            betas=xi[..., S.betas],
            theta=xi[..., S.theta].reshape(*xi.shape[:-1], N_BODY_JOINTS, 4),
            r_CH=xi[..., S.r_CH],
            q_CH=xi[..., S.q_CH],
        )

    def pack(self) -> torch.Tensor:
        """The flat mean (..., 109)."""
        batch = self.betas.shape[:-1]
        return torch.cat([self.betas, self.theta.reshape(*batch, N_BODY_JOINTS * 4), self.r_CH, self.q_CH], -1)

    # -- manifold operations ------------------------------------------------------------------
    def boxplus(self, dxi: torch.Tensor) -> BodyState:
        """``xi ⊞ dxi``: vector parts add, rotations are perturbed on the left."""
        d = split_err(dxi)
        return BodyState(
            betas=self.betas + d["betas"],
            theta=quat_boxplus(self.theta, d["theta"]),
            r_CH=self.r_CH + d["r_CH"],
            q_CH=quat_boxplus(self.q_CH, d["q_CH"]),
        )

    def boxminus(self, other: BodyState) -> torch.Tensor:
        """``self ⊟ other`` (..., 85): the error state with ``other ⊞ (self ⊟ other) = self``."""
        return join_err(
            betas=self.betas - other.betas,
            theta=quat_boxminus(self.theta, other.theta),
            r_CH=self.r_CH - other.r_CH,
            q_CH=quat_boxminus(self.q_CH, other.q_CH),
        )

    def normalized(self) -> BodyState:
        """Quaternions re-normalised and made w >= 0 (after a network or an average)."""
        return BodyState(
            self.betas,
            quat_canonical(quat_normalize(self.theta)),
            self.r_CH,
            quat_canonical(quat_normalize(self.q_CH)),
        )

    # -- SMPL parameters ----------------------------------------------------------------------
    def to_smpl(self, J0: torch.Tensor) -> dict[str, torch.Tensor]:
        """smplx-style parameters; J0 (..., 3) is the rest pelvis J_0(β) of the body model."""
        return {
            "betas": self.betas,
            "global_orient": quat_to_rotvec(self.q_CH),
            "body_pose": quat_to_rotvec(self.theta),
            "transl": self.r_CH - J0,
        }

    def map(self, fn) -> BodyState:
        """Apply ``fn`` to every tensor (indexing, .to(), detach ...)."""
        return BodyState(fn(self.betas), fn(self.theta), fn(self.r_CH), fn(self.q_CH))

    def transformed(self, T_AB: torch.Tensor) -> BodyState:
        """The root pose moved from frame B to frame A (T_AB (..., 4, 4)): ``r_A = R r_B + t``,
        ``q_A = q(R) ⊗ q_B``; shape and posture are frame-free."""
        R, t = T_AB[..., :3, :3], T_AB[..., :3, 3]
        return BodyState(
            self.betas, self.theta, (R @ self.r_CH[..., None])[..., 0] + t, quat_product(rotmat_to_quat(R), self.q_CH)
        )

    @staticmethod
    def cat(states: list[BodyState]) -> BodyState:
        """Batches joined along the first axis."""
        return BodyState(*(torch.cat([getattr(s, f) for s in states]) for f in STATE_FIELDS))

    @staticmethod
    def where(mask: torch.Tensor, a: BodyState, b: BodyState) -> BodyState:
        """Row-wise ``a`` where ``mask`` (B,) else ``b``."""

        def pick(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
            return torch.where(mask.view(-1, *([1] * (x.dim() - 1))), x, y)

        return BodyState(*(pick(getattr(a, f), getattr(b, f)) for f in STATE_FIELDS))


def split_err(dxi: torch.Tensor) -> dict[str, torch.Tensor]:
    """Named parts of an error-state vector (..., 85) (also of Sigma's 85 variances)."""
    if dxi.shape[-1] != ERR_DIM:
        raise ValueError(f"an error state has {ERR_DIM} numbers, got {dxi.shape[-1]}")
    S = ErrSlices
    return {
        "betas": dxi[..., S.betas],
        "theta": dxi[..., S.theta].reshape(*dxi.shape[:-1], N_BODY_JOINTS, 3),
        "r_CH": dxi[..., S.r_CH],
        "q_CH": dxi[..., S.q_CH],
    }


def join_err(betas: torch.Tensor, theta: torch.Tensor, r_CH: torch.Tensor, q_CH: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`split_err` -> (..., 85)."""
    batch = betas.shape[:-1]
    return torch.cat([betas, theta.reshape(*batch, N_BODY_JOINTS * 3), r_CH, q_CH], -1)
