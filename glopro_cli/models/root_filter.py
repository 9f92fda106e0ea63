"""The root in the world frame, with a full covariance: triangulation from camera motion and the
ground as a measurement (beyond the paper's diagonal camera-frame Σ; DESIGN.md §8).

One image says little about how far away a person is: the image prior's root is tight across the
viewing ray and long along it. Kept diagonal in the camera frame, that shape is lost, and so is
what a moving camera gives: views from different places along its path whose rays cross. Here
each person's root carries a Gaussian in W over position p, velocity v and the image prior's
depth bias s (7 numbers, full 7×7 covariance), updated by a Kalman filter:

- predict: ``p ← p + v``, ``v ← a v`` per frame (velocity damped with time constant
  ``velocity_tau``: people stop and turn, so an old velocity is worth less; while the person
  is unseen its component along the viewing ray, which the image measures poorly, fades with
  the shorter ``gap_velocity_tau``), with process noise on the velocity; s drifts slowly (a
  random walk);
- image measurement: the image prior's root moved into W, ``z = p + s (p − c) + w`` with c the
  camera centre. The depth error of one image is mostly a bias that persists over a track (one
  view cannot tell a short near person from a tall far one, frame after frame), so only
  ``white_fraction`` of the along-ray σ is white noise w; the rest is s, shared by all frames of
  the person. From one place, p and s cannot be told apart along the ray and the depth stays as
  uncertain as one image says; views from a camera that moved sideways intersect and separate
  them (triangulation). Across the ray w is the smaller of the two lateral variances;
- motion measurement: the learned motion model's predicted root displacement (it reads the
  gait in the body frame) as a measurement of v: with the camera's motion known, a person the
  model sees standing still is triangulated by a moving camera;
- ground measurement: the lowest foot point (toe or heel) lies on the ground plane, a scalar
  measurement linear in p (the foot's offset from the pelvis comes from the posture): it turns
  the feet of a person into depth;
- stance measurement: a still foot point triangulated from camera motion (``models.stance``)
  is where the body's foot point stands, a 3D measurement linear in p and s: metric depth that
  does not carry the person's stature.

A ground measurement far from the prediction (beyond the χ² gate) counts with a noise grown in
proportion (a bounded, Huber-like step). The output is the root
position (and its 3×3 covariance) in the current camera frame; orientation, posture and shape
stay with the learned filter. Frames are relative to the tracker's origin (float32 is enough).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..body.state import ErrSlices

DIM = 7  # p (3), v (3), s (1)


@dataclass
class RootFilterConfig:
    enabled: bool = True
    # of the image prior's along-ray σ that is white noise (the rest: the depth bias s). Validation
    # (auto ground, posture held in gaps; G-MPJPE val_000-007 + val_008-015 / foot sliding):
    # 0.2 -> 823.9 / 43.9, 55.5; 0.3 -> 804.5 / 40.3, 51.2; 0.45 -> 797.7 / 37.5, 47.6; 0.6 -> 799.6 / 35.9, 45.6
    white_fraction: float = 0.45
    bias_drift: float = 0.002  # per frame, the random walk of the relative depth bias s
    velocity_tau: float = 20.0  # frames: the velocity's memory
    # frames: the velocity's memory while the person is unseen (0: velocity_tau). Nothing
    # measures the gait then, and people stop and turn: an old velocity is worth less. Validation
    # (auto ground, val_000-007 + val_008-015, G-MPJPE summed / foot sliding): off (20) 766.1 /
    # 36.9, 47.1; 10 -> 755.1; 5 -> 753.1 / 35.2, 44.2; 2 -> 769.6
    gap_velocity_tau: float = 5.0
    # only the velocity along the viewing ray fades so: the image measures the lateral one well,
    # the depth one poorly. Validation (the fusion fine-tune's weights, same halves): 727.0 (all
    # axes) vs 729.9 mm, unobserved 752.5 / 765.6 vs 730.9 / 763.1 mm; on examples/demo MOTA
    # 0.704 -> 0.778, IDF1 0.855 -> 0.887 (the predicted boxes keep up with a person crossing)
    gap_along_ray: bool = True
    accel_sigma: float = 0.004  # m/frame² of velocity process noise (≈ 3.6 m/s² at 30 frames/s)
    birth_velocity_sigma: float = 0.05  # m/frame (1.5 m/s) for a new person
    lateral_floor: float = 0.01  # m: the least 1-σ across the ray an image measurement has
    # the least 1-σ along the ray, relative to the distance: the image model's own depth σ is
    # over-confident (0.10-0.16 m at 4-7 m, against errors of 0.25-0.45 m on validation sequences)
    depth_floor: float = 0.08
    foot_sigma: float = 0.03  # m: the lowest foot point's height above the floor while standing or walking
    # m: how far the estimated posture's lowest sole point sits above the true one (along the
    # up axis, the pelvis held). The lift model's legs regress towards a less extended mean
    # posture: on validation sequences its lowest sole point is 2.4-6.8 cm (mean 5.0) short of
    # the true one (scaled to the image's body size); taken as 0, the ground holds the pelvis too
    # low, which along a downward ray is too far (+152 mm along the ray with the known floor on
    # val_000-007). Fitted on validation with the filter (see weights/README.md).
    sole_clearance: float = 0.035
    gate_chi2: float = 16.0  # a measurement farther than this (Mahalanobis²) from the prediction is skipped
    # m: the posture's error in a foot point's offset from the pelvis (foot_measurement).
    # Validation (the 9 moving-camera sequences of val_000-015, G-MPJPE): 0.03 -> 366.0, 0.05 -> 365.6
    stance_sigma: float = 0.05
    # the learned motion model's root displacement as a velocity measurement (its 1-σ, m/frame;
    # 0: not used): it reads the gait, so it could tell a standing person from a walking one.
    # Off: with the shipped motion model it made validation G-MPJPE worse (395 vs 293 mm at σ 0.01)
    motion_velocity_sigma: float = 0.0
    motion_velocity_in_gaps: bool = False  # also while unobserved (the model then reads its own predictions)


@dataclass
class RootBelief:
    """B persons' root Gaussians in W: x (B,7) = [position, velocity, relative depth bias],
    P (B,7,7)."""

    x: torch.Tensor
    P: torch.Tensor

    @staticmethod
    def empty(batch: int) -> RootBelief:
        return RootBelief(torch.zeros(batch, DIM), torch.eye(DIM).expand(batch, DIM, DIM).clone())

    def rows(self, idx) -> RootBelief:
        return RootBelief(self.x[idx], self.P[idx])

    @staticmethod
    def cat(items: list[RootBelief]) -> RootBelief:
        return RootBelief(torch.cat([b.x for b in items]), torch.cat([b.P for b in items]))

    @staticmethod
    def where(mask: torch.Tensor, a: RootBelief, b: RootBelief) -> RootBelief:
        return RootBelief(torch.where(mask[:, None], a.x, b.x), torch.where(mask[:, None, None], a.P, b.P))


def predict(
    b: RootBelief, cfg: RootFilterConfig, unseen: torch.Tensor | None = None, eye_W: torch.Tensor | None = None
) -> RootBelief:
    """One frame of damped constant velocity; ``unseen`` (B,) bool: the rows without an
    observation at this frame, damped with ``gap_velocity_tau`` where it is set — only along
    the viewing ray when ``eye_W`` (B,3), the camera centres, is given and ``gap_along_ray``."""
    a = math.exp(-1.0 / cfg.velocity_tau)
    F = torch.eye(DIM, dtype=b.x.dtype)
    F[:3, 3:6] = torch.eye(3)
    F[3:6, 3:6] *= a
    if unseen is not None and cfg.gap_velocity_tau > 0 and bool(unseen.any()):
        a_gap = math.exp(-1.0 / cfg.gap_velocity_tau)
        F_gap = F.expand(b.x.shape[0], DIM, DIM).clone()
        eye3 = torch.eye(3, dtype=b.x.dtype)
        if eye_W is not None and cfg.gap_along_ray:
            u = b.x[:, :3] - eye_W.to(b.x.dtype)
            u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-6)
            F_gap[:, 3:6, 3:6] = a * eye3 + (a_gap - a) * u[:, :, None] * u[:, None, :]
        else:
            F_gap[:, 3:6, 3:6] = a_gap * eye3
        F = torch.where(unseen[:, None, None], F_gap, F)  # (B,7,7)
    Q = torch.zeros(DIM, DIM, dtype=b.x.dtype)
    q = cfg.accel_sigma**2
    Q[:3, :3] = 0.25 * q * torch.eye(3)  # the position share of one frame's random acceleration
    Q[:3, 3:6] = Q[3:6, :3] = 0.5 * q * torch.eye(3)
    Q[3:6, 3:6] = q * torch.eye(3)
    Q[6, 6] = cfg.bias_drift**2
    Ft = F.transpose(-1, -2)
    return RootBelief((b.x[..., None, :] @ Ft)[..., 0, :], F @ b.P @ Ft + Q)


def ray_variances(r_C: torch.Tensor, var_C: torch.Tensor, cfg: RootFilterConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The variance along the ray (B,) and across it (B,) of a root at ``r_C`` (B,3) with the
    diagonal camera-frame variances ``var_C`` (B,3): along the ray direction u, uᵀ diag(var) u,
    at least (``depth_floor`` × distance)²; across, the smaller of the two lateral (x, y)
    variances, at least ``lateral_floor``²."""
    dist = r_C.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    u = r_C / dist
    along = torch.maximum((u * u * var_C).sum(-1), (cfg.depth_floor * dist[:, 0]) ** 2)
    return along, torch.minimum(var_C[:, 0], var_C[:, 1]).clamp_min(cfg.lateral_floor**2)


