"""The BlazePose landmark stage: the rotated ROI around a person, its crop, and the decoding of
the landmark model's outputs into image pixels with a 2D Gaussian per landmark from the heatmap.

Coordinates: image pixels in the OpenCV convention (pixel centres at integers); the models'
outputs are continuous crop coordinates (pixel ``i`` spans [i, i + 1)).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .anchors import sigmoid

LANDMARK_INPUT = 256
N_BODY = 33  # the first 33 of the model's 39 landmarks are the body; 33 and 34 place the next ROI
ROI_SCALE = 1.25
HEATMAP_KERNEL = 7
HEATMAP_MIN_CONFIDENCE = 0.5
# covariance floor in heatmap cells²: a landmark is never known better than half a cell
COV_FLOOR_CELLS2 = 0.5**2
# where the heatmap is not confident the landmark's Gaussian is widened by the window half-width
UNSURE_VAR_CELLS2 = (HEATMAP_KERNEL // 2) ** 2


@dataclass(frozen=True)
class Roi:
    """A rotated square around a person: centre (cx, cy) and side ``size`` in image pixels,
    ``angle`` radians; the crop's "up" points along (sin angle, -cos angle) in the image."""

    cx: float
    cy: float
    size: float
    angle: float

    @classmethod
    def from_alignment(cls, centre: np.ndarray, scale_point: np.ndarray, scale: float = ROI_SCALE) -> Roi:
        """The ROI BlazePose derives from two alignment points (detector keypoints 0 and 1, or
        landmarks 33 and 34): centred on the hip centre, side 2·|p1 − p0|·1.25, rotated so that
        p0 → p1 points up in the crop."""
        d = np.asarray(scale_point, np.float64) - np.asarray(centre, np.float64)
        size = 2.0 * float(np.hypot(*d)) * scale
        return cls(float(centre[0]), float(centre[1]), size, float(np.arctan2(d[0], -d[1])))

    def linear(self) -> np.ndarray:
        """(2, 2) map of continuous crop offsets (256 px input) to image offsets."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        return (self.size / LANDMARK_INPUT) * np.array([[c, -s], [s, c]])

    def crop_to_image(self, uv: np.ndarray) -> np.ndarray:
        """Continuous crop coordinates (..., 2) -> image pixels (..., 2)."""
        return (np.asarray(uv) - LANDMARK_INPUT / 2.0) @ self.linear().T + np.array([self.cx, self.cy])

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The 256×256 RGB crop. Outside the image the border is replicated: a black border
        cost 30–60 px of landmark error where a person touches the frame edge."""
        A = self.linear()
        half = LANDMARK_INPUT / 2.0 - 0.5  # crop pixel index i sits at continuous i + 0.5
        M = np.concatenate([A, (np.array([self.cx, self.cy]) - A @ [half, half])[:, None]], 1)
        return cv2.warpAffine(
            image,
            M,
            (LANDMARK_INPUT, LANDMARK_INPUT),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )

    def box(self) -> np.ndarray:
        """Axis-aligned box (4,) around the rotated square."""
        corners = self.crop_to_image(np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) * LANDMARK_INPUT)
        return np.concatenate([corners.min(0), corners.max(0)])


