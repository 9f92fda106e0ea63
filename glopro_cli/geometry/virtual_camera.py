"""Virtual camera for person crops (DESIGN §2): a camera V with the real camera's centre, rotated
to look at the box centre, with a fixed focal length. Models see crops from V, so they do not
depend on the real focal length nor on where the person is in the image; ``R_VC`` maps their
predictions back to the real camera."""

from __future__ import annotations

import torch

from .camera import pixel_rays
from .rotations import skew


def rotation_to_ray(d: torch.Tensor) -> torch.Tensor:
    """The smallest rotation R (..., 3, 3) with R @ e_z = d for unit rays d (..., 3) (Rodrigues).

    Keeping the rotation minimal keeps the virtual camera's y axis as close to the real one's as
    possible, so "up" in the crop stays "up" in the image.
    """
    ez = torch.zeros_like(d)
    ez[..., 2] = 1.0
    v = torch.linalg.cross(ez, d)
    c = d[..., 2]
    Vx = skew(v)
    eye = torch.eye(3, dtype=d.dtype, device=d.device).expand(Vx.shape)
    # R = I + [v]x + [v]x^2 / (1 + c); d never points backwards (z > 0 for pixels)
    return eye + Vx + (Vx @ Vx) / (1.0 + c)[..., None, None]


def virtual_camera_rotation(center_px: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """``R_VC`` (..., 3, 3) for boxes centred at pixels (..., 2) of a camera with intrinsics K.

    Points map as ``p_V = R_VC p_C``; the virtual optical axis passes through the box centre.
    """
    R_CV = rotation_to_ray(pixel_rays(center_px, K))
    return R_CV.transpose(-1, -2)


def virtual_intrinsics(focal: float, size: int, dtype=torch.float32) -> torch.Tensor:
    """K_V (3, 3) of the square virtual crop camera: fixed focal, principal point at the centre."""
    return torch.tensor([[focal, 0.0, size / 2.0], [0.0, focal, size / 2.0], [0.0, 0.0, 1.0]], dtype=dtype)


def crop_homography(R_VC: torch.Tensor, K: torch.Tensor, K_V: torch.Tensor) -> torch.Tensor:
    """Pixel homography real image -> virtual crop: ``H = K_V R_VC K⁻¹`` (..., 3, 3)."""
    return K_V @ R_VC @ torch.linalg.inv(K)