def ray_covariance(r_C: torch.Tensor, along: torch.Tensor, across: torch.Tensor) -> torch.Tensor:
    """The 3×3 covariance (B,3,3) in C with variance ``along`` on the ray of ``r_C`` and
    ``across`` perpendicular to it."""
    u = r_C / r_C.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    uu = u[:, :, None] * u[:, None, :]
    eye = torch.eye(3, dtype=r_C.dtype).expand_as(uu)
    return along[:, None, None] * uu + across[:, None, None] * (eye - uu)


def _update(b: RootBelief, H: torch.Tensor, z: torch.Tensor, R: torch.Tensor, mask: torch.Tensor, gate, robust: bool = False):
    """Kalman update of the rows ``mask`` with z = H x + noise(R): H (B,m,7), z (B,m), R (B,m,m).
    Rows outside the gate (a float, or one per row) keep the prior; with ``robust`` they are
    updated with R inflated by (Mahalanobis² / gate) instead. Returns the belief and which rows
    were updated."""
    y = z - (H @ b.x[..., None])[..., 0]
    S = H @ b.P @ H.transpose(1, 2) + R
    Sinv = torch.linalg.inv(S)
    d2 = (y[:, None, :] @ Sinv @ y[..., None])[:, 0, 0]
    if robust:  # Huber-like: beyond the gate the noise grows with the residual, the step stays bounded
        R = R * torch.clamp(d2 / gate, min=1.0)[:, None, None]
        S = H @ b.P @ H.transpose(1, 2) + R
        Sinv = torch.linalg.inv(S)
        gate = float("inf")
    ok = mask & (d2 <= gate)
    K = b.P @ H.transpose(1, 2) @ Sinv
    x = b.x + (K @ y[..., None])[..., 0]
    IKH = torch.eye(DIM, dtype=b.x.dtype) - K @ H
    P = IKH @ b.P @ IKH.transpose(1, 2) + K @ R @ K.transpose(1, 2)  # Joseph form: stays symmetric
    return RootBelief.where(ok, RootBelief(x, 0.5 * (P + P.transpose(1, 2))), b), ok


