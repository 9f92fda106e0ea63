"""A Gaussian over the body state: a mean ``BodyState`` and 85 log-variances (diagonal Σ over
the error state, paper Sec. IV), plus the change of frame of its root pose."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.state import ERR_DIM, BodyState, ErrSlices


@dataclass
class BodyGaussian:
    """mean: BodyState with batch B; logvar (B,85) natural log of the error-state variances."""

    mean: BodyState
    logvar: torch.Tensor

    @property
    def var(self) -> torch.Tensor:
        return self.logvar.exp()

    def map(self, fn) -> BodyGaussian:
        return BodyGaussian(self.mean.map(fn), fn(self.logvar))

    def detach(self) -> BodyGaussian:
        return self.map(lambda a: a.detach())

    @staticmethod
    def cat(items: list[BodyGaussian]) -> BodyGaussian:
        return BodyGaussian(BodyState.cat([g.mean for g in items]), torch.cat([g.logvar for g in items]))

    @staticmethod
    def where(mask: torch.Tensor, a: BodyGaussian, b: BodyGaussian) -> BodyGaussian:
        """Row-wise ``a`` where ``mask`` (B,) else ``b``."""
        return BodyGaussian(BodyState.where(mask, a.mean, b.mean), torch.where(mask[:, None], a.logvar, b.logvar))

    @staticmethod
    def nan(batch: int, dtype=torch.float32) -> BodyGaussian:
        """Rows that hold no estimate (NaN everywhere)."""
        g = BodyGaussian(BodyState.neutral(batch, dtype=dtype), torch.zeros(batch, ERR_DIM, dtype=dtype))
        return g.map(lambda a: torch.full_like(a, float("nan")))

    def transformed(self, T_AB: torch.Tensor) -> BodyGaussian:
        """The same body with its root pose moved from frame B to frame A (T_AB (B,4,4)).

        ``r_A = R r_B + t``, ``q_A = q(R) ⊗ q_B``. The root errors rotate with R (the Jacobian
        J_CH of paper Sec. V-A is blockdiag(R, R) for the left perturbation); with Σ kept
        diagonal, the new variances are ``diag(R D Rᵀ) = (R ⊙ R) d``.
        """
        return BodyGaussian(self.mean.transformed(T_AB), rotate_root_logvar(self.logvar, T_AB[:, :3, :3]))


def rotate_root_logvar(logvar: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """Root position/orientation log-variances (B,85) after a frame rotation R (B,3,3)."""
    S = ErrSlices
    R2 = R * R
    out = logvar.clone()
    for sl in (S.r_CH, S.q_CH):
        out[:, sl] = torch.log((R2 @ logvar[:, sl].exp()[..., None])[..., 0])
    return out
