"""Planted feet: a causal contact lock on the emitted means (beyond the paper).

The lift model's legs regress towards a mean posture: its strides are short, so while a foot
stands on the ground the estimated body carries it along with the pelvis (the foot slides by
28 mm a frame on validation sequences even with the true root). A person's standing foot does
not move in the world, and that is cheap to impose on the output: per track and leg,

- **contact starts** where the emitted ankle is slow in W (``on_speed`` m/frame) and low: the
  lower of the two ankles along the up axis, or within ``on_height`` of it (both feet stand);
- **while in contact** the ankle is moved ``strength`` of the way from the raw estimate to its
  pin (the mean of the raw ankle positions over the lock's first ``settle_frames``, so the
  landing frame's noise averages out; then fixed) by flexing the hip and the knee only, and the
  ankle's flexion keeps the foot's pitch of the first contact frame (:func:`flex_ik`);
- **contact ends** when the raw ankle is ``off_distance`` from the pin or ``off_height`` above
  it (the foot lifted), or after ``max_frames``; the lock's correction then fades over
  ``fade_frames`` frames, so the foot does not jump back.

It changes only the flexion of the hips, knees and ankles of the emitted mean (the x component
of their error state, the one axis the lift model is unsure of; its σ about the other two is
under 0.1°); the pelvis, the root filter's state and the covariances stay as the filter gave
them, and the filter's own memory keeps the raw posterior. ``glopro track --no-foot-lock`` turns it off.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..geometry.rotations import quat_boxplus, quat_to_rotmat
from .model import BodyModel
from .state import BodyState

# SMPL joints of each leg: hip, knee, ankle (left, right); θ holds joint j at row j - 1
LEGS = ((1, 4, 7), (2, 5, 8))


@dataclass
class FootLockConfig:
    enabled: bool = True
    on_speed: float = 0.03  # m/frame: the raw ankle's speed in W below which a low foot plants
    on_height: float = 0.04  # m: an ankle within this of the lower one (along up) counts as low
    off_distance: float = 0.15  # m: the raw ankle this far from the pin lifts the foot
    off_height: float = 0.05  # m: or this far above the pin along the up axis
    hold_orientation: bool = True  # the planted foot keeps its pitch in W by the ankle's flexion (else the raw one)
    # the share of the way from the raw ankle to the pin the leg is moved. Validation (val_000-007
    # offline, foot sliding / PA-MPJPE; raw 32.9 / 39.1): 1.0 -> 28.5 / 41.3, 0.85 -> 28.4 / 40.8,
    # 0.7 -> 28.7 / 40.3 (every setting tried lies near 0.3 mm of PA per mm of foot sliding)
    strength: float = 0.7
    settle_frames: int = 3  # the pin is the mean raw ankle over the lock's first frames, then fixed
    max_frames: int = 90  # a lock is released (and may plant again) after this many frames
    fade_frames: int = 4  # frames over which a released lock's correction fades out


@dataclass
class _Leg:
    pin: np.ndarray | None = None  # (3,) the ankle's world target
    n: int = 0  # raw ankle positions averaged into the pin
    R_foot: np.ndarray | None = None  # (3,3) the ankle joint's world rotation held
    fade: int = 0  # frames of fade left after a release
    offset: np.ndarray | None = None  # (3,) the last correction (target − raw) while fading
    last_raw: np.ndarray | None = None  # (3,) the previous frame's raw ankle in W


@dataclass
class FootLock:
    """One track's lock; :meth:`apply` to each emitted mean in frame order."""

    cfg: FootLockConfig = field(default_factory=FootLockConfig)
    legs: list[_Leg] = field(default_factory=lambda: [_Leg(), _Leg()])
    flexion: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))  # the last changes (rad), per leg: hip, knee, ankle

    def apply(
        self, body: BodyModel, state: BodyState, T_WC: np.ndarray, up: np.ndarray | None, observed: bool = True
    ) -> BodyState:
        """The mean ``state`` (batch 1, camera frame of ``T_WC`` (4,4)) with planted feet;
        ``up`` (3,) the world's up axis (None: no lock this frame, and every lock ends). A frame
        the person is not ``observed`` in ends every lock and keeps the last observed frame's
        flexion changes (so a posture held through a gap stays the one last written)."""
        if not self.cfg.enabled or up is None or not np.isfinite(T_WC).all() or not bool(torch.isfinite(state.r_CH).all()):
            self.legs, self.flexion = [_Leg(), _Leg()], np.zeros((2, 3))
            return state
        if not observed:
            self.legs = [_Leg(), _Leg()]
            return _flexed(state, self.flexion)
        joints, R_world = _leg_chain(body, state, T_WC)
        up = np.asarray(up, np.float64) / np.linalg.norm(up)
        heights = np.array([joints[a] @ up for _, _, a in LEGS])
        self.flexion = np.zeros((2, 3))
        pelvis_x = R_world[0][:, 0]  # the hips' flexion axis (their parent's x axis) in W
        for i, (leg, (hip, knee, ankle)) in enumerate(zip(self.legs, LEGS)):
            raw = joints[ankle]
            speed = np.inf if leg.last_raw is None else float(np.linalg.norm(raw - leg.last_raw))
            leg.last_raw = raw
            tgt = self._leg_target(leg, raw, R_world[ankle], speed, heights[i] - heights.min(), up)
            if tgt is None:
                continue
            target, R_foot = tgt
            target = raw + self.cfg.strength * (target - raw)
            d_hip, d_knee, R_leg = flex_ik(joints[hip], joints[knee], raw, target, pelvis_x, R_world[hip][:, 0])
            d_ankle = 0.0
            if R_foot is not None:  # the foot's pitch held: about the knee's x axis after the leg moved
                d_ankle = _best_angle(R_leg @ R_world[knee][:, 0], R_foot @ (R_leg @ R_world[ankle]).T)
            self.flexion[i] = d_hip, d_knee, d_ankle
        return _flexed(state, self.flexion)

    def _leg_target(self, leg: _Leg, raw: np.ndarray, R_foot: np.ndarray, speed: float, above_lower: float, up: np.ndarray):
        """The ankle's world target and the foot's world rotation to hold (None: the raw one)
        for this frame, or None where the leg is free."""
        cfg = self.cfg
        if leg.pin is not None:
            d = raw - leg.pin
            if np.linalg.norm(d) > cfg.off_distance or float(d @ up) > cfg.off_height or leg.n >= cfg.max_frames:
                leg.offset, leg.fade = leg.pin - raw, cfg.fade_frames  # lifted: the correction fades
                leg.pin, leg.n, leg.R_foot = None, 0, None
            else:
                leg.n += 1
                if leg.n <= cfg.settle_frames:
                    leg.pin = leg.pin + (raw - leg.pin) / leg.n
                return leg.pin, leg.R_foot
        if speed < cfg.on_speed and above_lower <= cfg.on_height:
            leg.pin, leg.n, leg.fade = raw.copy(), 1, 0
            leg.R_foot = R_foot.copy() if cfg.hold_orientation else None
            return leg.pin, leg.R_foot
        if leg.fade > 0:
            leg.fade -= 1
            return raw + leg.offset * (leg.fade + 1) / (cfg.fade_frames + 1), None
        return None

    def state_dict(self) -> dict:
        def leg(x: _Leg) -> dict:
            return {k: (v if v is None or isinstance(v, int) else np.asarray(v, np.float64).tolist()) for k, v in vars(x).items()}

        return {"legs": [leg(x) for x in self.legs], "flexion": self.flexion.tolist()}

    def load_state_dict(self, d: dict) -> None:
        def leg(x: dict) -> _Leg:
            arrays = {k: None if v is None else np.asarray(v, np.float64) for k, v in x.items() if k not in ("n", "fade")}
            return _Leg(**arrays, n=int(x.get("n", 0)), fade=int(x.get("fade", 0)))

        self.legs = [leg(x) for x in d.get("legs", [{}, {}])]
        self.flexion = np.asarray(d.get("flexion", np.zeros((2, 3))), np.float64)


