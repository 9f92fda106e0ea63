"""The training objective of paper Eq. 15:

L = L_NLL + λ_KL L_KL + λ_RP L_RP + λ_β ‖β‖²,   λ_KL = λ_RP = 1, λ_β = 0.001
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.model import BodyModel
from ..body.propagation import propagate_joints
from ..body.state import BodyState
from ..geometry.camera import project_gaussian
from ..keypoints import JOINT_IDS, LANDMARK_IDS
from ..models.gaussian import BodyGaussian


@dataclass
class LossWeights:
    nll: float = 1.0
    kl: float = 1.0
    rp: float = 1.0
    beta: float = 0.001


def nll(g: BodyGaussian, gt: BodyState, deterministic: bool = False) -> torch.Tensor:
    """L_NLL (B,): ``eᵀ Σ⁻¹ e + log det Σ`` over the 85-dim error ``e = ξ_gt ⊟ ξ̂`` (the paper's
    form, without the factor 1/2 and the constant). ``deterministic`` (no-cov): ``‖e‖²`` (L2)."""
    e = gt.boxminus(g.mean)
    if deterministic:
        return (e * e).sum(-1)
    return (e * e * torch.exp(-g.logvar) + g.logvar).sum(-1)


def gaussian_kl_2d(m_p, S_p, m_q, S_q) -> torch.Tensor:
    """KL(N(m_p, S_p) ‖ N(m_q, S_q)) for 2D Gaussians (…,2), (…,2,2) -> (…)."""
    S_q_inv = torch.linalg.inv(S_q)
    d = (m_q - m_p)[..., None]
    tr = (S_q_inv @ S_p).diagonal(dim1=-2, dim2=-1).sum(-1)
    maha = (d.transpose(-1, -2) @ S_q_inv @ d)[..., 0, 0]
    return 0.5 * (tr + maha - 2 + torch.logdet(S_q) - torch.logdet(S_p))


def reprojection_terms(
    body: BodyModel,
    g: BodyGaussian,
    K: torch.Tensor,
    kp: torch.Tensor,
    kp_cov: torch.Tensor,
    confidence: torch.Tensor,
    scale: torch.Tensor,
    deterministic: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_KL, L_RP), each (B,), over the landmarks with a body-model counterpart.

    The predicted 2D Gaussian of each joint comes from propagating Σ through J_L and J_π (Eq.
    11-12) into the image of K (3,3); kp (B,33,2) px and kp_cov (B,33,2,2) px² are the detector's
    Gaussians, confidence (B,33) weights them. Both terms are measured in units of ``scale``
    (B,) pixels (the person's size), so that λ = 1 balances them against the NLL whatever the
    image resolution; the KL is scale-free anyway.
    """
    mean3, cov3 = propagate_joints(body, g.mean, g.var)
    mean2, cov2 = project_gaussian(mean3[:, list(JOINT_IDS)], cov3[:, list(JOINT_IDS)], K)
    eye = torch.eye(2, dtype=mean2.dtype, device=mean2.device)
    s = scale[:, None, None]
    m_p, S_p = mean2 / s, cov2 / (s[..., None] ** 2) + 1e-6 * eye
    m_q = kp[:, list(LANDMARK_IDS)] / s
    S_q = kp_cov[:, list(LANDMARK_IDS)] / (s[..., None] ** 2) + 1e-6 * eye
    w = confidence[:, list(LANDMARK_IDS)]
    rp = (w * ((m_p - m_q) ** 2).sum(-1)).sum(-1)
    if deterministic:
        return torch.zeros_like(rp), rp
    kl = (w * gaussian_kl_2d(m_p, S_p, m_q, S_q)).sum(-1)
    return kl, rp


def beta_prior(g: BodyGaussian) -> torch.Tensor:
    """L_β (B,) = ‖β̂‖²."""
    return (g.mean.betas**2).sum(-1)