def heatmap_gaussians(heatmap: np.ndarray, uv_crop: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 2D Gaussian per landmark from the heatmap around its regressed position.

    heatmap (h, w, L) logits; uv_crop (L, 2) continuous 256-px crop coordinates ->
    mean (L, 2) and cov (L, 2, 2) in heatmap cells (continuous, cell j spans [j, j + 1)),
    confident (L,) bool.

    Over a 7×7 window at the regressed position, each cell weighs by the sigmoid of its logit.
    Where some cell's sigmoid exceeds 0.5 the mean moves to the weighted mean (BlazePose's
    heatmap refinement) and the covariance is the weighted second moment plus a floor of half a
    cell (so it stays positive definite); elsewhere the regressed position stays and the
    covariance is widened by the window half-width, since the heatmap does not vouch for it.
    """
    h, w, L = heatmap.shape
    cell = np.array([LANDMARK_INPUT / w, LANDMARK_INPUT / h])
    pos = uv_crop[:L] / cell
    r = HEATMAP_KERNEL // 2
    offs = np.arange(-r, r + 1)
    # every landmark's K×K window at once (rows × cols); cells outside the heatmap weigh 0
    cr = np.floor(pos).astype(np.int64)  # (L, 2) the cell under each regressed position: col, row
    cols, rows = cr[:, 0:1] + offs, cr[:, 1:2] + offs  # (L, K)
    col_ok, row_ok = (cols >= 0) & (cols < w), (rows >= 0) & (rows < h)
    inside = col_ok.any(1) & row_ok.any(1)  # else regressed outside the crop: nothing to refine with
    logits = heatmap[np.clip(rows, 0, h - 1)[:, :, None], np.clip(cols, 0, w - 1)[:, None, :], np.arange(L)[:, None, None]]
    p = sigmoid(logits) * (row_ok[:, :, None] & col_ok[:, None, :])
    gx = np.broadcast_to((cols + 0.5)[:, None, :], p.shape)
    gy = np.broadcast_to((rows + 0.5)[:, :, None], p.shape)
    total = p.sum((1, 2))
    weighed = total > 1e-9
    safe = np.where(weighed, total, 1.0)
    m = np.stack([(p * gx).sum((1, 2)), (p * gy).sum((1, 2))], -1) / safe[:, None]
    m = np.where(weighed[:, None], m, pos)
    d = np.stack([gx - m[:, None, None, 0], gy - m[:, None, None, 1]], -1).reshape(L, -1, 2)  # (L, K², 2)
    moment = np.einsum("lk,lki,lkj->lij", p.reshape(L, -1), d, d) / safe[:, None, None]
    moment[~weighed] = 0.0
    confident = inside & (p.max((1, 2)) > HEATMAP_MIN_CONFIDENCE)
    mean = np.where(confident[:, None], m, pos)
    floor = np.where(confident, COV_FLOOR_CELLS2, UNSURE_VAR_CELLS2 + COV_FLOOR_CELLS2)
    cov = moment + floor[:, None, None] * np.eye(2)
    return mean, 0.5 * (cov + cov.transpose(0, 2, 1)), confident


@dataclass
class LandmarkResult:
    """Landmark model output for one ROI, in image pixels.

    keypoints (33, 3) x, y, visibility; presence (33,); kp_cov (33, 2, 2) px²;
    alignment (2, 2) landmarks 33 and 34 (hip centre and scale point, for the next ROI);
    score: the model's pose-presence flag in [0, 1]; support: the fraction of the 33 body
    landmarks whose heatmap is confident (near 0 on things that merely look like a person);
    world (33, 3): the model's metric 3D landmarks (m, relative to the hip centre, x right, y
    down, z away from the camera in the image's axes; None where the model has no such output).
    """

    keypoints: np.ndarray
    presence: np.ndarray
    kp_cov: np.ndarray
    alignment: np.ndarray
    score: float
    support: float
    world: np.ndarray | None = None


def world_landmarks(roi: Roi, raw_world: np.ndarray) -> np.ndarray:
    """raw_world (117,) = 39 × (x, y, z) metres in the crop's axes -> the 33 body landmarks
    (33, 3) in the image's axes: the crop is rotated by the ROI's angle, so x, y turn back by
    it (the rotation part of :meth:`Roi.linear`); z, along the view, stays."""
    w = np.asarray(raw_world, np.float64).reshape(-1, 3)[:N_BODY].copy()
    c, s = np.cos(roi.angle), np.sin(roi.angle)
    w[:, :2] = w[:, :2] @ np.array([[c, -s], [s, c]]).T
    return w


def decode_landmarks(
    roi: Roi, raw: np.ndarray, heatmap: np.ndarray, flag: float, raw_world: np.ndarray | None = None
) -> LandmarkResult:
    """raw (195,) = 39 × (x, y, z, visibility, presence) in crop pixels / logits; heatmap
    (64, 64, 39) logits; flag the pose-presence probability; raw_world (117,) the metric world
    landmarks, if the model gives them -> :class:`LandmarkResult`."""
    lm = np.asarray(raw, np.float64).reshape(-1, 5)
    mean_cells, cov_cells, confident = heatmap_gaussians(np.asarray(heatmap[..., :N_BODY], np.float64), lm[:N_BODY, :2])
    cell = LANDMARK_INPUT / heatmap.shape[1]
    uv = lm[:, :2].copy()
    uv[:N_BODY] = mean_cells * cell
    xy = roi.crop_to_image(uv)
    # cell covariance -> image: through the crop's linear map scaled by the cell size
    J = roi.linear() * cell
    cov_img = J @ cov_cells @ J.T
    kps = np.concatenate([xy[:N_BODY], sigmoid(lm[:N_BODY, 3:4])], 1)
    world = None if raw_world is None else world_landmarks(roi, raw_world)
    return LandmarkResult(
        kps, sigmoid(lm[:N_BODY, 4]), cov_img, xy[N_BODY : N_BODY + 2], float(flag), float(confident.mean()), world
    )
