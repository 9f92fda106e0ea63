"""Synthetic camera rigs: intrinsics drawn from realistic ranges and per-frame ``T_WC`` for
static, hand-held, following and orbiting cameras. World: Y up; camera: OpenCV (x right,
y down, z forward)."""

from __future__ import annotations

import numpy as np

from ..geometry.camera import Intrinsics
from .motion import FPS, PersonMotion

CAMERA_KINDS = ("static", "follow", "orbit", "handheld")

# (width, height, focal range in px): 3DPW's portrait phone video and common landscape formats
INTRINSICS_PROFILES = (
    (1080, 1920, (1800.0, 2000.0)),
    (1920, 1080, (1400.0, 1800.0)),
    (1280, 720, (900.0, 1150.0)),
    (640, 480, (480.0, 620.0)),
)


def draw_intrinsics(rng: np.random.Generator, resolution: tuple[int, int] | None = None) -> Intrinsics:
    """Intrinsics of a plausible camera; with ``resolution`` (W, H), the focal range is that of
    the profile closest in aspect ratio, scaled to the width."""
    if resolution is None:
        w, h, (f0, f1) = INTRINSICS_PROFILES[int(rng.integers(len(INTRINSICS_PROFILES)))]
    else:
        w, h = resolution
        pw, ph, (f0, f1) = min(INTRINSICS_PROFILES, key=lambda p: abs(np.log((p[0] / p[1]) / (w / h))))
        f0, f1 = f0 * w / pw, f1 * w / pw
    f = rng.uniform(f0, f1)
    return Intrinsics(
        fx=f,
        fy=f * rng.uniform(0.998, 1.002),
        cx=w / 2 + rng.normal(0, w * 0.005),
        cy=h / 2 + rng.normal(0, h * 0.005),
        width=int(w),
        height=int(h),
    )


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_WC (...,4,4) of cameras at ``eye`` looking at ``target`` with the world's Y up."""
    z = target - eye
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    up = np.broadcast_to(np.array([0.0, 1.0, 0.0]), z.shape)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    T = np.zeros((*eye.shape[:-1], 4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = x, y, z, eye
    T[..., 3, 3] = 1.0
    return T


def _smooth_noise(rng: np.random.Generator, n: int, dim: int, sigma: float, cutoff_hz: float) -> np.ndarray:
    """Band-limited noise (n, dim) with standard deviation ``sigma``."""
    k = max(1, int(FPS / cutoff_hz))
    x = rng.normal(0, 1, (n + 2 * k, dim))
    kernel = np.hanning(2 * k + 1)
    kernel /= kernel.sum()
    x = np.stack([np.convolve(x[:, d], kernel, "same") for d in range(dim)], 1)[k : k + n]
    return x / max(x.std(), 1e-9) * sigma


def _jitter(T_WC: np.ndarray, rng: np.random.Generator, trans_m: float, rot_deg: float) -> np.ndarray:
    """Hand-held shake: small band-limited rotations (about the camera's own axes) and shifts."""
    from scipy.spatial.transform import Rotation

    n = T_WC.shape[0]
    rv = (
        np.concatenate(
            [_smooth_noise(rng, n, 3, np.deg2rad(rot_deg), 1.5), _smooth_noise(rng, n, 3, np.deg2rad(rot_deg) * 0.3, 6.0)]
        )
        .reshape(2, n, 3)
        .sum(0)
    )
    dt = _smooth_noise(rng, n, 3, trans_m, 1.0)
    out = T_WC.copy()
    out[:, :3, :3] = T_WC[:, :3, :3] @ Rotation.from_rotvec(rv).as_matrix()
    out[:, :3, 3] += dt
    return out


def camera_trajectory(kind: str, people: list[PersonMotion], rng: np.random.Generator, follow: int = 0) -> np.ndarray:
    """Per-frame T_WC (T,4,4) for a rig of ``kind`` around the people's motion."""
    n = people[0].n_frames
    centre = np.mean([p.r_WH.mean(0) for p in people], axis=0)
    centre[1] = 0.9
    height = rng.uniform(1.3, 1.75)
    az = rng.uniform(-np.pi, np.pi)
    dist = rng.uniform(5.0, 7.5)
    if kind in ("static", "handheld"):
        eye = centre + dist * np.array([np.sin(az), 0.0, np.cos(az)])
        eye[1] = height
        eye = np.broadcast_to(eye, (n, 3)).copy()
        target = np.broadcast_to(centre, (n, 3)).copy()
        if kind == "handheld":  # slow drift of the operator on top of the shake
            eye += _smooth_noise(rng, n, 3, 0.08, 0.2) * [1, 0.3, 1]
    elif kind == "orbit":
        speed = rng.choice([-1, 1]) * np.deg2rad(rng.uniform(8.0, 20.0)) / FPS
        a = az + speed * np.arange(n)
        eye = centre + dist * np.stack([np.sin(a), np.zeros(n), np.cos(a)], 1)
        eye[:, 1] = height
        target = np.broadcast_to(centre, (n, 3)).copy()
    elif kind == "follow":
        p = people[follow].r_WH.copy()
        # an operator walking after the person: the eye trails a smoothed copy of the path
        k = int(FPS * 1.0)
        pad = np.pad(p, ((k, k), (0, 0)), mode="edge")
        smooth = np.stack([np.convolve(pad[:, d], np.ones(2 * k + 1) / (2 * k + 1), "same") for d in range(3)], 1)[k:-k]
        d = rng.uniform(3.5, 5.0)
        eye = smooth + d * np.array([np.sin(az), 0.0, np.cos(az)])
        eye[:, 1] = height
        target = smooth.copy()
        target[:, 1] = 0.9
    else:
        raise ValueError(f"unknown camera kind {kind!r} (expected one of {', '.join(CAMERA_KINDS)})")
    T_WC = look_at(eye, target)
    shake = {"static": (0.0, 0.0), "handheld": (0.01, 0.6), "orbit": (0.006, 0.3), "follow": (0.012, 0.7)}[kind]
    if shake[0] > 0:
        T_WC = _jitter(T_WC, rng, *shake)
    return T_WC
