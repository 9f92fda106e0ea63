"""Stance feet triangulated from camera motion: a foot that stands still is a static world
point, and a camera that moves sees it from different places (the paper's triangulation claim,
made concrete; DESIGN.md §8).

One view cannot tell a short near person from a tall far one, and the image model sees
everyone as about equally tall: each person's depth along the viewing ray errs with their
stature, frame after frame (the world root filter carries that as the depth bias s). A stance
foot can tell: its heel or toe landmark stays on one world point for a third of a second or
more, and from a camera that moved sideways the rays through its 2D positions cross there. That
point is metric (the camera trajectory is), whatever the person's size; the tracker gives it to
the person's world root filter as a measurement (``root_filter.foot_measurement``: the body's
foot point stands there), which fixes the depth and, through s, the bias.

:class:`FootTriangulator` (one per track) keeps, for each foot landmark (BlazePose's heels and
foot indices), the run of consecutive frames in which its rays agree on one point:

- each observed frame adds the ray through the landmark (confidence at least ``min_conf``,
  and within ``low_band`` of the bottom of the person's landmarks in the image: a foot on the
  ground is the person's lowest point), and where the tracked body has that foot point;
- the run's point is the least-squares intersection of its rays, each weighted by its lateral
  σ at the point's range (``pixel_sigma`` / f radians times the range), with the covariance
  that follows;
- a frame whose ray misses the point by more than ``gate_px`` pixels ends the run (the foot
  lifted off); so does a frame without the landmark or without the person, and a run of
  ``max_frames`` is emitted and restarted (a person who stands gives a point every two seconds);
- an ended run is a stance point if it has ``min_frames`` frames, its first and last rays
  differ by ``min_parallax_deg`` (rays from nearly one place all meet at the camera; a camera
  that stood still gives nothing), its point lies in front of every camera and is known to
  ``max_sigma``, the tracked body held that foot point still (``body_still``) and within
  ``body_gate`` of the point (a foot that moved along with the camera can fit one still point
  well away from the foot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FOOT_LANDMARKS = (29, 30, 31, 32)  # BlazePose: left/right heel, left/right foot index
BODY_POINTS = (31, 34, 29, 32)  # their counterparts among the 45 body joints (heels, big toes)


@dataclass
class StanceConfig:
    enabled: bool = True
    min_conf: float = 0.5  # the landmark's confidence (score × presence) to count as seen
    pixel_sigma: float = 4.0  # px: a still landmark's frame-to-frame jitter (validation: median 3-5 px)
    # px: a ray farther than this from the run's point ends the run. Validation (the 9 moving-
    # camera sequences of val_000-015, G-MPJPE, with min_parallax_deg 6): 10 -> 378.8, 8 -> 365.6,
    # 6 -> 371.8
    gate_px: float = 8.0
    min_frames: int = 6  # (validation as below: 4 -> 365.6, the same: the parallax asks for more)
    # a still foot's run is emitted and restarted at this length. Validation as above: 60 ->
    # 365.6, 30 -> 370.3, 20 -> 361.7, 15 -> 369.7 (within the sweep's noise), 10 -> 380.7 (no
    # run reaches the parallax)
    max_frames: int = 60
    max_sigma: float = 0.5  # m: the largest 1-σ (any direction) of an emitted point
    min_range: float = 0.3  # m: an emitted point lies at least this far in front of every camera
    # the least angle between the run's first and last rays (in W): rays from (nearly) one place
    # all meet at the camera, and at small angles a least-squares point is drawn towards it
    # (validation as above: 6 -> 365.6, 8 -> 370.3 against 380.7 without stance points; on
    # val_000-007, gate 12 and 4 deg -> 388.4, gate 8 and 6 deg -> 374.5, without 381.9)
    min_parallax_deg: float = 6.0
    # a landmark counts only near the bottom of the person's confident landmarks (within this
    # share of their height): a foot in the air, a landmark on the wrong limb, are not the ground
    low_band: float = 0.12
    # the point must lie near where the tracked body puts that foot point over the run (the
    # body's depth errs by a few per cent of the distance): a foot that moved along with the
    # camera can fit one still point well away from the foot
    body_gate: float = 0.12  # relative to the distance (validation as above: 0.08 -> 372.2)
    body_gate_min: float = 0.15  # m
    # m: the RMS spread of the tracked body's foot point over the run: a foot the body has
    # swinging is not standing, whatever its rays fit (validation as above: 0.2 -> 368.4; the
    # spread across the ray only, 0.08 -> 369.0)
    body_still: float = 0.08


@dataclass
class _Run:
    origins: list = field(default_factory=list)
    rays: list = field(default_factory=list)
    body: list = field(default_factory=list)  # where the tracked body had the point, per frame


def intersect(origins: np.ndarray, rays: np.ndarray, angle_sigma: float, ranges: np.ndarray | None = None):
    """The weighted least-squares point of rays (n,3) from ``origins`` (n,3), unit ``rays``:
    minimises Σ |(I − d dᵀ)(X − o)|² / (angle_sigma · range)²; returns X (3,) and its
    covariance (3,3) (the inverse of the information). ``ranges`` (n,) defaults to 1 m."""
    r = np.ones(len(rays)) if ranges is None else np.maximum(ranges, 0.3)
    w = 1.0 / (angle_sigma * r) ** 2
    P = np.eye(3)[None] - rays[:, :, None] * rays[:, None, :]  # (n,3,3) projectors across each ray
    A = (w[:, None, None] * P).sum(0)
    b = (w[:, None, None] * P @ origins[..., None])[..., 0].sum(0)
    # a faint prior 5 m ahead along the mean ray: parallel rays (a camera that stood still) put
    # the point there, not at the world origin, and leave it a huge variance along them
    lam = 1e-6 * w.sum()
    ahead = origins.mean(0) + 5.0 * rays.mean(0) / max(np.linalg.norm(rays.mean(0)), 1e-9)
    A_reg = A + lam * np.eye(3)
    X = np.linalg.solve(A_reg, b + lam * ahead)
    return X, np.linalg.inv(A_reg)


def _solve(run: _Run, angle_sigma: float):
    Os, Ds = np.array(run.origins), np.array(run.rays)
    X, cov = intersect(Os, Ds, angle_sigma)
    ranges = ((X - Os) * Ds).sum(-1)
    X, cov = intersect(Os, Ds, angle_sigma, ranges)  # reweighted at the point's range
    return X, cov, Os, Ds


def _misses_px(X: np.ndarray, Os: np.ndarray, Ds: np.ndarray, focal: float) -> np.ndarray:
    """The angle (in pixels at ``focal``) between each ray and the direction to X."""
    v = X - Os
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    return focal * np.arccos(np.clip((v * Ds).sum(-1), -1.0, 1.0))


class FootTriangulator:
    def __init__(self, cfg: StanceConfig | None = None):
        self.cfg = cfg or StanceConfig()
        self.runs: dict[int, _Run] = {i: _Run() for i in FOOT_LANDMARKS}
        self.focal = 1000.0  # px, of the last observed frame (the residual gate's scale)

    def observe(
        self, keypoints: np.ndarray, T_WC: np.ndarray, K: np.ndarray, body_W: np.ndarray
    ) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """One observed frame: ``keypoints`` (33,3) px and confidence, the camera pose T_WC
        (4,4), the intrinsic matrix K (3,3), and ``body_W`` (4,3) where the tracked body has
        the four foot points (:data:`BODY_POINTS`) in W. Returns the stance points of the runs
        that ended: (the landmark's index in :data:`FOOT_LANDMARKS`, X (3,), Σ (3,3))."""
        out = []
        focal = self.focal = float(0.5 * (K[0, 0] + K[1, 1]))
        Kinv = np.linalg.inv(K)
        R, c = np.asarray(T_WC[:3, :3], np.float64), np.asarray(T_WC[:3, 3], np.float64)
        sure = keypoints[keypoints[:, 2] >= self.cfg.min_conf, 1]
        low = sure.max() - self.cfg.low_band * (sure.max() - sure.min()) if len(sure) >= 2 else -np.inf
        for j, i in enumerate(FOOT_LANDMARKS):
            u, v, conf = (float(a) for a in keypoints[i])
            run = self.runs[i]
            if not (conf >= self.cfg.min_conf and np.isfinite([u, v]).all() and v >= low):
                out += self._close(i)
                continue
            d = R @ (Kinv @ np.array([u, v, 1.0]))
            run.origins.append(c)
            run.rays.append(d / np.linalg.norm(d))
            run.body.append(np.asarray(body_W[j], np.float64))
            if len(run.rays) >= 3:
                X, _, Os, Ds = _solve(run, self.cfg.pixel_sigma / focal)
                if _misses_px(X, Os, Ds, focal).max() > self.cfg.gate_px:
                    last = (run.origins.pop(), run.rays.pop(), run.body.pop())
                    out += self._close(i)
                    self.runs[i] = _Run([last[0]], [last[1]], [last[2]])
                    continue
            if len(run.rays) >= self.cfg.max_frames:
                out += self._close(i)
        return out

    def miss(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """A frame without an observation of the person: every run ends."""
        out = []
        for i in FOOT_LANDMARKS:
            out += self._close(i)
        return out

    def _close(self, i: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
        run = self.runs[i]
        self.runs[i] = _Run()
        if len(run.rays) < self.cfg.min_frames:
            return []
        first, last = np.mean(run.rays[:3], 0), np.mean(run.rays[-3:], 0)
        cos = float(first @ last) / (np.linalg.norm(first) * np.linalg.norm(last))
        if math.degrees(math.acos(min(1.0, cos))) < self.cfg.min_parallax_deg:
            return []  # the camera did not move enough across the rays: depth unknown
        X, cov, Os, Ds = _solve(run, self.cfg.pixel_sigma / self.focal)
        if (((X - Os) * Ds).sum(-1) < self.cfg.min_range).any():
            return []
        body = np.mean(run.body, 0)
        if np.sqrt(np.mean(np.sum((np.array(run.body) - body) ** 2, -1))) > self.cfg.body_still:
            return []  # the body has this foot moving
        gate = max(self.cfg.body_gate * float(np.linalg.norm(body - Os.mean(0))), self.cfg.body_gate_min)
        if np.linalg.norm(X - body) > gate:
            return []  # a moving foot that fits a still point elsewhere
        if np.sqrt(np.linalg.eigvalsh(cov)[-1]) > self.cfg.max_sigma:
            return []
        return [(FOOT_LANDMARKS.index(i), X, cov)]

    def state_dict(self) -> dict:
        return {"focal": self.focal} | {
            str(i): {k: np.array(getattr(r, k)).reshape(-1, 3).tolist() for k in ("origins", "rays", "body")}
            for i, r in self.runs.items()
        }

    def load_state_dict(self, d: dict) -> None:
        self.focal = float(d.get("focal", 1000.0))
        for i in FOOT_LANDMARKS:
            r = d.get(str(i), {})
            self.runs[i] = _Run(*([np.array(x) for x in r.get(k, [])] for k in ("origins", "rays", "body")))
