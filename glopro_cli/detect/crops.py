"""Person crops re-projected to a virtual camera (DESIGN §2, paper Sec. V-A).

The virtual camera V shares the real camera's centre, looks at the box centre (``R_VC`` from
``geometry.virtual_camera``) and has a square image of ``size`` pixels. Its focal length is
chosen per person so that the box, grown by ``BOX_SCALE``, fills the crop:

    focal_V = size / (2 tan(θ / 2))  ≈  size / θ,     θ = angular size of the grown box,

so people of any distance and in any part of the image reach the models at one standard scale;
the focal used is recorded, since the image model's depth estimate has to be read with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..errors import GloProError
from ..geometry.camera import Intrinsics, pixel_rays
from ..geometry.virtual_camera import crop_homography, virtual_camera_rotation, virtual_intrinsics
from .detection import Detection

CROP_SIZE = 224
BOX_SCALE = 1.2


@dataclass
class CropGeometry:
    """Virtual cameras of B boxes and their keypoints in virtual-camera pixels.

    R_VC (B, 3, 3); K_V (B, 3, 3); H (B, 3, 3) real pixels -> crop pixels; focal (B,) pixels;
    keypoints (B, 33, 3) x, y crop pixels, visibility; kp_cov (B, 33, 2, 2) crop pixel²; size.
    """

    R_VC: np.ndarray
    K_V: np.ndarray
    H: np.ndarray
    focal: np.ndarray
    keypoints: np.ndarray
    kp_cov: np.ndarray
    size: int


@dataclass
class Crop:
    """One person's crop: image (size, size, 3) uint8 RGB plus the geometry of
    :class:`CropGeometry` for that one box (R_VC (3, 3), K_V (3, 3), H (3, 3), focal,
    keypoints (33, 3), kp_cov (33, 2, 2))."""

    image: np.ndarray
    R_VC: np.ndarray
    K_V: np.ndarray
    H: np.ndarray
    focal: float
    keypoints: np.ndarray
    kp_cov: np.ndarray
    size: int


def undistort_pixels(K: Intrinsics, uv: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of the real (distorted) image -> pixels of the ideal pinhole image."""
    if not K.distortion or not any(K.distortion):
        return uv
    pts = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), K.K, np.asarray(K.distortion, np.float64), P=K.K)
    return pts.reshape(-1, 2)


def _undistort_jacobian(K: Intrinsics, uv: np.ndarray, eps: float = 0.25) -> np.ndarray:
    """∂ undistort / ∂ uv (N, 2, 2) by central differences (identity without distortion)."""
    n = uv.shape[0]
    if not K.distortion or not any(K.distortion):
        return np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
    J = np.empty((n, 2, 2))
    for c in range(2):
        d = np.zeros(2)
        d[c] = eps
        J[:, :, c] = (undistort_pixels(K, uv + d) - undistort_pixels(K, uv - d)) / (2 * eps)
    return J


