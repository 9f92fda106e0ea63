"""A Gaussian over the body state: a mean ``BodyState`` and 85 log-variances (diagonal Σ over
the error state, paper Sec. IV), plus the change of frame of its root pose."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.state import BodyState, ErrSlices
from ..geometry.rotations import quat_product, rotmat_to_quat


@dataclass
class BodyGaussian:
    """mean: BodyState with batch B; logvar (B,85) natural log of the error-state variances."""

    mean: BodyState
    logvar: torch.Tensor

    @property
    def var(self) -> torch.Tensor:
        return self.logvar.exp()

    def map(self, fn) -> "BodyGaussian":
        return BodyGaussian(self.mean.map(fn), fn(self.logvar))

    def detach(self) -> "BodyGaussian":
        return self.map(lambda a: a.detach())

    @staticmethod
    def cat(items: list["BodyGaussian"]) -> "BodyGaussian":
        m = [g.mean for g in items]
        return BodyGaussian(
            BodyState(*(torch.cat([getattr(s, f) for s in m]) for f in ("betas", "theta", "r_CH", "q_CH"))),
            torch.cat([g.logvar for g in items]),
        )

    def transformed(self, T_AB: torch.Tensor) -> "BodyGaussian":
        """The same body with its root pose moved from frame B to frame A (T_AB (B,4,4)).

        ``r_A = R r_B + t``, ``q_A = q(R) ⊗ q_B``. The root errors rotate with R (the Jacobian
        J_CH of paper Sec. V-A is blockdiag(R, R) for the left perturbation); with Σ kept
        diagonal, the new variances are ``diag(R D Rᵀ) = (R ⊙ R) d``.
        """
        R, t = T_AB[:, :3, :3], T_AB[:, :3, 3]
        m = self.mean
        mean = BodyState(
            m.betas,
            m.theta,
            (R @ m.r_CH[..., None])[..., 0] + t,
            quat_product(rotmat_to_quat(R), m.q_CH),
        )
        return BodyGaussian(mean, rotate_root_logvar(self.logvar, R))


def rotate_root_logvar(logvar: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """Root position/orientation log-variances (B,85) after a frame rotation R (B,3,3)."""
    S = ErrSlices
    R2 = R * R
    out = logvar.clone()
    for sl in (S.r_CH, S.q_CH):
        out[:, sl] = torch.log((R2 @ logvar[:, sl].exp()[..., None])[..., 0])
    return out
