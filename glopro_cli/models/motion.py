"""Motion model: the prior ξ_M at frame k from the last M posteriors (paper Sec. V-A, Eq. 8-10).

Past states are moved into the body frame H_{k−1} with the camera poses,

    T_{W H_j} = T_{W C_j} T_{C_j H_j},     T_{H_{k−1} H_j} = T_{W H_{k−1}}⁻¹ T_{W H_j},

their root covariances rotated with J_CH; a GRU reads them (oldest first), an MLP decodes the
state at k in H_{k−1} (mean and log-variance) as a change from a constant-velocity guess, and the
result is moved back into C_k. The model never sees the camera's motion, so it generalises across
camera trajectories. With ``use_world=False`` (the paper's no-world ablation) the camera poses are
ignored and states stay in camera frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from ..body.state import ERR_DIM, BodyState, split_err
from ..geometry import se3
from ..geometry.rotations import quat_boxplus, quat_conj, quat_to_rotmat
from .gaussian import BodyGaussian
from .layers import ResMLP, bounded_logvar, rotmat_to_rot6d

STEP_DIM = 10 + 23 * 6 + 3 + 6 + ERR_DIM  # β, θ (6D), r, q (6D), log-variances
# The smallest σ the motion model reads (m or rad): inputs are clamped to the range it was
# trained on (the trainer's noise starts at 0.01 with a ×e^±0.9 spread); an image prior can be
# far more confident on joints that barely move, and a GRU fed such values extrapolates badly.
MIN_INPUT_SIGMA = 0.005
_MIN_INPUT_LOGVAR = 2 * math.log(MIN_INPUT_SIGMA)


@dataclass
class MotionModelConfig:
    history: int = 4  # M
    hidden: int = 256
    layers: int = 1
    use_world: bool = True  # False: the no-world ablation
    deterministic: bool = False  # the no-cov ablation


def root_transform(state: BodyState) -> torch.Tensor:
    """T_CH (B,4,4) of the root pose."""
    return se3.from_quat_trans(state.q_CH, state.r_CH)


class MotionModel(nn.Module):
    def __init__(self, cfg: MotionModelConfig | None = None):
        super().__init__()
        self.cfg = cfg or MotionModelConfig()
        self.gru = nn.GRU(STEP_DIM, self.cfg.hidden, num_layers=self.cfg.layers, batch_first=True)
        # mean change: dβ (10), dθ rotation vectors (69), root translation (3) and rotation (3)
        self.mean_head = ResMLP(self.cfg.hidden, self.cfg.hidden, ERR_DIM, blocks=1, zero_last=True)
        self.var_head = ResMLP(self.cfg.hidden + ERR_DIM, self.cfg.hidden, ERR_DIM, blocks=1)

    def _features(self, g: BodyGaussian) -> torch.Tensor:
        m = g.mean
        B = m.betas.shape[0]
        return torch.cat(
            [
                m.betas,
                rotmat_to_rot6d(quat_to_rotmat(m.theta)).reshape(B, -1),
                m.r_CH,
                rotmat_to_rot6d(quat_to_rotmat(m.q_CH)),
                g.logvar.clamp_min(_MIN_INPUT_LOGVAR),
            ],
            -1,
        )

    def forward(self, history: list[BodyGaussian], T_WC_hist: torch.Tensor, T_WC_k: torch.Tensor) -> BodyGaussian:
        """history: up to M posteriors, oldest first, each in its camera frame C_j (batch B);
        T_WC_hist (B,len,4,4) their camera poses; T_WC_k (B,4,4). Returns ξ_M in C_k."""
        M = self.cfg.history
        history = history[-M:]
        T_hist = T_WC_hist[:, -M:]
        if not self.cfg.use_world:  # no-world: pretend the camera never moves
            T_hist = torch.eye(4, dtype=T_hist.dtype, device=T_hist.device).expand_as(T_hist)
            T_WC_k = torch.eye(4, dtype=T_hist.dtype, device=T_hist.device).expand_as(T_WC_k)
        # Eq. 8-9: the body frame of the last posterior, and every past state relative to it
        T_WH_last = T_hist[:, -1] @ root_transform(history[-1].mean)
        T_HW = se3.inverse(T_WH_last)
        # all past states moved and featurised in one batch (history-major rows), not one by one
        B, n = T_hist.shape[0], len(history)
        T_rel = (T_HW[:, None] @ T_hist[:, :n]).transpose(0, 1).reshape(n * B, 4, 4)
        moved = BodyGaussian.cat(history).transformed(T_rel)
        feats = self._features(moved).reshape(n, B, -1).transpose(0, 1)  # (B, n, F)
        if n < M:  # short histories: repeat the oldest
            feats = torch.cat([feats[:, :1].expand(B, M - n, feats.shape[-1]), feats], 1)
        last_g = moved.map(lambda a: a[(n - 1) * B :])
        prev = moved.mean.map(lambda a: a[max(n - 2, 0) * B :][:B])  # the one before the last (itself if alone)
        _, h = self.gru(feats)
        h = h[-1]

        # constant-velocity guess in H_{k−1}: T_{H_{k−1} H_k} ≈ T_{H_{k−2} H_{k−1}} = T_{H_{k−1} H_{k−2}}⁻¹
        q_prev_inv = quat_conj(prev.q_CH)
        r_guess = -(quat_to_rotmat(q_prev_inv) @ prev.r_CH[..., None])[..., 0]
        last = last_g.mean
        # the mean change has the error state's layout: β, θ, r, q
        d = split_err(self.mean_head(h))
        mean_H = BodyState(
            betas=last.betas + d["betas"],
            theta=quat_boxplus(last.theta, d["theta"]),
            r_CH=r_guess + d["r_CH"],
            q_CH=quat_boxplus(q_prev_inv, d["q_CH"]),
        ).normalized()
        if self.cfg.deterministic:
            logvar = torch.zeros_like(last_g.logvar)
        else:
            logvar = bounded_logvar(self.var_head(torch.cat([h, last_g.logvar.clamp_min(_MIN_INPUT_LOGVAR)], -1)))
        g_H = BodyGaussian(mean_H, logvar)
        # back into C_k: T_{C_k H_{k−1}} = T_{W C_k}⁻¹ T_{W H_{k−1}}
        g = g_H.transformed(se3.inverse(T_WC_k) @ T_WH_last)
        if self.cfg.deterministic:
            g = BodyGaussian(g.mean, torch.zeros_like(g.logvar))
        return g