def image_measurement(b, r_C, var_C, T_WC, mask, cfg: RootFilterConfig, gate=None):
    """Update with the image priors' roots (B,3) in C and their variances (B,3); ``gate``
    (default ``cfg.gate_chi2``) a float or one per row. ``z = p + s (p − c) + w``, linearised
    at the current p."""
    R_wc, t = T_WC[:, :3, :3], T_WC[:, :3, 3]
    z = (R_wc @ r_C[..., None])[..., 0] + t
    along, across = ray_variances(r_C, var_C, cfg)
    cov = R_wc @ ray_covariance(r_C, cfg.white_fraction**2 * along, across) @ R_wc.transpose(1, 2)
    d = b.x[:, :3] - t  # from the camera centre to the believed root
    H = torch.zeros(r_C.shape[0], 3, DIM, dtype=r_C.dtype)
    H[:, :, :3] = torch.eye(3)
    H[:, :, 6] = d
    # z − H x must be z − (p + s d): the linearisation point is the belief itself
    return _update(b, H, z, cov, mask, cfg.gate_chi2 if gate is None else gate)


def velocity_measurement(b, v_W, mask, cfg: RootFilterConfig):
    """Update the velocity with the motion model's displacement of the root (B,3) in W."""
    B = v_W.shape[0]
    H = torch.zeros(B, 3, DIM, dtype=v_W.dtype)
    H[:, :, 3:6] = torch.eye(3)
    R = (cfg.motion_velocity_sigma**2 * torch.eye(3, dtype=v_W.dtype)).expand(B, 3, 3)
    return _update(b, H, v_W, R, mask, cfg.gate_chi2)


