"""SMPL linear blend skinning in the camera frame, from the body state ξ (paper Sec. III-B):

    _C V = [T_CH · _H S(β, θ)]_{1:3}

The steps carry the names of the SMPL equation's terms: shape blend, joint regression, pose
blend, kinematic chain, skinning. The root joint (pelvis) is placed at ``r_CH`` with orientation
``q_CH``, which equals SMPL's ``global_orient = q_CH`` with ``transl = r_CH − J_0(β)``.
Shapes: B is the batch, V the vertices, P a selection of vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry.rotations import quat_to_rotmat
from .model import BodyModel
from .state import BodyState


@dataclass
class Chain:
    """The posed skeleton and the terms that skinning and the Jacobians share.

    betas (B,10); J_rest (B,24,3) regressed rest joints;
    rotmats (B,24,3,3) local rotations (root q_CH first); R_world (B,24,3,3) joint rotations in C;
    joints24 (B,24,3) posed joints in C; t (B,24,3) skinning translations ``p_k − R_k J_k``.
    """

    betas: torch.Tensor
    J_rest: torch.Tensor
    rotmats: torch.Tensor
    R_world: torch.Tensor
    joints24: torch.Tensor
    t: torch.Tensor


def pose_chain(model: BodyModel, state: BodyState) -> Chain:
    """Shape blend, joint regression and the kinematic chain for a batch of states (B,...)."""
    m = model.tensors(state.betas.dtype, state.betas.device)
    # Joint regression from the shaped rest mesh, J = R (T + S β), with R T and R S precomputed
    J_rest = m["J_template"] + torch.einsum("jcb,nb->njc", m["dJ_dbetas"], state.betas)
    rotmats = quat_to_rotmat(torch.cat([state.q_CH[:, None], state.theta], 1))

    # Kinematic chain: root at r_CH, joint k at p_parent + R_parent (J_k − J_parent),
    # evaluated one tree level at a time (all joints of a level share the work)
    B = state.betas.shape[0]
    R_world = rotmats.new_empty(B, 24, 3, 3)
    joints24 = rotmats.new_empty(B, 24, 3)
    R_world[:, 0] = rotmats[:, 0]
    joints24[:, 0] = state.r_CH
    for ix, par in m["levels"]:
        R_par = R_world[:, par]
        R_world[:, ix] = R_par @ rotmats[:, ix]
        joints24[:, ix] = joints24[:, par] + (R_par @ (J_rest[:, ix] - J_rest[:, par])[..., None])[..., 0]
    t = joints24 - (R_world @ J_rest[..., None])[..., 0]
    return Chain(state.betas, J_rest, rotmats, R_world, joints24, t)


def shape_blend(model: BodyModel, chain: Chain, ids: torch.Tensor | None = None) -> torch.Tensor:
    """Rest vertices after the shape blend, ``T + S β`` (B,P,3), for all vertices or ``ids``."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    T = m["v_template"] if ids is None else m["v_template"][ids]
    S = m["shapedirs"] if ids is None else m["shapedirs"][ids]
    return T + torch.einsum("vcb,nb->nvc", S, chain.betas)


def pose_blend(model: BodyModel, chain: Chain, ids: torch.Tensor | None = None) -> torch.Tensor:
    """Rest vertices (B,P,3) after shape and pose blend: ``v_shaped + P · vec(R(θ) − I)``."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    v = shape_blend(model, chain, ids)
    if m["posedirs"] is None:
        return v
    eye = torch.eye(3, dtype=chain.t.dtype, device=chain.t.device)
    feat = (chain.rotmats[:, 1:] - eye).flatten(1)  # (B, 207)
    P = m["posedirs"] if ids is None else m["posedirs"][ids]
    return v + torch.einsum("vcf,nf->nvc", P, feat)


def skin_vertices(model: BodyModel, chain: Chain, ids: torch.Tensor | None = None) -> torch.Tensor:
    """Skinning: ``v = Σ_k w_k (R_k v_posed + t_k)`` for all vertices or ``ids`` -> (B,P,3)."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    W = m["weights"] if ids is None else m["weights"][ids]
    v_posed = pose_blend(model, chain, ids)
    R_blend = torch.einsum("vk,nkab->nvab", W, chain.R_world)
    t_blend = torch.einsum("vk,nkc->nvc", W, chain.t)
    return (R_blend @ v_posed[..., None])[..., 0] + t_blend


def joints45(model: BodyModel, chain: Chain) -> torch.Tensor:
    """The 24 kinematic joints and the 21 vertex-picked extra joints (B,45,3), camera frame."""
    m = model.tensors(chain.t.dtype, chain.t.device)
    return torch.cat([chain.joints24, skin_vertices(model, chain, m["extra_vertex_ids"])], 1)


@dataclass
class Posed:
    vertices: torch.Tensor  # (B,V,3) camera frame, metres
    joints: torch.Tensor  # (B,45,3) camera frame, metres
    chain: Chain


def skin(model: BodyModel, state: BodyState) -> Posed:
    """The posed mesh and its 45 joints for a batch of states with one batch dimension."""
    chain = pose_chain(model, state)
    verts = skin_vertices(model, chain)
    extra = verts[:, model.tensors(verts.dtype, verts.device)["extra_vertex_ids"]]
    return Posed(verts, torch.cat([chain.joints24, extra], 1), chain)
