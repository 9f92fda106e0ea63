"""The training objective of paper Eq. 15:

L = L_NLL + λ_KL L_KL + λ_RP L_RP + λ_β ‖β‖²,   λ_KL = λ_RP = 1, λ_β = 0.001

plus, optionally (weights 0 by default), the NLL of what the evaluation scores: the 45 joints'
3D Gaussians propagated through J_L (Eq. 6-7) and the root position's Gaussian in W.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from ..body.lbs import joints45, pose_chain
from ..body.model import BodyModel
from ..body.propagation import propagate_joints
from ..body.state import BodyState, ErrSlices
from ..geometry.camera import project_gaussian
from ..keypoints import JOINT_IDS, LANDMARK_IDS
from ..models.gaussian import BodyGaussian


@dataclass
class LossWeights:
    nll: float = 1.0
    kl: float = 1.0
    rp: float = 1.0
    beta: float = 0.001
    joints3d: float = 0.0  # NLL of the 45 propagated 3D joints (3x3 covariances), mean over joints
    root_world: float = 0.0  # NLL of the root position in W (covariance R Σ_r Rᵀ)


def nll(g: BodyGaussian, gt: BodyState, deterministic: bool = False) -> torch.Tensor:
    """L_NLL (B,): ``eᵀ Σ⁻¹ e + log det Σ`` over the 85-dim error ``e = ξ_gt ⊟ ξ̂`` (the paper's
    form, without the factor 1/2 and the constant). ``deterministic`` (no-cov): ``‖e‖²`` (L2)."""
    e = gt.boxminus(g.mean)
    if deterministic:
        return (e * e).sum(-1)
    return (e * e * torch.exp(-g.logvar) + g.logvar).sum(-1)


def point_nll(err: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """``eᵀ Σ⁻¹ e + log det Σ`` of 3D points: err (…,3), cov (…,3,3) -> (…) (the form of
    :func:`nll`)."""
    cov = cov + 1e-8 * torch.eye(3, dtype=cov.dtype, device=cov.device)
    L = torch.linalg.cholesky(cov)
    z = torch.linalg.solve_triangular(L, err[..., None], upper=False)[..., 0]
    return (z * z).sum(-1) + 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)


def joints_nll(body: BodyModel, g: BodyGaussian, gt: BodyState, deterministic: bool = False) -> torch.Tensor:
    """(B,): the mean over the 45 joints of :func:`point_nll` of the GT joints under the joint
    Gaussians propagated from ``g`` (the χ² the evaluation scores); ``deterministic``: ‖e‖²."""
    mean, cov = propagate_joints(body, g.mean, g.var)
    err = joints45(body, pose_chain(body, gt)) - mean
    if deterministic:
        return (err * err).sum(-1).mean(-1)
    return point_nll(err, cov).mean(-1)


def root_world_nll(g: BodyGaussian, gt: BodyState, T_WC: torch.Tensor | None = None, deterministic: bool = False) -> torch.Tensor:
    """(B,): :func:`point_nll` of the GT root position in W (T_WC (B,4,4); None: in C). With
    Σ_r diagonal and a rigid change of frame it equals the r_CH terms of :func:`nll`; it is a
    separate weight on them."""
    err = gt.r_CH - g.mean.r_CH
    cov = torch.diag_embed(g.var[:, ErrSlices.r_CH])
    if T_WC is not None:
        R = T_WC[:, :3, :3].to(err.dtype)
        err, cov = (R @ err[..., None])[..., 0], R @ cov @ R.transpose(-1, -2)
    return (err * err).sum(-1) if deterministic else point_nll(err, cov)


def evaluated_terms(
    g: BodyGaussian, gt: BodyState, w: LossWeights, T_WC: torch.Tensor | None = None, deterministic: bool = False, body=None
) -> torch.Tensor | float:
    """``λ_J joints_nll + λ_W root_world_nll`` (B,), or 0.0 when both weights are 0 (the
    default: nothing is computed). ``body``: the shipped body model unless given."""
    out = 0.0
    if w.joints3d:
        out = out + w.joints3d * joints_nll(body or default_body(), g, gt, deterministic)
    if w.root_world:
        out = out + w.root_world * root_world_nll(g, gt, T_WC, deterministic)
    return out


@functools.cache
def default_body() -> BodyModel:
    """The shipped body model, loaded once (the motion and fusion stages get no body)."""
    from ..body.model import load_body_model

    return load_body_model()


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
