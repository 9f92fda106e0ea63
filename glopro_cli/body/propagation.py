"""Linear uncertainty propagation from the 85-dim error state to 3D joints, vertices and pixels
(paper Eq. 6-7, 11-12):

    vec(_C V) ~ N(S(ξ̂), J_V Σ J_Vᵀ),     vec(H) ~ N(π(L̂), J_π Σ_L J_πᵀ)

The Jacobians are analytic. For the left perturbation of a joint's local rotation,
``q_j ← Exp(dφ) ⊗ q_j``, every point driven by joint j's subtree rotates about the posed joint p_j
around the axis ``R_parent(j) dφ`` (the root: about r_CH around dφ itself), so

    ∂v_i/∂dφ_j = −[u_ij]× R_parent(j),   u_ij = Σ_{k ∈ subtree(j)} w_ik (R_k ṽ_i + t_k) − w_i,sub(j) p_j

plus the pose-blend term when the model has posedirs. β moves the rest vertices (shape blend)
and, through joint regression, every joint of the chain. The 24 kinematic joints are handled as
points skinned to their own joint with weight 1 (rest position J_k), so joints and vertices share
one code path.

With Σ diagonal, each point's covariance is a sum of per-block quadratic forms,
``Σ_j [u_ij]× Q_j [u_ij]×ᵀ`` with ``Q_j = R_parent(j) diag(σ_j²) R_parent(j)ᵀ``; expanding
``[u]× = Σ_m u_m [e_m]×`` turns the sum over joints into one matrix product over the products
``u_m u_n``, which is what makes full-mesh propagation cheap (no 85-column Jacobian is formed).

The Monte-Carlo reference (sample ξ, skin, empirical covariance) is the ProHMR-style baseline.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry.camera import project_gaussian
from ..geometry.rotations import skew
from .joints import N_SMPL_JOINTS
from .lbs import Chain, joints45, pose_blend, pose_chain, skin
from .model import BodyModel
from .state import ERR_DIM, BodyState, ErrSlices, split_err

# the 6 unique entries of a symmetric 3x3 matrix, and where each of the 9 entries comes from
_SYM = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_FULL_FROM_SYM = (0, 3, 4, 3, 1, 5, 4, 5, 2)


@dataclass
class Points:
    """Points to propagate. W (P,24) skinning weights; v_rest (B,P,3) rest positions after shape
    and pose blend; dv_dbetas (P,3,10) how the rest positions move with β; posedirs (P,3,207)
    how they move with the pose feature, None when they do not (models without posedirs)."""

    W: torch.Tensor
    v_rest: torch.Tensor
    dv_dbetas: torch.Tensor
    posedirs: torch.Tensor | None

    @property
    def has_pose_blend(self) -> bool:
        return self.posedirs is not None


def joint_points(model: BodyModel, chain: Chain) -> Points:
    """The 24 kinematic joints as points: weight 1 on their own joint, rest position J_k."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    eye = torch.eye(N_SMPL_JOINTS, dtype=chain.t.dtype, device=chain.t.device)
    return Points(eye, chain.J_rest, m["dJ_dbetas"], None)


def vertex_points(model: BodyModel, chain: Chain, ids: torch.Tensor | None = None) -> Points:
    """Mesh vertices as points (all, or ``ids``)."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    W = m["weights"] if ids is None else m["weights"][ids]
    Sd = m["shapedirs"] if ids is None else m["shapedirs"][ids]
    Pd = m["posedirs"] if ids is None or m["posedirs"] is None else m["posedirs"][ids]
    return Points(W, pose_blend(model, chain, ids), Sd, Pd)


def joints45_points(model: BodyModel, chain: Chain) -> Points:
    m = model.tensors(chain.t.dtype, chain.t.device)
    a, b = joint_points(model, chain), vertex_points(model, chain, m["extra_vertex_ids"])
    Pd = None if b.posedirs is None else torch.cat([b.posedirs.new_zeros(N_SMPL_JOINTS, 3, 207), b.posedirs])
    return Points(torch.cat([a.W, b.W]), torch.cat([a.v_rest, b.v_rest], 1), torch.cat([a.dv_dbetas, b.dv_dbetas]), Pd)


def _parent_rotations(model: BodyModel, chain: Chain) -> torch.Tensor:
    """The rotation of each joint's perturbation axis in C (B,24,3,3): identity for the root
    (q_CH is perturbed in the camera frame), the parent's world rotation otherwise."""
    B = chain.R_world.shape[0]
    eye = torch.eye(3, dtype=chain.t.dtype, device=chain.t.device).expand(B, 1, 3, 3)
    return torch.cat([eye, chain.R_world[:, model.parents[1:]]], 1)