def _leg_chain(body: BodyModel, state: BodyState, T_WC: np.ndarray) -> tuple[dict, dict]:
    """World positions (3,) and rotations (3,3) of the pelvis and the legs' joints (by SMPL
    index) of a batch-1 ``state``: the kinematic chain of ``body.lbs.pose_chain`` restricted
    to the 7 joints the lock reads, in numpy (the whole chain in torch costs a millisecond a
    row, more than the lock itself)."""
    m = body.tensors(torch.float64)
    betas = state.betas[0].detach().double().numpy()
    J_rest = m["J_template"].numpy() + m["dJ_dbetas"].numpy() @ betas
    R_WC, c = np.asarray(T_WC[:3, :3], np.float64), np.asarray(T_WC[:3, 3], np.float64)
    quats = torch.cat([state.q_CH, state.theta[0]]).detach().double()
    rot = quat_to_rotmat(quats).numpy()  # (24,3,3): the root, then θ
    R = {0: R_WC @ rot[0]}
    X = {0: R_WC @ state.r_CH[0].detach().double().numpy() + c}
    for j in (1, 2, 4, 5, 7, 8):  # parents before children
        p = int(body.parents[j])
        R[j] = R[p] @ rot[j]
        X[j] = X[p] + R[p] @ (J_rest[j] - J_rest[p])
    return X, R