def ground_measurement(b, foot_offset_W, plane, mask, cfg: RootFilterConfig):
    """Update with "the lowest foot point is on the ground": nᵀ(p + (1 − s) o) = c + h, o (B,3)
    the lowest foot point's offset from the pelvis in W as the estimated body has it, h the
    posture's ``sole_clearance``, ``plane`` a :class:`~glopro_cli.models.ground.Plane`,
    linearised at s = 0 in o."""
    B = foot_offset_W.shape[0]
    n = plane.normal.to(foot_offset_W.dtype)
    H = torch.zeros(B, 1, DIM, dtype=foot_offset_W.dtype)
    H[:, 0, :3] = n
    # the image's body is (1 + s) times too large along with its distance: the true foot is at
    # p + o (1 − s), so the constraint follows the foot's own ray, not the pelvis's
    H[:, 0, 6] = -(foot_offset_W @ n)
    z = (plane.offset + cfg.sole_clearance - foot_offset_W @ n)[:, None]
    # the plane's σ where this person's feet are (an estimated normal errs more far away)
    sig = plane.sigma_at(b.x[:, :3] + foot_offset_W)
    R = (sig**2 + cfg.foot_sigma**2)[:, None, None]
    # robust, not gated: a person far off the ground (a bad first depth) is pulled in over a few
    # frames; a person on stairs or jumping moves the belief by a bounded step only
    return _update(b, H, z, R, mask, cfg.gate_chi2, robust=True)


def foot_measurement(b, foot_offset_W, point_W, point_cov, cfg: RootFilterConfig):
    """Update with "this foot point stands at ``point_W``": a stance foot triangulated from
    camera motion (``models.stance``), p + (1 − s) o = X with o (B,3) the foot point's offset
    from the pelvis in W as the estimated body has it now, X (B,3) the point and ``point_cov``
    (B,3,3) its covariance, grown by ``stance_sigma`` for the posture's own error in o. The
    point is metric whatever the person's stature, so it fixes the depth along the ray and,
    through s, the image prior's depth bias. Robust as the ground is."""
    B = foot_offset_W.shape[0]
    H = torch.zeros(B, 3, DIM, dtype=foot_offset_W.dtype)
    H[:, :, :3] = torch.eye(3)
    H[:, :, 6] = -foot_offset_W
    z = point_W - foot_offset_W
    R = point_cov + cfg.stance_sigma**2 * torch.eye(3, dtype=point_cov.dtype)
    return _update(b, H, z, R, torch.ones(B, dtype=torch.bool), cfg.gate_chi2, robust=True)


def birth(r_C, var_C, T_WC, cfg: RootFilterConfig) -> RootBelief:
    """Beliefs of new persons from their first image priors: p = z − s d with s ~ N(0, σ_s²)
    (σ_s the bias share of the along-ray σ, relative to the distance |d|), so p's along-ray
    variance is the image's and p and s are correlated."""
    R_wc, t = T_WC[:, :3, :3], T_WC[:, :3, 3]
    B = r_C.shape[0]
    x = torch.zeros(B, DIM, dtype=r_C.dtype)
    x[:, :3] = (R_wc @ r_C[..., None])[..., 0] + t
    d = x[:, :3] - t
    along, across = ray_variances(r_C, var_C, cfg)
    var_s = (1 - cfg.white_fraction**2) * along / (d * d).sum(-1).clamp_min(1e-6)
    P = torch.zeros(B, DIM, DIM, dtype=r_C.dtype)
    white = R_wc @ ray_covariance(r_C, cfg.white_fraction**2 * along, across) @ R_wc.transpose(1, 2)
    P[:, :3, :3] = white + var_s[:, None, None] * d[:, :, None] * d[:, None, :]
    P[:, :3, 6] = P[:, 6, :3] = -var_s[:, None] * d
    P[:, 6, 6] = var_s
    P[:, 3:6, 3:6] = cfg.birth_velocity_sigma**2 * torch.eye(3)
    return RootBelief(x, P)


def in_camera(b: RootBelief, T_WC: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The root position (B,3) and its full covariance (B,3,3) in the camera frames T_WC."""
    R_cw = T_WC[:, :3, :3].transpose(1, 2)
    r = (R_cw @ (b.x[:, :3] - T_WC[:, :3, 3])[..., None])[..., 0]
    return r, R_cw @ b.P[:, :3, :3] @ R_cw.transpose(1, 2)


def root_var_C(logvar: torch.Tensor) -> torch.Tensor:
    """The root position's variances (B,3) of an 85-dim log-variance."""
    return logvar[:, ErrSlices.r_CH].exp()