def _apply_h(H: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) through the homography H (3, 3) -> points (N, 2) and Jacobians (N, 2, 2).

    With a = H[:2] p̃ and w = H[2] p̃, p' = a / w and ∂p'/∂p = (H[:2, :2] − p' H[2, :2]ᵀ) / w.
    """
    ph = np.concatenate([uv, np.ones((uv.shape[0], 1))], 1) @ H.T
    w = ph[:, 2:3]
    out = ph[:, :2] / w
    J = (H[None, :2, :2] - out[:, :, None] * H[None, 2:3, :2]) / w[:, :, None]
    return out, J


def box_focals(K: Intrinsics, bboxes: np.ndarray, size: int = CROP_SIZE, scale: float = BOX_SCALE) -> np.ndarray:
    """focal_V (pixels) (B,) at which each box (B, 4) grown by ``scale`` about its centre fills
    ``size``: the larger of the angles between the rays through opposite edge midpoints."""
    c = 0.5 * (bboxes[:, :2] + bboxes[:, 2:])
    half = 0.5 * scale * (bboxes[:, 2:] - bboxes[:, :2])
    zero = np.zeros_like(half[:, 0])
    steps = np.stack(
        [
            np.stack([-half[:, 0], zero], -1),
            np.stack([half[:, 0], zero], -1),
            np.stack([zero, -half[:, 1]], -1),
            np.stack([zero, half[:, 1]], -1),
        ],
        1,
    )  # (B, 4, 2): left, right, top, bottom edge midpoints
    edges = (c[:, None] + steps).reshape(-1, 2)
    rays = pixel_rays(torch.as_tensor(undistort_pixels(K, edges)), K.K_torch(torch.float64)).numpy().reshape(-1, 4, 3)
    across = np.arccos(np.clip((rays[:, 0] * rays[:, 1]).sum(-1), -1, 1))
    down = np.arccos(np.clip((rays[:, 2] * rays[:, 3]).sum(-1), -1, 1))
    theta = np.maximum(np.maximum(across, down), 1e-6)
    return size / (2.0 * np.tan(theta / 2.0))


def crop_geometry(
    K: Intrinsics, bboxes: np.ndarray, keypoints: np.ndarray, kp_cov: np.ndarray, size: int = CROP_SIZE, scale: float = BOX_SCALE
) -> CropGeometry:
    """Batched, keypoints only (no image warp; for the lifting model).

    bboxes (B, 4), keypoints (B, J, 3) x, y, visibility, kp_cov (B, J, 2, 2) in real pixels ->
    :class:`CropGeometry`. Covariances go through the Jacobian of the pixel map at each keypoint.
    """
    if K.problems():
        raise GloProError("invalid intrinsics: " + "; ".join(K.problems()))
    bboxes = np.asarray(bboxes, np.float64).reshape(-1, 4)
    keypoints = np.asarray(keypoints, np.float64)
    kp_cov = np.asarray(kp_cov, np.float64)
    B, J = keypoints.shape[:2]
    Kt = K.K_torch(torch.float64)
    centres = undistort_pixels(K, 0.5 * (bboxes[:, :2] + bboxes[:, 2:]))
    R_VC = virtual_camera_rotation(torch.as_tensor(centres), Kt)
    focal = box_focals(K, bboxes, size, scale)
    K_V = torch.stack([virtual_intrinsics(f, size, dtype=torch.float64) for f in focal])
    H = crop_homography(R_VC, Kt, K_V).numpy()
    kps_V = np.empty((B, J, 3))
    cov_V = np.empty((B, J, 2, 2))
    for b in range(B):
        und = undistort_pixels(K, keypoints[b, :, :2])
        uv, Jh = _apply_h(H[b], und)
        Jt = Jh @ _undistort_jacobian(K, keypoints[b, :, :2])
        kps_V[b, :, :2] = uv
        kps_V[b, :, 2] = keypoints[b, :, 2]
        cov_V[b] = Jt @ kp_cov[b] @ Jt.transpose(0, 2, 1)
    return CropGeometry(R_VC.numpy(), K_V.numpy(), H, focal, kps_V, 0.5 * (cov_V + cov_V.transpose(0, 1, 3, 2)), size)


def _warp(image: np.ndarray, K: Intrinsics, H: np.ndarray, size: int) -> np.ndarray:
    if not K.distortion or not any(K.distortion):
        return cv2.warpPerspective(image, H, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    # with distortion: crop pixel -> ideal pinhole pixel (H⁻¹) -> distorted real pixel, then remap
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(H).T
    rays = np.concatenate([(pts[:, :2] / pts[:, 2:3] - [K.cx, K.cy]) / [K.fx, K.fy], np.ones((u.size, 1))], 1)
    src, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K.K, np.asarray(K.distortion, np.float64))
    maps = src.reshape(size, size, 2).astype(np.float32)
    return cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def make_crop(image_rgb: np.ndarray, K: Intrinsics, det: Detection, size: int = CROP_SIZE, scale: float = BOX_SCALE) -> Crop:
    """The virtual-camera crop of one detection from an RGB frame (H, W, 3) uint8."""
    img = np.asarray(image_rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise GloProError(f"expected an HxWx3 RGB frame, got shape {img.shape}")
    if (img.shape[1], img.shape[0]) != (K.width, K.height):
        raise GloProError(f"frame is {img.shape[1]}x{img.shape[0]} but the intrinsics are for {K.width}x{K.height}")
    g = crop_geometry(K, det.bbox[None], det.keypoints[None], det.kp_cov[None], size, scale)
    return Crop(_warp(img, K, g.H[0], size), g.R_VC[0], g.K_V[0], g.H[0], float(g.focal[0]), g.keypoints[0], g.kp_cov[0], size)
