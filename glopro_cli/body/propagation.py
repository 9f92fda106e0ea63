"""Linear uncertainty propagation from the 85-dim error state to 3D joints, vertices and pixels
(paper Eq. 6-7, 11-12):

    vec(_C V) ~ N(S(ξ̂), J_V Σ J_Vᵀ),     vec(H) ~ N(π(L̂), J_π Σ_L J_πᵀ)

The Jacobians are analytic. For the left perturbation of a joint's local rotation,
``q_j ← Exp(dφ) ⊗ q_j``, every point x driven by joint j's subtree rotates about the posed joint
p_j around the axis ``R_parent(j) dφ``, so ``∂x/∂dφ = −[x − p_j]× R_parent(j)`` weighted by the
skinning weights of that subtree (plus the pose-blend term when the model has posedirs). β moves
the rest vertices (shape blend) and, through joint regression, every joint of the chain.
The Monte-Carlo reference (sample ξ, skin, empirical covariance) is the ProHMR-style baseline.
"""

from __future__ import annotations

import torch

from ..geometry.camera import project_gaussian
from ..geometry.rotations import skew
from .lbs import Chain, pose_blend, pose_chain, skin, joints45
from .model import BodyModel
from .state import ERR_DIM, ErrSlices, BodyState


def _parent_rotations(model: BodyModel, chain: Chain) -> torch.Tensor:
    """The rotation of each joint's perturbation axis in C (B,24,3,3): identity for the root
    (q_CH is perturbed in the camera frame), the parent's world rotation otherwise."""
    B = chain.R_world.shape[0]
    eye = torch.eye(3, dtype=chain.t.dtype, device=chain.t.device).expand(B, 1, 3, 3)
    return torch.cat([eye, chain.R_world[:, model.parents[1:]]], 1)


def _joint_shape_derivatives(model: BodyModel, chain: Chain) -> tuple[torch.Tensor, torch.Tensor]:
    """∂p_k/∂β and ∂t_k/∂β, each (B,24,3,10), through the kinematic chain."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    dJ = m["dJ_dbetas"]  # (24,3,10)
    R = chain.R_world
    dp = [torch.zeros(R.shape[0], 3, dJ.shape[-1], dtype=R.dtype, device=R.device)]  # root at r_CH
    for k in range(1, 24):
        par = int(model.parents[k])
        dp.append(dp[par] + R[:, par] @ (dJ[k] - dJ[par]))
    dp = torch.stack(dp, 1)
    dt = dp - R @ dJ
    return dp, dt


def _assemble(J_beta, J_rot, dtype, device) -> torch.Tensor:
    """Stack the parts into (B,P,3,85) in the error-state order. J_beta (B,P,3,10);
    J_rot (B,P,24,3,3) with the root's block first."""
    B, P = J_beta.shape[:2]
    S = ErrSlices
    J = torch.zeros(B, P, 3, ERR_DIM, dtype=dtype, device=device)
    J[..., S.betas] = J_beta
    J[..., S.theta] = J_rot[:, :, 1:].permute(0, 1, 3, 2, 4).reshape(B, P, 3, 69)
    J[..., S.r_CH] = torch.eye(3, dtype=dtype, device=device)
    J[..., S.q_CH] = J_rot[:, :, 0]
    return J