def _joint_shape_derivatives(model: BodyModel, chain: Chain) -> torch.Tensor:
    """∂t_k/∂β (B,24,3,10) of the skinning translations ``t_k = p_k − R_k J_k``."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    dJ = m["dJ_dbetas"]  # (24,3,10)
    R = chain.R_world
    dp = R.new_zeros(R.shape[0], 24, 3, dJ.shape[-1])  # the root stays at r_CH
    for ix, par in m["levels"]:
        dp[:, ix] = dp[:, par] + R[:, par] @ (dJ[ix] - dJ[par])
    return dp - R @ dJ


def moment_arms(model: BodyModel, chain: Chain, pts: Points) -> tuple[torch.Tensor, torch.Tensor]:
    """u (24,B,3,P), the moment arm of every point about every joint's pivot (zero outside the
    joint's subtree), and the skinned points (B,P,3). Joint-major so that the subtree sums are
    one matrix product."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    B, P = pts.v_rest.shape[:2]
    A = torch.cat([chain.R_world, chain.t[..., None]], -1).reshape(B, 72, 4)
    vh = torch.cat([pts.v_rest, pts.v_rest.new_ones(B, P, 1)], -1)
    x = torch.bmm(A, vh.transpose(1, 2)).view(B, 24, 3, P)  # point i moved rigidly with joint k
    y = (x * pts.W.T[None, :, None, :]).transpose(0, 1).reshape(24, B * 3 * P)
    ysub = (m["subtree"] @ y).view(24, B, 3, P)  # Σ over each joint's subtree
    wsub = (pts.W @ m["subtree"].T).T  # (24,P): each point's weight inside each subtree
    u = torch.addcmul(ysub, wsub[:, None, None, :], chain.joints24.transpose(0, 1)[..., None], value=-1)
    return u, ysub[0].transpose(1, 2)  # the root's subtree is everything: the skinned point


def shape_jacobian(model: BodyModel, chain: Chain, pts: Points) -> torch.Tensor:
    """∂v/∂β (B,P,3,10): ``Σ_k w_ik (R_k ∂ṽ_i/∂β + ∂t_k/∂β)``."""
    B, P = pts.v_rest.shape[:2]
    R_blend = (pts.W @ chain.R_world.reshape(B, 24, 9)).view(B, P, 3, 3)
    dt = _joint_shape_derivatives(model, chain).reshape(B, 24, -1)
    J = (pts.W @ dt).view(B, P, 3, -1)
    for b in range(3):  # R_blend @ dv_dbetas, as three broadcast products (no 4-D temporary)
        J = torch.addcmul(J, R_blend[..., b : b + 1], pts.dv_dbetas[None, :, None, b])
    return J


def jacobian(model: BodyModel, chain: Chain, pts: Points) -> torch.Tensor:
    """J = ∂v/∂dξ (B,P,3,85) in the error-state order."""
    B, P = pts.v_rest.shape[:2]
    u, _ = moment_arms(model, chain, pts)
    Rp = _parent_rotations(model, chain)  # (B,24,3,3)
    # −[u]× R = the cross product of each column of R with u
    u = u.permute(1, 0, 3, 2)  # (B,24,P,3)
    J_rot = torch.linalg.cross(Rp[:, :, None], u[..., None].expand(-1, -1, -1, 3, 3), dim=-2)
    # J_rot (B,24,P,3,3): [joint, point, coordinate, axis]
    if pts.has_pose_blend:
        # Pose blend: ∂vec(R_j − I)/∂dφ_a = vec([e_a]× R_j), then skinned by R_blend
        eye = torch.eye(3, dtype=u.dtype, device=u.device)
        dR = (skew(eye)[None, None] @ chain.rotmats[:, 1:, None]).flatten(-2)  # (B,23,3a,9)
        Pd = pts.posedirs.reshape(P, 3, 23, 9)
        dv = torch.einsum("pcjf,njaf->njpca", Pd, dR)
        R_blend = torch.einsum("pk,nkab->npab", pts.W, chain.R_world)
        J_rot[:, 1:] = J_rot[:, 1:] + R_blend[:, None] @ dv
    S = ErrSlices
    return torch.cat(
        [
            shape_jacobian(model, chain, pts),
            J_rot[:, 1:].permute(0, 2, 3, 1, 4).reshape(B, P, 3, 69),
            torch.eye(3, dtype=u.dtype, device=u.device).expand(B, P, 3, 3),
            J_rot[:, 0],
        ],
        -1,
    )[..., : S.q_CH.stop]


