"""What every box source returns: one person in one frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Detection:
    """One person in one frame, in image pixels (OpenCV convention, pixel centres at integers).

    bbox (4,) x0, y0, x1, y1 (around the 33 landmarks when there are landmarks, else the
    detector's or the source's box); score: detector score in [0, 1] (a tracked person keeps the
    score of the detection that started its track); keypoints (33, 3) x, y, visibility in
    [0, 1] in BlazePose order (``keypoints.BLAZEPOSE33``); presence (33,) in [0, 1];
    kp_cov (33, 2, 2) pixel² covariance of each keypoint (the "detector density" of the KL loss).
    landmark_score: the landmark model's pose flag (1.0 where no landmark model ran);
    support: the fraction of the 33 landmarks whose heatmap is confident (``landmarks.
    LandmarkResult.support``: near 0 on things that merely look like a person; 1.0 where no
    landmark model ran);
    person: the ground-truth person index where the source knows it (3DPW), else None;
    world (33, 3): the landmark model's metric 3D landmarks (m, relative to the hip centre, in
    the image's axes: x right, y down, z away from the camera), None where the source has none.
    """

    bbox: np.ndarray
    score: float
    keypoints: np.ndarray
    presence: np.ndarray
    kp_cov: np.ndarray
    landmark_score: float = 1.0
    support: float = 1.0
    person: int | None = None
    alignment: np.ndarray | None = field(default=None, repr=False)  # (2, 2) points of the next ROI
    crop: np.ndarray | None = field(default=None, repr=False)  # (S, S, 3) uint8 virtual-camera crop, if the source has it
    world: np.ndarray | None = field(default=None, repr=False)