def _flexed(state: BodyState, flexion: np.ndarray) -> BodyState:
    """``state`` with the legs' flexion changed by ``flexion`` (2,3) rad: Exp(δ x) ⊗ q for each
    hip, knee and ankle, the x component of its error state only."""
    if not flexion.any():
        return state
    rows = [j - 1 for leg in LEGS for j in leg]  # hip, knee, ankle of the left leg, then the right
    dphi = torch.zeros(len(rows), 3, dtype=torch.float64)
    dphi[:, 0] = torch.as_tensor(flexion.reshape(-1))
    theta = state.theta.clone()
    theta[0, rows] = quat_boxplus(theta[0, rows].double(), dphi).to(theta.dtype)
    return BodyState(state.betas, theta, state.r_CH, state.q_CH)


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]× of a 3-vector, in numpy (``geometry.rotations.skew`` is the torch one; the IK's few
    3×3 products per step are cheaper without torch's call overhead)."""
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` about the unit ``axis``."""
    K = _skew(axis)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _best_angle(axis: np.ndarray, M: np.ndarray) -> float:
    """The angle φ whose rotation about the unit ``axis`` is nearest the rotation ``M``
    (maximises tr(R(axis, φ)ᵀ M))."""
    return float(np.arctan2((_skew(axis) * M).sum(), np.trace(M) - axis @ M @ axis))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b of two 3-vectors (np.cross's axis handling costs more than the product here)."""
    return _skew(a) @ b


def _signed_angle(a: np.ndarray, b: np.ndarray, axis: np.ndarray) -> float:
    """The angle about ``axis`` from ``a`` to ``b`` (both in the plane normal to it)."""
    return float(np.arctan2(axis @ _cross(a, b), a @ b))


def flex_ik(H, K, A, T, hip_axis, knee_axis, max_angle: float = 0.6):
    """Inverse kinematics of a leg by flexion only: hip H, knee K, ankle A, target T (3,);
    ``hip_axis``, ``knee_axis`` the hip's and the knee's flexion axes (unit, their parents' x
    axes). Returns (δ_hip, δ_knee, R): the flexion angles (rad, each within ±``max_angle``) that
    bring the ankle nearest T, and the world rotation R the shin and foot turn by. A posture
    model sure of the legs' other two axes (the lift model's σ there is under 0.1°) keeps its
    word on them; the foot's sideways error stays.

    The two-link solution in the plane normal to the hip's axis (the knee's bend by the law of
    cosines, on the side it bends now, then the thigh's turn), refined by Gauss–Newton on the
    two true axes where that gets nearer."""
    u = hip_axis / np.linalg.norm(hip_axis)
    v = knee_axis / np.linalg.norm(knee_axis)
    P = np.eye(3) - np.outer(u, u)
    a, b, d = P @ (K - H), P @ (A - K), P @ (T - H)
    la, lb = np.linalg.norm(a), np.linalg.norm(b)
    bend = _signed_angle(a, b, u)
    cos1 = np.clip((d @ d - la**2 - lb**2) / (2 * la * lb), -1.0, 1.0)
    d_knee = (np.sign(bend) if abs(bend) > 1e-6 else 1.0) * np.arccos(cos1) - bend
    d_hip = _signed_angle(a + _rotation(u, d_knee) @ b, d, u)
    best = np.clip([d_hip, d_knee], -max_angle, max_angle)

    def ankle(x):
        Rh = _rotation(u, x[0])
        return H + Rh @ (K - H) + Rh @ _rotation(v, x[1]) @ (A - K), Rh

    x, r_best = best.copy(), np.linalg.norm(T - ankle(best)[0])
    for _ in range(6):
        Ax, Rh = ankle(x)
        Kx = H + Rh @ (K - H)
        J = np.stack([_cross(u, Ax - H), _cross(Rh @ v, Ax - Kx)], 1)  # (3,2)
        JtJ = J.T @ J
        step = np.linalg.solve(JtJ + 1e-6 * np.trace(JtJ) * np.eye(2), J.T @ (T - Ax))
        x = np.clip(x + step, -max_angle, max_angle)
        r = np.linalg.norm(T - ankle(x)[0])
        if r < r_best:
            best, r_best = x.copy(), r
        if np.abs(step).max() < 1e-6:  # rad: under a micrometre at the ankle
            break
    return float(best[0]), float(best[1]), _rotation(u, best[0]) @ _rotation(v, best[1])
