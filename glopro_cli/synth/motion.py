"""Procedural human motion on an SMPL-format body model, 30 fps, seeded and deterministic.

A person follows a script of activities (walk, run, idle, gesture, crouch, with smooth
transitions); each frame's posture comes from a gait model (hip/knee/ankle curves driven by a
phase), arm swing, gestures and crouching, clipped to anatomical limits. The root is then placed
by *foot locking*: the stance foot's sole stays where it touched down and on the ground plane
(y = 0, world Y up), so walking speed follows from the legs and feet do not skate. Turning
happens only while walking, by steering the heading toward waypoints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..body.lbs import joints45, pose_chain
from ..body.model import BodyModel
from ..body.state import BodyState
from .joint_limits import BODY_JOINTS, clip_to_limits, euler_to_quat

FPS = 30.0
J = {name: i for i, name in enumerate(BODY_JOINTS)}  # index into θ (23)
# sole points among the 45 joints: (big toe, small toe, heel) per foot, left then right
SOLE = {"left": (29, 30, 31), "right": (32, 33, 34)}

ACTIVITIES = ("walk", "run", "idle", "gesture", "crouch")


@dataclass
class PersonMotion:
    """One person's ground truth. T frames; world frame W has Y up and the ground at y = 0.

    betas (10,); theta (T,23,4) parent-relative quaternions xyzw; q_WH (T,4) root orientation
    in W; r_WH (T,3) pelvis position in W, metres; contact (T,2) bool, left/right foot planted;
    activity (T,) names.
    """

    betas: np.ndarray
    theta: np.ndarray
    q_WH: np.ndarray
    r_WH: np.ndarray
    contact: np.ndarray
    activity: list[str] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return self.theta.shape[0]

    def state(self, dtype=torch.float64) -> BodyState:
        """The per-frame states with the root in W (a batch of T)."""
        T = self.n_frames
        return BodyState(
            betas=torch.as_tensor(np.broadcast_to(self.betas, (T, 10)).copy(), dtype=dtype),
            theta=torch.as_tensor(self.theta, dtype=dtype),
            r_CH=torch.as_tensor(self.r_WH, dtype=dtype),
            q_CH=torch.as_tensor(self.q_WH, dtype=dtype),
        )


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _script(rng: np.random.Generator, n_frames: int) -> list[tuple[str, int]]:
    """A random sequence of (activity, frames) covering the clip; it starts walking."""
    dur = {"walk": (2.0, 5.0), "run": (1.5, 3.0), "idle": (1.0, 2.5), "gesture": (1.5, 3.0), "crouch": (1.8, 3.0)}
    probs = {"walk": 0.4, "run": 0.15, "idle": 0.15, "gesture": 0.15, "crouch": 0.15}
    out, total, prev = [], 0, None
    while total < n_frames:
        if prev is None:
            act = "walk"
        else:
            names = [a for a in ACTIVITIES if a != prev]
            p = np.array([probs[a] for a in names])
            act = str(rng.choice(names, p=p / p.sum()))
        n = int(rng.uniform(*dur[act]) * FPS)
        out.append((act, n))
        total += n
        prev = act
    return out


def _activity_curves(script, n_frames: int, ramp: float = 0.45) -> dict[str, np.ndarray]:
    """Per-frame blend weights of each activity (smooth ramps between segments)."""
    labels = np.empty(n_frames, dtype=object)
    t0 = 0
    for act, n in script:
        labels[t0 : t0 + n] = act
        t0 += n
        if t0 >= n_frames:
            break
    w = {a: (labels == a).astype(float) for a in ACTIVITIES}
    k = max(1, int(ramp * FPS))
    kernel = np.ones(k) / k
    for a in ACTIVITIES:  # box-filter twice: a smooth, symmetric ramp of about `ramp` seconds
        x = np.pad(w[a], (k, k), mode="edge")
        x = np.convolve(np.convolve(x, kernel, "same"), kernel, "same")
        w[a] = x[k:-k]
    w["labels"] = labels
    return w


def _posture(curves, phase: np.ndarray, t: np.ndarray, rng: np.random.Generator, gesture_side: int):
    """Euler angles (T,23,3) and the root's pitch/yaw offsets (T,), (T,)."""
    T = len(t)
    walk = curves["walk"] + curves["run"]
    run = curves["run"]
    crouch = curves["crouch"]
    gest = curves["gesture"]
    idle = curves["idle"]
    e = np.zeros((T, 23, 3))
    jitter = rng.uniform(0.9, 1.1, size=6)  # per-person style

    root_pitch = np.zeros(T)  # body lean goes into the spine, so it never tilts the legs
    yaw_osc = 0.10 * walk * np.sin(2 * np.pi * phase)
    for side, off, sgn in (("left", 0.0, 1.0), ("right", 0.5, -1.0)):
        p = phase + off
        s = np.sin(2 * np.pi * p)
        A_h = (0.34 + 0.24 * run) * jitter[0]
        hip = -walk * A_h * s - 1.25 * crouch
        # swing lasts half a cycle (while the hip moves forward, cos > 0); u is its progress.
        # The knee flexes early in swing and is straight for the last fifth, so at the step
        # switch both legs are straight and reach the ground together.
        u = ((2 * np.pi * p + np.pi / 2) % (2 * np.pi)) / np.pi
        bump = np.where(u < 1, np.sin(np.pi * np.minimum(u / 0.8, 1.0)), 0.0)
        knee = walk * (0.12 * (1 - np.abs(s)) + (0.9 + 0.5 * run) * jitter[1] * bump) + 2.0 * crouch
        # sole flat in stance; the toes lift a little in swing
        ankle = -(hip + knee) - 0.25 * walk * bump
        e[:, J[f"{side}_hip"], 0] = hip
        e[:, J[f"{side}_hip"], 2] = sgn * (0.04 + 0.1 * crouch)
        e[:, J[f"{side}_knee"], 0] = knee
        e[:, J[f"{side}_ankle"], 0] = ankle
        # arms hang down and swing against the same-side leg
        A_a = (0.28 + 0.35 * run) * jitter[2]
        e[:, J[f"{side}_shoulder"], 0] = walk * A_a * s
        e[:, J[f"{side}_shoulder"], 2] = -sgn * (1.25 * jitter[3] - 0.25 * crouch)
        e[:, J[f"{side}_elbow"], 1] = -sgn * (0.2 + 0.25 * walk + 0.9 * run + 0.5 * crouch)
        e[:, J[f"{side}_collar"], 2] = -sgn * 0.05

    # spine: counter-rotation while walking, lean when running or crouching, sway when idle
    sway = np.sin(2 * np.pi * 0.25 * t * jitter[4])
    for name, share in (("spine1", 0.4), ("spine2", 0.3), ("spine3", 0.3)):
        e[:, J[name], 0] = share * (0.4 * run + 0.5 * crouch)
        e[:, J[name], 1] = -share * 1.4 * yaw_osc
        e[:, J[name], 2] = share * 0.08 * idle * sway
    look = np.sin(2 * np.pi * 0.13 * t * jitter[5] + 1.0)
    e[:, J["neck"], 1] = 0.35 * (idle + gest) * look
    e[:, J["head"], 0] = -0.1 * crouch + 0.05 * idle * sway

    # gesture: one arm raised and waving
    side = "left" if gesture_side == 0 else "right"
    sgn = 1.0 if side == "left" else -1.0
    wave = np.sin(2 * np.pi * 1.6 * t)
    sh = J[f"{side}_shoulder"]
    e[:, sh, 2] = (1 - gest) * e[:, sh, 2] + gest * sgn * 0.9
    e[:, sh, 0] = (1 - gest) * e[:, sh, 0] + gest * -0.3
    el = J[f"{side}_elbow"]
    e[:, el, 1] = (1 - gest) * e[:, el, 1] + gest * -sgn * (1.4 + 0.35 * wave)
    e[:, J[f"{side}_wrist"], 2] = gest * 0.3 * wave * sgn
    return clip_to_limits(e), root_pitch, yaw_osc