def _covariance_fast(model: BodyModel, chain: Chain, pts: Points, var: torch.Tensor):
    """Means (B,P,3) and covariances (B,P,3,3) through the quadratic-form expansion (no pose
    blend: the rest points do not depend on θ)."""
    B, P = pts.v_rest.shape[:2]
    dtype, device = chain.t.dtype, chain.t.device
    parts = split_err(var)
    rot_var = torch.cat([parts["q_CH"][:, None], parts["theta"]], 1)  # (B,24,3), root first
    Rp = _parent_rotations(model, chain)
    Q = Rp @ (rot_var[..., None] * Rp.transpose(-1, -2))  # (B,24,3,3)
    E = _cross_basis(dtype, device)  # (3,3,3): E[m] = [e_m]×
    # G[j,m,n] = E_m Q_j E_nᵀ, only the 6 unique (c,d) and (m,n) entries; off-diagonal (m,n)
    # products appear twice in Σ u_m u_n G_mn
    G = torch.einsum("mab,jbc,ndc->jmnad", E, Q.reshape(-1, 3, 3), E).reshape(B, 24, 3, 3, 3, 3)
    mi, ni = zip(*_SYM)
    G6 = G[:, :, mi, ni]  # (B,24,6mn,3,3)
    G6 = G6 + torch.cat([torch.zeros_like(G6[:, :, :3]), G[:, :, ni[3:], mi[3:]]], 2)
    ci, di = zip(*_SYM)
    G66 = G6[..., ci, di]  # (B,24,6mn,6cd)

    u, mean = moment_arms(model, chain, pts)  # (24,B,3,P)
    outer = torch.stack([u[:, :, a] * u[:, :, b] for a, b in _SYM], 2).transpose(0, 1)  # (B,24,6,P)
    cov6 = torch.bmm(G66.reshape(B, 24 * 6, 6).transpose(1, 2), outer.reshape(B, 24 * 6, P))  # (B,6,P)

    Jb = shape_jacobian(model, chain, pts) * parts["betas"].sqrt()[:, None, None, :]  # (B,P,3,10)
    cov6 = cov6 + torch.stack([(Jb[:, :, a] * Jb[:, :, b]).sum(-1) for a, b in _SYM], 1)
    cov6[:, :3] += parts["r_CH"][..., None]
    cov = cov6[:, list(_FULL_FROM_SYM)].transpose(1, 2).reshape(B, P, 3, 3)
    return mean, cov


def _cross_basis(dtype, device) -> torch.Tensor:
    E = torch.zeros(3, 3, 3, dtype=dtype, device=device)
    E[0, 1, 2], E[0, 2, 1] = -1, 1
    E[1, 0, 2], E[1, 2, 0] = 1, -1
    E[2, 0, 1], E[2, 1, 0] = -1, 1
    return E


def covariances(J: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """Per-point 3×3 blocks of J Σ Jᵀ for diagonal Σ: J (B,P,3,85), var (B,85) -> (B,P,3,3)."""
    A = J * var.sqrt()[:, None, None, :]
    return A @ A.transpose(-1, -2)


def propagate_points(model: BodyModel, chain: Chain, pts: Points, var: torch.Tensor):
    """Means (B,P,3) and covariances (B,P,3,3) of ``pts`` for error-state variances var (B,85)."""
    if pts.has_pose_blend:
        _, mean = moment_arms(model, chain, pts)
        return mean, covariances(jacobian(model, chain, pts), var)
    return _covariance_fast(model, chain, pts, var)


def joints45_jacobian(model: BodyModel, chain: Chain) -> torch.Tensor:
    """J_L (B,45,3,85): the 24 kinematic joints, then the 21 vertex-picked ones."""
    return jacobian(model, chain, joints45_points(model, chain))


def vertex_jacobian(model: BodyModel, chain: Chain, ids: torch.Tensor | None = None) -> torch.Tensor:
    """J_V (B,P,3,85) for all vertices (ids None) or the vertices ``ids``."""
    return jacobian(model, chain, vertex_points(model, chain, ids))


def propagate_joints(model: BodyModel, state: BodyState, var: torch.Tensor):
    """Means (B,45,3) and covariances (B,45,3,3) of the 45 joints in C."""
    chain = pose_chain(model, state)
    return propagate_points(model, chain, joints45_points(model, chain), var)


def propagate_vertices(model: BodyModel, state: BodyState, var: torch.Tensor):
    """Means (B,V,3) and covariances (B,V,3,3) of every vertex in C."""
    chain = pose_chain(model, state)
    return propagate_points(model, chain, vertex_points(model, chain), var)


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
        batch = state.map(lambda a, n=n: a.expand(n, *a.shape[1:])).boxplus(d)
        pts = joints45(model, pose_chain(model, batch)) if what == "joints" else skin(model, batch).vertices
        a, b = pts.sum(0), torch.einsum("npc,npd->pcd", pts, pts)
        s1, s2 = (a, b) if s1 is None else (s1 + a, s2 + b)
        done += n
    mean = s1 / n_samples
    cov = (s2 - n_samples * mean[..., :, None] * mean[..., None, :]) / (n_samples - 1)
    return mean, cov
