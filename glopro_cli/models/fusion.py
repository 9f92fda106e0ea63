"""Fusion of the image prior ξ_I and the motion prior ξ_M into the posterior ξ (paper Sec. V-A,
"Fusion Model"): a per-dimension Kalman update in the tangent space, then a learned
state-dependent residual added to the posterior mean. No detection → the motion prior; no
history → the image prior."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ..body.state import ERR_DIM
from .gaussian import BodyGaussian
from .layers import ResMLP


@dataclass
class FusionConfig:
    hidden: int = 256
    residual: bool = True


def kalman_fuse(g_I: BodyGaussian, g_M: BodyGaussian) -> tuple[BodyGaussian, torch.Tensor, torch.Tensor]:
    """Per-dimension Kalman update: ``ξ = ξ_M ⊞ G ⊙ (ξ_I ⊟ ξ_M)``, gain ``G = Σ_M / (Σ_M + Σ_I)``,
    ``Σ = (1 − G) Σ_M``. For rotations this is ``q = Exp(G ⊙ Log(q_I ⊗ q_M⁻¹)) ⊗ q_M``. (The
    gain is the paper's K; ``K`` is the camera intrinsics everywhere else in the code.)
    Returns the posterior, the gain (B,85) and the innovation ξ_I ⊟ ξ_M (B,85)."""
    gain = torch.sigmoid(g_M.logvar - g_I.logvar)  # = Σ_M / (Σ_M + Σ_I), stable in log space
    innovation = g_I.mean.boxminus(g_M.mean)
    mean = g_M.mean.boxplus(gain * innovation)
    logvar = g_M.logvar + torch.log1p(-gain.clamp(max=1 - 1e-7))
    return BodyGaussian(mean, logvar), gain, innovation


class Fusion(nn.Module):
    def __init__(self, cfg: FusionConfig | None = None):
        super().__init__()
        self.cfg = cfg or FusionConfig()
        self.residual = ResMLP(4 * ERR_DIM, self.cfg.hidden, ERR_DIM, blocks=1, zero_last=True)

    def forward(self, g_I: BodyGaussian | None, g_M: BodyGaussian | None) -> BodyGaussian:
        if g_I is None and g_M is None:
            raise ValueError("fusion needs at least one prior")
        if g_M is None:
            return g_I
        if g_I is None:
            return g_M
        post, gain, innovation = kalman_fuse(g_I, g_M)
        if not self.cfg.residual:
            return post
        r = self.residual(torch.cat([innovation, g_I.logvar, g_M.logvar, gain], -1))
        return BodyGaussian(post.mean.boxplus(r).normalized(), post.logvar)