def _yaw_pitch_quat(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """q = Ry(yaw) · Rx(pitch), xyzw (T,4)."""
    from scipy.spatial.transform import Rotation

    yaw, pitch = np.broadcast_arrays(np.asarray(yaw, float), np.asarray(pitch, float))
    R = Rotation.from_euler("y", yaw[:, None]) * Rotation.from_euler("x", pitch[:, None])
    return R.as_quat()


def generate_person(
    model: BodyModel,
    n_frames: int,
    rng: np.random.Generator,
    start_xz: np.ndarray,
    home_radius: float = 3.0,
    betas: np.ndarray | None = None,
    script: list[tuple[str, int]] | None = None,
) -> PersonMotion:
    """Generate one person's motion, starting at ``start_xz`` (2,) and wandering around it."""
    t = np.arange(n_frames) / FPS
    script = script or _script(rng, n_frames)
    curves = _activity_curves(script, n_frames)
    walk = curves["walk"] + curves["run"]
    freq = walk * (0.9 + 0.5 * curves["run"]) * rng.uniform(0.92, 1.08)  # strides per second
    phase = np.cumsum(freq) / FPS + rng.uniform()
    euler, root_pitch, yaw_osc = _posture(curves, phase, t, rng, gesture_side=int(rng.integers(2)))
    theta = euler_to_quat(euler)
    betas = rng.normal(0, 0.8, 10).clip(-2.5, 2.5) if betas is None else betas

    soles = _body_frame_soles(model, betas, theta, _yaw_pitch_quat(yaw_osc, root_pitch))
    r, contact, headings = _walk(soles, walk, phase, start_xz, home_radius, rng)
    q_WH = _yaw_pitch_quat(headings + yaw_osc, root_pitch)
    return PersonMotion(
        betas=np.asarray(betas, dtype=np.float64),
        theta=theta,
        q_WH=q_WH,
        r_WH=r,
        contact=contact,
        activity=[str(a) for a in curves["labels"]],
    )


def _body_frame_soles(model: BodyModel, betas: np.ndarray, theta: np.ndarray, q_body: np.ndarray) -> dict[str, np.ndarray]:
    """Each foot's sole points (T,3,3) in the body frame: FK with the root at the origin, only
    the heading about Y missing."""
    n_frames = len(theta)
    st = BodyState(
        betas=torch.as_tensor(np.broadcast_to(betas, (n_frames, 10)).copy()),
        theta=torch.as_tensor(theta),
        r_CH=torch.zeros(n_frames, 3, dtype=torch.float64),
        q_CH=torch.as_tensor(q_body),
    )
    with torch.inference_mode():
        j45 = joints45(model, pose_chain(model, st)).numpy()
    return {k: j45[:, list(v)] for k, v in SOLE.items()}


def _about_y(v: np.ndarray, yaw: float) -> np.ndarray:
    """Body-frame offsets (...,3) rotated about Y by ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = v.copy()
    out[..., 0] = c * v[..., 0] + s * v[..., 2]
    out[..., 2] = -s * v[..., 0] + c * v[..., 2]
    return out


def _walk(soles: dict, walk: np.ndarray, phase: np.ndarray, start_xz: np.ndarray, home_radius: float, rng: np.random.Generator):
    """The root path with foot locking, frame by frame: steer toward random waypoints around
    ``start_xz``, pin the stance foot where it touched down, keep its lowest point at y = 0.
    Returns the root positions (T,3), foot contacts (T,2) and headings (T,)."""
    n_frames = len(walk)
    heading = rng.uniform(-np.pi, np.pi)
    waypoint = start_xz + rng.uniform(-home_radius, home_radius, 2)
    r = np.zeros((n_frames, 3))
    contact = np.zeros((n_frames, 2), dtype=bool)
    headings = np.zeros(n_frames)
    locked = "left"
    anchor = None
    for k in range(n_frames):
        pos = start_xz if k == 0 else r[k - 1, [0, 2]]
        if walk[k] > 0.3:  # steer toward the waypoint, turning at most ~70°/s
            to = waypoint - pos
            if np.linalg.norm(to) < 0.8:
                waypoint = start_xz + rng.uniform(-home_radius, home_radius, 2)
                to = waypoint - pos
            want = np.arctan2(to[0], to[1])
            err = (want - heading + np.pi) % (2 * np.pi) - np.pi
            heading += np.clip(err, -1.2 / FPS, 1.2 / FPS) * walk[k]
        headings[k] = heading
        # stance foot: the one whose hip swings backward (cos < 0); kept when standing
        if walk[k] > 0.02:
            c_left = np.cos(2 * np.pi * phase[k])
            stance = "left" if c_left <= 0 else "right"
        else:
            stance = locked
        sole = {s: _about_y(soles[s][k], heading) for s in SOLE}
        if anchor is None:
            locked = stance
            anchor = np.array([start_xz[0], 0.0, start_xz[1]]) + sole[locked].mean(0) * [1, 0, 1]
        elif stance != locked:
            # touchdown: the new stance foot is pinned where it was on the previous frame
            locked = stance
            anchor = r[k - 1] + _about_y(soles[locked][k - 1], headings[k - 1]).mean(0)
            anchor[1] = 0.0
        # root from the locked foot: its sole centre stays at the anchor, its lowest point at y = 0
        root = anchor - sole[locked].mean(0)
        root[1] = -sole[locked][:, 1].min()
        r[k] = root
        contact[k, 0 if locked == "left" else 1] = True
        if walk[k] < 0.02:
            contact[k] = True
    return r, contact, headings


def generate_people(
    model: BodyModel, n_people: int, n_frames: int, rng: np.random.Generator, min_distance: float = 0.9
) -> list[PersonMotion]:
    """Several people on non-colliding paths: each wanders around its own home point, and a
    person is re-drawn (up to 30 times) while it comes closer than ``min_distance`` to another.
    Homes lie in a square of ±3 m, grown with the crowd beyond 4 people (a crowd of 8 needs
    room for homes 2.5 m apart)."""
    people: list[PersonMotion] = []
    homes = []
    half = 3.0 * max(1.0, n_people / 4)
    for _person in range(n_people):
        for _attempt in range(30):
            home = rng.uniform(-half, half, 2)
            if any(np.linalg.norm(home - h) < 2.5 for h in homes):
                continue
            p = generate_person(model, n_frames, rng, home, home_radius=1.8)
            if all(np.min(np.linalg.norm((p.r_WH - q.r_WH)[:, [0, 2]], axis=1)) >= min_distance for q in people):
                break
        else:
            raise RuntimeError("could not place people without collisions")
        people.append(p)
        homes.append(home)
    return people
