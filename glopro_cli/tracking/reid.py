"""Re-identification: a confirmed track that ends is remembered for ``memory`` frames, and a new
track that gets confirmed in that time takes its id back when it is the same person by

- where the person can be by now: the last observed world root with its covariance, grown by a
  walking person's reach over the frames gone by (``speed_sigma`` per frame, per axis), scored
  by the negative log-likelihood (so a track gone for long, whose reach covers everything, does
  not beat a recent one on the Mahalanobis distance alone);
- shape β, accumulated over the track (one person's shape does not change);
- appearance: colour histograms (hue × saturation) of the torso and the legs, from the 2D
  landmarks of the observed frames (a running mean; frames where another person's box overlaps
  are skipped, they would mix two people's colours).

Each cue has a gate; the cost sums them normalised by their gates (a cue one side lacks costs
half its gate), and the pairs are chosen by a Hungarian assignment. Pure numpy on per-track summaries, so the tracker's state stays small.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

HUE_BINS, SAT_BINS = 12, 4
# BlazePose-33 landmarks bounding the two regions
SHOULDERS, HIPS, KNEES = (11, 12), (23, 24), (25, 26)
MIN_VISIBILITY = 0.5


@dataclass
class ReidConfig:
    memory: int = 300  # frames a lost track is remembered (10 s at 30 frames/s)
    speed_sigma: float = 0.025  # m per frame and axis (0.75 m/s): how far an unseen person may have gone, 1 σ
    reference_sigma: float = 0.25  # m: the spread at which the position's log-likelihood term is zero
    gate_position: float = 16.3  # χ²₃ 99.9 %: root Mahalanobis² after the growth
    gate_shape: float = 29.6  # χ²₁₀ 99.9 %: β Mahalanobis²
    gate_appearance: float = 0.6  # Bhattacharyya distance of the histograms (0 same, 1 disjoint)
    w_position: float = 1.0
    w_shape: float = 0.5
    w_appearance: float = 1.0
    appearance_rate: float = 0.2  # weight of a new frame in the running mean of the histograms
    max_overlap: float = 0.2  # IoU with another detection above which a frame's colours are not used


@dataclass
class Profile:
    """What identifies a track: world root r_W (3,) m (relative to the tracker's origin) and its
    covariance cov_W (3,3) at the last observed frame ``frame``; β (10,) with variances (10,);
    appearance (2·HUE_BINS·SAT_BINS,) normalised histograms or None (no image seen)."""

    frame: int
    r_W: np.ndarray
    cov_W: np.ndarray
    betas: np.ndarray
    betas_var: np.ndarray
    appearance: np.ndarray | None = None

    def state_dict(self) -> dict:
        d = {k: torch.as_tensor(getattr(self, k)) for k in ("r_W", "cov_W", "betas", "betas_var")}
        d["frame"] = self.frame
        if self.appearance is not None:
            d["appearance"] = torch.as_tensor(self.appearance)
        return d

    @staticmethod
    def from_state_dict(d: dict) -> Profile:
        app = d.get("appearance")
        return Profile(
            d["frame"],
            d["r_W"].numpy(),
            d["cov_W"].numpy(),
            d["betas"].numpy(),
            d["betas_var"].numpy(),
            None if app is None else app.numpy(),
        )


@dataclass
class LostTrack:
    """A confirmed track that ended at frame ``ended`` (its last row: ``last_row``)."""

    id: int
    profile: Profile
    ended: int
    last_row: int
    person: int | None = None

    def state_dict(self) -> dict:
        return {
            "id": self.id,
            "profile": self.profile.state_dict(),
            "ended": self.ended,
            "last_row": self.last_row,
            "person": self.person,
        }

    @staticmethod
    def from_state_dict(d: dict) -> LostTrack:
        return LostTrack(d["id"], Profile.from_state_dict(d["profile"]), d["ended"], d["last_row"], d.get("person"))


def _region_hist(hsv: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray | None:
    import cv2

    H, W = hsv.shape[:2]
    a, b = int(max(0, np.floor(x0))), int(min(W, np.ceil(x1)))
    c, d = int(max(0, np.floor(y0))), int(min(H, np.ceil(y1)))
    if b - a < 2 or d - c < 2:
        return None
    h = cv2.calcHist([np.ascontiguousarray(hsv[c:d, a:b])], [0, 1], None, [HUE_BINS, SAT_BINS], [0, 180, 0, 256]).ravel()
    s = h.sum()
    return h / s if s > 0 else None


def appearance(image: np.ndarray, keypoints: np.ndarray, bbox: np.ndarray) -> np.ndarray | None:
    """Torso and leg colour histograms (2·HUE_BINS·SAT_BINS,) of one person: image (H,W,3) RGB
    uint8, keypoints (33,3) BlazePose x, y, visibility, bbox (4,). The regions lie between the
    shoulders and the hips and between the hips and the knees, narrowed to their middle (the
    background shows at the sides); None where a region is not visible or off the image."""
    import cv2

    kp = np.asarray(keypoints, np.float64)
    idx = list(SHOULDERS + HIPS + KNEES)
    if (kp[idx, 2] < MIN_VISIBILITY).any():
        return None
    # the frame's HSV over the person's box only
    H, W = image.shape[:2]
    bx0, by0 = int(max(0, np.floor(bbox[0]))), int(max(0, np.floor(bbox[1])))
    bx1, by1 = int(min(W, np.ceil(bbox[2]))), int(min(H, np.ceil(bbox[3])))
    if bx1 - bx0 < 4 or by1 - by0 < 4:
        return None
    hsv = cv2.cvtColor(np.ascontiguousarray(image[by0:by1, bx0:bx1]), cv2.COLOR_RGB2HSV)
    out = []
    for top, bottom in ((SHOULDERS, HIPS), (HIPS, KNEES)):
        pts = kp[list(top + bottom), :2] - [bx0, by0]
        xs = np.sort(pts[:, 0])
        cx, half = 0.5 * (xs[0] + xs[-1]), max(0.25 * (xs[-1] - xs[0]), 2.0)
        y0, y1 = kp[list(top), 1].mean() - by0, kp[list(bottom), 1].mean() - by0
        pad = 0.1 * (y1 - y0)
        h = _region_hist(hsv, cx - half, y0 + pad, cx + half, y1 - pad)
        if h is None:
            return None
        out.append(h)
    return np.concatenate(out)


def blend(old: np.ndarray | None, new: np.ndarray | None, rate: float) -> np.ndarray | None:
    """The running mean of the histograms."""
    if new is None:
        return old
    if old is None:
        return new
    return (1 - rate) * old + rate * new


def bhattacharyya(p: np.ndarray, q: np.ndarray) -> float:
    """Distance sqrt(1 − Σ sqrt(p q)) of two histograms that each sum to 1 per region."""
    n = len(p) // 2
    bc = 0.5 * (np.sqrt(p[:n] * q[:n]).sum() + np.sqrt(p[n:] * q[n:]).sum())
    return float(np.sqrt(max(0.0, 1.0 - bc)))


def match_cost(lost: LostTrack, new: Profile, first_frame: int, cfg: ReidConfig) -> float:
    """The cost of ``new`` (a track first seen at ``first_frame``) being ``lost``'s person, or
    inf where a gate fails."""
    a = lost.profile
    if first_frame <= a.frame:
        return np.inf  # both seen at once: two people
    dt = new.frame - a.frame
    if new.frame - lost.ended > cfg.memory:
        return np.inf
    S = a.cov_W + new.cov_W + (cfg.speed_sigma * dt) ** 2 * np.eye(3)
    d = new.r_W - a.r_W
    d2_pos = float(d @ np.linalg.solve(S, d))
    d2_shape = float(((new.betas - a.betas) ** 2 / (new.betas_var + a.betas_var + 1e-6)).sum())
    if d2_pos > cfg.gate_position or d2_shape > cfg.gate_shape:
        return np.inf
    spread = np.linalg.slogdet(S)[1] - 3 * np.log(cfg.reference_sigma**2)  # -2 log-likelihood = d² + log det S + const
    cost = cfg.w_position * max(d2_pos + spread, 0.0) / cfg.gate_position + cfg.w_shape * d2_shape / cfg.gate_shape
    app = 0.5 * cfg.gate_appearance
    if a.appearance is not None and new.appearance is not None:
        app = bhattacharyya(a.appearance, new.appearance)
        if app > cfg.gate_appearance:
            return np.inf
    return cost + cfg.w_appearance * app / cfg.gate_appearance


def assign(lost: list[LostTrack], new: list[tuple[Profile, int]], cfg: ReidConfig) -> dict[int, int]:
    """Which lost track (index) each new one (index into ``new``: (profile, first frame)) is,
    one-to-one by the least total cost."""
    if not lost or not new:
        return {}
    C = np.array([[match_cost(lt, p, f, cfg) for lt in lost] for p, f in new])
    finite = np.isfinite(C)
    if not finite.any():
        return {}
    rows, cols = linear_sum_assignment(np.where(finite, C, 1e9))
    return {int(r): int(c) for r, c in zip(rows, cols) if finite[r, c]}
