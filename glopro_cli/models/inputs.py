"""From detections in the real image to the image models' input in each person's virtual camera
V. The geometry (R_VC, the per-person focal, keypoints and covariances through the pixel map,
lens distortion) is ``detect.crops``'s; this module only normalises it: crop pixels divided by
the crop size are the landmark rays divided by V's field of view s = size / focal_V."""

from __future__ import annotations

import numpy as np
import torch

from ..detect.crops import CROP_SIZE, CropGeometry, crop_geometry
from ..geometry.camera import Intrinsics
from .image import ImageInput


def image_input_from_geometry(
    geom: CropGeometry, confidence: np.ndarray, image: torch.Tensor | None = None, world: np.ndarray | None = None
) -> ImageInput:
    """ImageInput (B) from crop geometry (B boxes) and landmark confidences (B,33); ``world``
    (B,33,3) the landmark model's 3D landmarks in the image's axes (NaN rows where none), turned
    into each person's virtual camera V by R_VC."""
    size = float(geom.size)
    c = size / 2.0
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    world_V = None
    if world is not None:
        world_V = f32(np.einsum("bij,bkj->bki", geom.R_VC, np.asarray(world, np.float64)))
    return ImageInput(
        keypoints=f32((geom.keypoints[..., :2] - c) / size),
        kp_cov=f32(geom.kp_cov / size**2),
        confidence=f32(confidence),
        log_scale=f32(np.log(size / geom.focal)),
        R_VC=f32(geom.R_VC),
        image=image,
        world=world_V,
    )


def lift_input(
    kp: np.ndarray,
    kp_cov: np.ndarray,
    confidence: np.ndarray,
    bbox: np.ndarray,
    K: Intrinsics,
    world: np.ndarray | None = None,
) -> ImageInput:
    """ImageInput for B detections: kp (B,33,2) px, kp_cov (B,33,2,2) px², confidence (B,33),
    bbox (B,4) px, in the image of K; world (B,33,3) m the landmark model's 3D landmarks (image
    axes, NaN rows where a detection has none), or None."""
    kp = np.asarray(kp, np.float64)
    kp3 = np.concatenate([kp, np.ones((*kp.shape[:2], 1))], -1)
    geom = crop_geometry(K, np.asarray(bbox, np.float64), kp3, np.asarray(kp_cov, np.float64), CROP_SIZE)
    return image_input_from_geometry(geom, confidence, world=world)


def intrinsics_from_matrix(K: np.ndarray, width: int | None = None, height: int | None = None) -> Intrinsics:
    """Intrinsics from a 3×3 matrix; without an image size, one that centres the principal point."""
    K = np.asarray(K, np.float64)
    w = width or int(np.ceil(2 * K[0, 2]))
    h = height or int(np.ceil(2 * K[1, 2]))
    return Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), w, h)
