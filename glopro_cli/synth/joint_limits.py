"""Anatomical limits of the procedural motion, as intrinsic XYZ Euler angles (radians) of each
SMPL body joint's parent-relative rotation, ``R = Rx(x) Ry(y) Rz(z)``.

Axes are SMPL's rest axes: x = the subject's left, y = up, z = forward. So a negative x rotation
swings a hanging limb forward (hip flexion), a positive one bends a knee, and for the left arm
(pointing +x in the T-pose) a negative z rotation lowers it.
"""

from __future__ import annotations

import numpy as np

from ..body.joints import SMPL_JOINT_NAMES

BODY_JOINTS = SMPL_JOINT_NAMES[1:]  # the 23 joints of θ, in order

# (x_min, x_max), (y_min, y_max), (z_min, z_max) per joint; right-side z/y limits mirror the left
_L = {
    "hip": ((-2.1, 0.6), (-0.6, 0.6), (-0.3, 0.8)),
    "knee": ((0.0, 2.45), (-0.1, 0.1), (-0.1, 0.1)),
    "ankle": ((-0.9, 0.8), (-0.35, 0.35), (-0.3, 0.3)),
    "foot": ((-0.6, 0.6), (-0.2, 0.2), (-0.2, 0.2)),
    "collar": ((-0.3, 0.3), (-0.35, 0.35), (-0.3, 0.5)),
    "shoulder": ((-1.7, 1.2), (-1.6, 1.0), (-1.75, 1.3)),
    "elbow": ((-0.15, 0.15), (-2.6, 0.0), (-0.2, 0.2)),
    "wrist": ((-0.7, 0.7), (-0.5, 0.5), (-0.8, 0.8)),
    "hand": ((-0.3, 0.3), (-0.3, 0.3), (-0.3, 0.3)),
}
_C = {
    "spine1": ((-0.45, 0.8), (-0.5, 0.5), (-0.4, 0.4)),
    "spine2": ((-0.35, 0.6), (-0.4, 0.4), (-0.3, 0.3)),
    "spine3": ((-0.35, 0.6), (-0.4, 0.4), (-0.3, 0.3)),
    "neck": ((-0.6, 0.8), (-0.8, 0.8), (-0.5, 0.5)),
    "head": ((-0.5, 0.6), (-0.6, 0.6), (-0.4, 0.4)),
}


def _limits() -> np.ndarray:
    out = np.zeros((23, 3, 2))
    for i, name in enumerate(BODY_JOINTS):
        if name in _C:
            out[i] = _C[name]
            continue
        side, part = name.split("_", 1)
        lim = np.array(_L[part], dtype=float)
        if side == "right":  # mirror: rotations about y and z change sign
            lim[1:] = -lim[1:, ::-1]
        out[i] = lim
    return out


JOINT_LIMITS = _limits()  # (23, 3 axes, [min, max])


def clip_to_limits(euler: np.ndarray) -> np.ndarray:
    """Clip Euler angles (..., 23, 3) to the limits."""
    return np.clip(euler, JOINT_LIMITS[..., 0], JOINT_LIMITS[..., 1])


def euler_to_quat(euler: np.ndarray) -> np.ndarray:
    """Unit quaternions xyzw (..., 4) of intrinsic XYZ Euler angles (..., 3)."""
    from scipy.spatial.transform import Rotation

    flat = euler.reshape(-1, 3)
    return Rotation.from_euler("XYZ", flat).as_quat().reshape(*euler.shape[:-1], 4)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Intrinsic XYZ Euler angles (..., 3) of unit quaternions xyzw (..., 4)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q.reshape(-1, 4)).as_euler("XYZ").reshape(*q.shape[:-1], 3)


def respects_limits(q: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Whether each rotation (..., 23, 4) has an XYZ decomposition inside the limits, (..., 23).

    Euler angles are unique only for a middle angle in [−π/2, π/2]; a deeper elbow bend comes
    back as the equivalent (x+π, π−y, z+π), so both triples are checked (wrapped to (−π, π])."""
    e = quat_to_euler(q)
    alt = np.stack([e[..., 0] + np.pi, np.pi - e[..., 1], e[..., 2] + np.pi], -1)
    alt = (alt + np.pi) % (2 * np.pi) - np.pi

    def inside(x):
        return np.all((x >= JOINT_LIMITS[..., 0] - tol) & (x <= JOINT_LIMITS[..., 1] + tol), -1)

    return inside(e) | inside(alt)
