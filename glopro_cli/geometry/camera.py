"""Pinhole cameras: intrinsics, projection and its Jacobian (paper Eq. 11-12, J_π)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; ``distortion`` is OpenCV's (k1, k2, p1, p2, k3)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = field(default=())

    def problems(self) -> list[str]:
        """What is wrong with these intrinsics (empty when they are valid)."""
        out = []
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(math.isfinite(v) for v in vals):
            out.append("fx, fy, cx, cy must be finite numbers")
            return out
        if self.fx <= 0 or self.fy <= 0:
            out.append(f"focal lengths must be positive (fx={self.fx}, fy={self.fy})")
        if self.width <= 0 or self.height <= 0:
            out.append(f"width and height must be positive (got {self.width}x{self.height})")
        elif not (0 <= self.cx <= self.width and 0 <= self.cy <= self.height):
            out.append(f"principal point ({self.cx}, {self.cy}) lies outside the {self.width}x{self.height} image")
        if self.distortion and len(self.distortion) not in (4, 5, 8):
            out.append(f"distortion needs 4, 5 or 8 coefficients, got {len(self.distortion)}")
        return out

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def K_torch(self, dtype=torch.float32, device=None) -> torch.Tensor:
        return torch.as_tensor(self.K, dtype=dtype, device=device)

    def project(self, p_C: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of camera-frame points (..., 3) (pinhole, no distortion; numpy)."""
        p_C = np.asarray(p_C)
        z = p_C[..., 2]
        return np.stack([self.fx * p_C[..., 0] / z + self.cx, self.fy * p_C[..., 1] / z + self.cy], -1)


def _focal_centre(K: torch.Tensor):
    """(f, c), each (..., 2), broadcastable against points (..., N, 2): K is (3,3) or (B,3,3)
    for points (B, N, 3)."""
    f = torch.stack([K[..., 0, 0], K[..., 1, 1]], -1)
    c = K[..., :2, 2]
    if K.dim() == 3:
        f, c = f[:, None], c[:, None]
    return f, c


def project(p_C: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pinhole projection of points (..., 3) in camera coordinates -> (..., 2) px; K (3,3), or
    (B,3,3) for points (B,N,3)."""
    f, c = _focal_centre(K)
    return p_C[..., :2] / p_C[..., 2:3] * f + c


def project_jacobian(p_C: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """J_π = ∂π/∂p (..., 2, 3) at points (..., 3); K as in :func:`project`."""
    x, y, z = p_C.unbind(-1)
    f, _ = _focal_centre(K)
    fx, fy = f[..., 0], f[..., 1]
    iz = 1.0 / z
    o = torch.zeros_like(z)
    row0 = torch.stack([fx * iz, o, -fx * x * iz * iz], -1)
    row1 = torch.stack([o, fy * iz, -fy * y * iz * iz], -1)
    return torch.stack([row0, row1], -2)


def project_gaussian(mean_C: torch.Tensor, cov_C: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 12: 2D Gaussians (mean (..., 2), cov (..., 2, 2)) of 3D Gaussians (..., 3), (..., 3, 3)."""
    J = project_jacobian(mean_C, K)
    return project(mean_C, K), J @ cov_C @ J.transpose(-1, -2)


def pixel_rays(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Unit viewing rays (..., 3) in camera coordinates for pixels (..., 2); K (3,3) or (..., 3, 3)."""
    x = (uv[..., 0] - K[..., 0, 2]) / K[..., 0, 0]
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    d = torch.stack([x, y, torch.ones_like(x)], -1)
    return d / d.norm(dim=-1, keepdim=True)
