"""Building blocks shared by the models: residual MLPs and the network-side parametrisation of
the state (6D rotations, root depth relative to the person's angular size)."""

from __future__ import annotations

import math

import torch
from torch import nn

from ..body.state import N_BETAS, N_BODY_JOINTS, BodyState
from ..geometry.rotations import rotmat_to_quat

# the raw parameter vector a regressor iterates on (HMR-style): β, 23 joint rotations in 6D,
# the root rotation in 6D, root (x/z, y/z, log(z · s)) with s the person's angular size
RAW_SLICES = {
    "betas": slice(0, 10),
    "theta6d": slice(10, 10 + 23 * 6),
    "root6d": slice(148, 154),
    "root": slice(154, 157),
}
RAW_DIM = 157
LOGVAR_MIN, LOGVAR_MAX = -16.0, 3.0


class ResMLP(nn.Module):
    """Linear -> [LayerNorm, SiLU, Linear] residual blocks -> Linear."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, blocks: int = 2, zero_last: bool = False):
        super().__init__()
        self.inp = nn.Linear(d_in, d_hidden)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(d_hidden), nn.SiLU(), nn.Linear(d_hidden, d_hidden)) for _ in range(blocks)
        )
        self.out = nn.Sequential(nn.LayerNorm(d_hidden), nn.SiLU(), nn.Linear(d_hidden, d_out))
        if zero_last:
            nn.init.zeros_(self.out[-1].weight)
            nn.init.zeros_(self.out[-1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        for b in self.blocks:
            h = h + b(h)
        return self.out(h)


def rot6d_to_rotmat(x: torch.Tensor) -> torch.Tensor:
    """(…,6) -> rotation matrices (…,3,3): the first two columns, Gram-Schmidt orthonormalised."""
    a, b = x.reshape(*x.shape[:-1], 2, 3).unbind(-2)
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (a * b).sum(-1, keepdim=True) * a
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.stack([a, b, torch.linalg.cross(a, b)], -1)


def rotmat_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    return R[..., :, :2].transpose(-1, -2).reshape(*R.shape[:-2], 6)


def mean_raw(dtype=torch.float32) -> torch.Tensor:
    """The starting point of the iterative regression: mean shape, rest posture, a person
    upright and facing the camera (body up = camera −y, body front = camera −z), d = 1.7 m."""
    raw = torch.zeros(RAW_DIM, dtype=dtype)
    eye6 = rotmat_to_rot6d(torch.eye(3, dtype=dtype))
    raw[RAW_SLICES["theta6d"]] = eye6.repeat(N_BODY_JOINTS)
    facing = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=dtype))
    raw[RAW_SLICES["root6d"]] = rotmat_to_rot6d(facing)
    raw[RAW_SLICES["root"]] = torch.tensor([0.0, 0.0, math.log(1.7)], dtype=dtype)
    return raw


def raw_to_state(raw: torch.Tensor, log_scale: torch.Tensor) -> BodyState:
    """The state in the virtual camera V from raw parameters (B,157); log_scale (B,) is the log
    of the person's angular size s (radians), so that depth z = exp(raw_d) / s."""
    B = raw.shape[0]
    theta = rotmat_to_quat(rot6d_to_rotmat(raw[:, RAW_SLICES["theta6d"]].reshape(B, N_BODY_JOINTS, 6)))
    q = rotmat_to_quat(rot6d_to_rotmat(raw[:, RAW_SLICES["root6d"]]))
    root = raw[:, RAW_SLICES["root"]]
    z = torch.exp(root[:, 2] - log_scale)
    r = torch.stack([root[:, 0] * z, root[:, 1] * z, z], -1)
    return BodyState(raw[:, RAW_SLICES["betas"]], theta, r, q).normalized()


def state_to_raw(state: BodyState, log_scale: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`raw_to_state` (for teacher targets and tests)."""
    from ..geometry.rotations import quat_to_rotmat

    B = state.betas.shape[0]
    z = state.r_CH[:, 2]
    root = torch.stack([state.r_CH[:, 0] / z, state.r_CH[:, 1] / z, torch.log(z) + log_scale], -1)
    return torch.cat(
        [
            state.betas[:, :N_BETAS],
            rotmat_to_rot6d(quat_to_rotmat(state.theta)).reshape(B, -1),
            rotmat_to_rot6d(quat_to_rotmat(state.q_CH)),
            root,
        ],
        -1,
    )


def bounded_logvar(x: torch.Tensor) -> torch.Tensor:
    """Map an unbounded network output to a log-variance in [LOGVAR_MIN, LOGVAR_MAX] smoothly."""
    mid, half = (LOGVAR_MAX + LOGVAR_MIN) / 2, (LOGVAR_MAX - LOGVAR_MIN) / 2
    return mid + half * torch.tanh(x / half)
