"""From a detection in the real image to the image models' input in the person's virtual camera
V (DESIGN §2, "Crop to a virtual camera"): V looks at the box centre (R_VC) and its field of view
is the box enlarged by ``CROP_MARGIN``, so every person appears at one standard scale."""

from __future__ import annotations

import torch

from ..geometry.virtual_camera import virtual_camera_rotation
from .image import ImageInput

CROP_MARGIN = 1.2


def angular_size(bbox: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """The field of view s (B,) in radians (small-angle) of boxes (B,4) x0,y0,x1,y1 enlarged by
    CROP_MARGIN, K (B,3,3)."""
    wh = (bbox[:, 2:] - bbox[:, :2]).clamp_min(1.0)
    f = (K[:, 0, 0] * K[:, 1, 1]).sqrt()
    return CROP_MARGIN * wh.max(-1).values / f


def keypoints_to_virtual(
    uv: torch.Tensor, cov: torch.Tensor, K: torch.Tensor, R_VC: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels (B,N,2) and covariances (B,N,2,2) -> rays (x/z, y/z) in V and their covariances
    (through the Jacobian of the pixel -> virtual-ray map at each point)."""
    B, N, _ = uv.shape
    A = R_VC @ torch.linalg.inv(K)  # p_V = A [u, v, 1]
    uh = torch.cat([uv, torch.ones(B, N, 1, dtype=uv.dtype, device=uv.device)], -1)
    p = uh @ A.transpose(1, 2)  # (B,N,3)
    x, y, z = p.unbind(-1)
    h = torch.stack([x / z, y / z], -1)
    iz = 1 / z
    dh_dp = torch.stack(
        [torch.stack([iz, torch.zeros_like(iz), -x * iz * iz], -1),
         torch.stack([torch.zeros_like(iz), iz, -y * iz * iz], -1)], -2
    )  # (B,N,2,3)  # fmt: skip
    J = dh_dp @ A[:, None, :, :2]  # (B,N,2,2)
    return h, J @ cov @ J.transpose(-1, -2)


def lift_input(
    kp: torch.Tensor,
    kp_cov: torch.Tensor,
    confidence: torch.Tensor,
    bbox: torch.Tensor,
    K: torch.Tensor,
    image: torch.Tensor | None = None,
) -> ImageInput:
    """ImageInput for B detections: kp (B,33,2) px, kp_cov (B,33,2,2) px², confidence (B,33),
    bbox (B,4) px, K (B,3,3) or (3,3); image optional (B,3,H,W) virtual-camera crops."""
    B = kp.shape[0]
    if K.dim() == 2:
        K = K.expand(B, 3, 3)
    centre = 0.5 * (bbox[:, :2] + bbox[:, 2:])
    R_VC = virtual_camera_rotation(centre, K)
    s = angular_size(bbox, K)
    h, cov = keypoints_to_virtual(kp, kp_cov, K, R_VC)
    s2 = s[:, None, None]
    return ImageInput(
        keypoints=h / s2,
        kp_cov=cov / (s2[..., None] ** 2),
        confidence=confidence,
        log_scale=torch.log(s),
        R_VC=R_VC,
        image=image,
    )