def vertex_jacobian(model: BodyModel, chain: Chain, ids: torch.Tensor | None = None) -> torch.Tensor:
    """J_V = ∂v/∂dξ (B,P,3,85) for all vertices (ids None) or the vertices ``ids``."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    W = m["weights"] if ids is None else m["weights"][ids]  # (P,24)
    S = m["subtree"]  # (24,24)
    v_posed = pose_blend(model, chain, ids)  # (B,P,3)
    # x_ik: vertex i moved rigidly with joint k; y: weighted; u: moment arm about p_j per subtree
    x = torch.einsum("nkab,npb->npka", chain.R_world, v_posed) + chain.t[:, None]
    y = W[None, :, :, None] * x
    ysub = torch.einsum("jk,npkc->npjc", S, y)
    wsub = W @ S.T  # (P,24): weight of each joint's subtree
    u = ysub - wsub[None, :, :, None] * chain.joints24[:, None]
    J_rot = -skew(u) @ _parent_rotations(model, chain)[:, None]  # (B,P,24,3,3)

    R_blend = torch.einsum("pk,nkab->npab", W, chain.R_world)
    if m["posedirs"] is not None:
        # Pose blend: ∂vec(R_j − I)/∂dφ_a = vec([e_a]× R_j), then skinned by R_blend
        eye = torch.eye(3, dtype=u.dtype, device=u.device)
        dR = (skew(eye)[None, None] @ chain.rotmats[:, 1:, None]).flatten(-2)  # (B,23,3a,9)
        P = m["posedirs"] if ids is None else m["posedirs"][ids]
        dv = torch.einsum("pcjf,njaf->npjca", P.reshape(P.shape[0], 3, 23, 9), dR)
        J_rot[:, :, 1:] = J_rot[:, :, 1:] + R_blend[:, :, None] @ dv

    _, dt = _joint_shape_derivatives(model, chain)
    shapedirs = m["shapedirs"] if ids is None else m["shapedirs"][ids]
    J_beta = R_blend @ shapedirs + torch.einsum("pk,nkcb->npcb", W, dt)
    return _assemble(J_beta, J_rot, u.dtype, u.device)


def joint24_jacobian(model: BodyModel, chain: Chain) -> torch.Tensor:
    """∂p_k/∂dξ (B,24,3,85) of the 24 posed kinematic joints."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    p = chain.joints24
    dp, _ = _joint_shape_derivatives(model, chain)
    arm = (p[:, :, None] - p[:, None, :]) * m["subtree"].T[None, :, :, None]  # (B,k,j,3)
    J_rot = -skew(arm) @ _parent_rotations(model, chain)[:, None]
    return _assemble(dp, J_rot, p.dtype, p.device)


def joints45_jacobian(model: BodyModel, chain: Chain) -> torch.Tensor:
    """J_L (B,45,3,85): the 24 kinematic joints, then the 21 vertex-picked ones."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    return torch.cat(
        [joint24_jacobian(model, chain), vertex_jacobian(model, chain, m["extra_vertex_ids"])], 1
    )


def covariances(J: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """Per-point 3×3 blocks of J Σ Jᵀ for diagonal Σ: J (B,P,3,85), var (B,85) -> (B,P,3,3)."""
    A = J * var.sqrt()[:, None, None, :]
    return A @ A.transpose(-1, -2)


def propagate_joints(model: BodyModel, state: BodyState, var: torch.Tensor):
    """Means (B,45,3) and covariances (B,45,3,3) of the 45 joints in C."""
    chain = pose_chain(model, state)
    return joints45(model, chain), covariances(joints45_jacobian(model, chain), var)


def propagate_vertices(model: BodyModel, state: BodyState, var: torch.Tensor):
    """Means (B,V,3) and covariances (B,V,3,3) of every vertex in C."""
    posed = skin(model, state)
    return posed.vertices, covariances(vertex_jacobian(model, posed.chain), var)


def propagate_joints_2d(model: BodyModel, state: BodyState, var: torch.Tensor, K: torch.Tensor):
    """2D Gaussians of the 45 joints in the image of K (3,3): means (B,45,2), covs (B,45,2,2)."""
    mean, cov = propagate_joints(model, state, var)
    return project_gaussian(mean, cov, K)


def monte_carlo(
    model: BodyModel,
    state: BodyState,
    var: torch.Tensor,
    n_samples: int,
    what: str = "joints",
    chunk: int = 512,
    generator: torch.Generator | None = None,
):
    """Sampling reference for one state (batch 1): draw dξ ~ N(0, diag var), skin ``ξ ⊞ dξ``, and
    return the sample mean (P,3) and covariance (P,3,3) of the joints ("joints") or vertices."""
    if state.betas.shape[0] != 1:
        raise ValueError("monte_carlo takes a single state (batch size 1)")
    sigma = var[0].sqrt()
    s1 = s2 = None
    done = 0
    while done < n_samples:
        n = min(chunk, n_samples - done)
        d = torch.randn(n, ERR_DIM, dtype=sigma.dtype, device=sigma.device, generator=generator) * sigma
        batch = state.map(lambda a: a.expand(n, *a.shape[1:])).boxplus(d)
        pts = joints45(model, pose_chain(model, batch)) if what == "joints" else skin(model, batch).vertices
        a, b = pts.sum(0), torch.einsum("npc,npd->pcd", pts, pts)
        s1, s2 = (a, b) if s1 is None else (s1 + a, s2 + b)
        done += n
    mean = s1 / n_samples
    cov = (s2 - n_samples * mean[..., :, None] * mean[..., None, :]) / (n_samples - 1)
    return mean, cov
