"""The ground that tracked people share, estimated causally in W from their bodies (beyond the
paper; DESIGN.md §8), or given by the user (``--ground PLANE``: a robot knows its camera height).

People stand upright on the floor. From every observed person and frame the estimator keeps the
body's up axis (the root orientation's y axis in W) and its lowest foot point (toe or heel).

- The normal is the robust mean of the up axes (it needs no known world convention and is well
  posed from one person walking a straight line, where a plane fit to the feet is not); once the
  foot points spread over an area, a plane fitted to them refines it.
- The offset along the normal is the median of the foot heights, so people on stairs or a
  misplaced body are outvoted; its σ comes from their spread (MAD) and their number, counting
  ``correlated_points`` of them as one sample (a person's feet err together over its track).
- Cameras are held level (a phone, a tripod, a robot's head): the image rows, the camera's x
  axis, lie in the floor's plane to within the roll ``camera_roll_sigma_deg``. The normal is
  moved towards the directions perpendicular to every camera x axis seen so far (a maximum a
  posteriori step, :meth:`GroundEstimator._level`): one still camera fixes the tilt about its
  viewing direction, a camera that turned fixes both. Cameras that are not level (their x
  axes further than three σ from the people's up axes' plane, a rolled mount) are not used.
- The normal's σ (the up axes' spread, at least ``min_normal_sigma_deg``) makes the plane less
  sure of its height far from the feet's centre (:meth:`Plane.sigma_at`): a normal 3° off is
  0.4 m off at 8 m. With level cameras the σ is per direction (``Plane.normal_cov``): tight
  about the directions their rows fix, the bodies' σ about the others, so the floor's height
  stays sure farther from the feet where the cameras know its tilt.

- A trajectory whose world frame is gravity-aligned (visual-inertial odometry, a robot's map)
  knows the normal: ``--ground up:AXIS`` (:class:`KnownUp`) takes it, with the σ
  ``up_sigma_deg``, and estimates only the height from the feet.

The plane is ready after ``min_points`` foot points. It is used by the world root filter
(``models.root_filter``) as a measurement of each person's feet.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import GloProError


@dataclass
class Plane:
    """Points x with ``normal · x = offset`` (normal a unit vector, float64 tensors); ``sigma``
    the 1-σ of the offset in m at ``centre`` (a point (3,) where the plane was measured, None for
    a given plane), and ``normal_sigma`` the 1-σ of the normal's direction in radians: an
    estimated plane is less sure of its height far from where the feet were. ``normal_cov``
    (3,3), where not None, is that σ per direction (the normal's error on its tangent plane, in
    rad²) and takes the place of ``normal_sigma``."""

    normal: torch.Tensor
    offset: float
    sigma: float = 0.0
    centre: torch.Tensor | None = None
    normal_sigma: float = 0.0
    normal_cov: torch.Tensor | None = None

    def shifted(self, origin: np.ndarray) -> Plane:
        """The same plane in coordinates relative to ``origin`` (x' = x − origin)."""
        o = torch.as_tensor(origin, dtype=torch.float64)
        centre = None if self.centre is None else self.centre - o
        return Plane(
            self.normal, self.offset - float(self.normal.double() @ o), self.sigma, centre, self.normal_sigma, self.normal_cov
        )

    def sigma_at(self, points: torch.Tensor) -> torch.Tensor:
        """The 1-σ (B,) of the plane's height under the points (B,3): the offset's σ, grown by
        the normal's σ times the distance along the plane from its centre."""
        var = torch.full(points.shape[:1], self.sigma**2, dtype=points.dtype)
        if self.centre is not None and (self.normal_sigma > 0 or self.normal_cov is not None):
            n = self.normal.to(points.dtype)
            d = points - self.centre.to(points.dtype)
            along = d - (d @ n)[:, None] * n
            if self.normal_cov is not None:
                var = var + ((along @ self.normal_cov.to(points.dtype)) * along).sum(-1)
            else:
                var = var + (self.normal_sigma**2) * (along * along).sum(-1)
        return var.sqrt()


def parse_plane(text: str) -> Plane:
    """``a,b,c,d`` for the plane a x + b y + c z + d = 0 in the trajectory's world frame, the
    normal pointing up (towards the people), e.g. ``0,1,0,0`` for y-up with the floor at y = 0."""
    try:
        a, b, c, d = (float(v) for v in text.split(","))
    except ValueError:
        raise GloProError(f"--ground: expected auto, off or a,b,c,d (four numbers), got '{text}'") from None
    n = np.array([a, b, c])
    norm = float(np.linalg.norm(n))
    if not math.isfinite(norm) or norm < 1e-9 or not math.isfinite(d):
        raise GloProError(f"--ground: the plane '{text}' has no finite normal (a,b,c must not all be 0)")
    return Plane(torch.as_tensor(n / norm, dtype=torch.float64), -d / norm, 0.0)


@dataclass(frozen=True)
class KnownUp:
    """``--ground up:AXIS``: the trajectory's world frame is gravity-aligned (a visual-inertial
    odometry's, a robot's map) with ``normal`` (3,) up; the floor's height is estimated from the
    people's feet."""

    normal: tuple[float, float, float]

    @property
    def text(self) -> str:
        return "up:" + ",".join(f"{v:g}" for v in self.normal)


_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def parse_up(text: str) -> KnownUp:
    """``x``, ``y``, ``z`` (a ``-`` before any of them for down) or ``a,b,c``: the up direction
    in the trajectory's world frame."""
    t = text.strip().lower()
    if t.lstrip("+-") in _AXES:
        sign = -1.0 if t.startswith("-") else 1.0
        return KnownUp(tuple(sign * v + 0.0 for v in _AXES[t.lstrip("+-")]))
    try:
        n = np.array([float(v) for v in t.split(",")])
    except ValueError:
        n = np.zeros(0)
    norm = float(np.linalg.norm(n)) if n.shape == (3,) else float("nan")
    if not math.isfinite(norm) or norm < 1e-9:
        raise GloProError(f"--ground up:AXIS: expected x, y, z, -x, -y, -z or a,b,c (a non-zero direction), got '{text}'")
    return KnownUp(tuple(float(v) for v in n / norm))


GROUND_MODES = ("auto", "off", "up", "plane")


def ground_mode(ground) -> str:
    """Which of ``GROUND_MODES`` a ``TrackerConfig.ground`` value (``options.parse_ground``) is:
    a variance calibration is fitted for one (``GloPro.calibration_for``)."""
    if isinstance(ground, KnownUp):
        return "up"
    if isinstance(ground, Plane):
        return "plane"
    if ground in ("auto", "off"):
        return ground
    raise ValueError(f"not a --ground value: {ground!r}")


@dataclass
class GroundConfig:
    min_points: int = 15  # foot points before the plane is used
    window: int = 900  # foot points kept (the most recent)
    max_tilt_deg: float = 25.0  # up axes farther than this from their mean are outliers
    spread_for_fit: float = 0.5  # m: the 2nd principal spread of the feet above which a plane is fitted
    sigma_floor: float = 0.01  # m
    # a person's feet err together over many frames (the depth bias of its track): the plane's
    # σ counts one independent sample per this many foot points, not one per point
    correlated_points: int = 30
    # the least 1-σ of the estimated normal: the body axes it comes from lean (gait, the image
    # model's orientation bias) the same way frame after frame. Chosen on validation (1° to 8°,
    # weights/README.md); with 1° a person 9 m away ran off by +2.3 m along the ray
    min_normal_sigma_deg: float = 8.0
    # the world's up direction when the trajectory's frame is gravity-aligned (a visual-inertial
    # odometry's, a robot's map): the plane's normal is then known, to ``up_sigma_deg``, and only
    # its height is estimated from the people's feet. None: estimated from their bodies.
    up: tuple[float, float, float] | None = None
    # the given normal's 1-σ. Validation (val_000-023, `glopro eval --variant full`, G-MPJPE /
    # joints' observed 95 % coverage): estimated normal 332.7 / 0.920; given, 0° 321.8 / 0.850,
    # 1° 319.5 / 0.872
    up_sigma_deg: float = 1.0
    # the 1-σ roll of a camera held level (its x axis in the floor's plane; 0: not used), a
    # prior for hand-held and mounted cameras. Validation (`glopro eval --variant full`, G-MPJPE,
    # val_000-023 / valb_000-023 of seeds 2000 / 2001): not used 332.7 / 318.4; 3° 307.3 / 309.4;
    # 5° 311.8 / 310.3. The rows in the normal's direction only, without the per-direction σ
    # (``Plane.normal_cov``): 3° 324.9 on val_000-023, no gain on valb_000-015 (339.8 vs 339.5)
    camera_roll_sigma_deg: float = 3.0
    # the least σ of the normal in a direction the cameras fix, a guard: the 3° roll and the
    # bodies' 8° give 2.8° at least (1° and 2° give the same validation figures)
    min_camera_normal_sigma_deg: float = 1.0


class GroundEstimator:
    def __init__(self, cfg: GroundConfig | None = None):
        self.cfg = cfg or GroundConfig()
        self.ups: deque = deque(maxlen=self.cfg.window)
        self.feet: deque = deque(maxlen=self.cfg.window)
        self.cam_x: deque = deque(maxlen=self.cfg.window)
        self.plane: Plane | None = None

    def add_camera(self, R_WC: np.ndarray) -> None:
        """The camera's orientation (3,3) in W at a frame: its x axis is level (not kept where
        the normal is known)."""
        x = np.asarray(R_WC, np.float64)[:3, 0]
        norm = float(np.linalg.norm(x))
        if self.cfg.up is None and np.isfinite(norm) and norm > 0.5:
            self.cam_x.append(x / norm)

    def add(self, up_W: np.ndarray, foot_W: np.ndarray) -> None:
        """Observations of persons this frame: up axes (P,3) and lowest foot points (P,3) in W."""
        for u, f in zip(np.asarray(up_W, np.float64), np.asarray(foot_W, np.float64)):
            if np.isfinite(u).all() and np.isfinite(f).all():
                self.ups.append(u / max(np.linalg.norm(u), 1e-9))
                self.feet.append(f)
        if len(self.feet) >= self.cfg.min_points:
            self.plane = self._fit()

    def _fit(self) -> Plane:
        U, F = np.array(self.ups), np.array(self.feet)
        known = self.cfg.up is not None
        S = self._camera_moment()
        if known:
            n = np.asarray(self.cfg.up, np.float64)
            n = n / np.linalg.norm(n)
        else:
            n = U.mean(0)
            n /= np.linalg.norm(n)
            for _ in range(2):  # drop tilted outliers (a bending or fallen body) and re-average
                keep = U @ n > math.cos(math.radians(self.cfg.max_tilt_deg))
                if keep.sum() >= 3:
                    n = U[keep].mean(0)
                    n /= np.linalg.norm(n)
        if not known:
            n = self._level(n, S)
        h = F @ n
        med = np.median(h)
        mad = 1.4826 * np.median(np.abs(h - med))
        inl = np.abs(h - med) <= max(3 * mad, 0.05)
        if inl.sum() >= 10 and not known:
            C = F[inl] - F[inl].mean(0)
            w, V = np.linalg.eigh(C.T @ C / inl.sum())
            fit = V[:, 0] * np.sign(V[:, 0] @ n)
            if math.sqrt(max(w[1], 0)) > self.cfg.spread_for_fit and fit @ n > math.cos(math.radians(15)):
                n = self._level(fit, S)
                h = F @ n
                med = np.median(h[inl])
                mad = 1.4826 * np.median(np.abs(h[inl] - med))
        n_eff = max(int(inl.sum()) / self.cfg.correlated_points, 1.0)
        sigma = max(mad / math.sqrt(n_eff), self.cfg.sigma_floor)
        if known:
            normal_sigma = math.radians(self.cfg.up_sigma_deg)
        else:  # the up axes' angular spread about the normal, over the independent samples
            spread = math.sqrt(max(float(np.mean(1.0 - (U @ n) ** 2)), 0.0))
            normal_sigma = max(spread / math.sqrt(n_eff), math.radians(self.cfg.min_normal_sigma_deg))
        centre = F[inl].mean(0)
        centre = centre - (centre @ n - med) * n  # onto the plane
        cov = None if known else self._normal_cov(n, normal_sigma, S)
        return Plane(
            torch.as_tensor(n, dtype=torch.float64),
            float(med),
            float(sigma),
            torch.as_tensor(centre, dtype=torch.float64),
            float(normal_sigma),
            None if cov is None else torch.as_tensor(cov, dtype=torch.float64),
        )

    def _camera_moment(self) -> np.ndarray | None:
        """S = mean(x xᵀ) (3,3) over the cameras' x axes seen so far (so nᵀ S n = mean((xᵀn)²)),
        once per fit; None without cameras or with the roll prior off."""
        if not self.cam_x or self.cfg.camera_roll_sigma_deg <= 0:
            return None
        X = np.array(self.cam_x)
        return X.T @ X / len(X)

    def _camera_form(self, n: np.ndarray, S: np.ndarray | None) -> np.ndarray | None:
        """The level cameras' evidence on a normal n' as the quadratic form (3,3) of
        mean((xᵀn')²) / σ_roll², from their moment ``S`` (:meth:`_camera_moment`); None without
        it, or where the cameras are not level: their x axes' RMS angle to the plane
        perpendicular to ``n`` beyond three σ_roll (a rolled mount: its rows say nothing about
        the floor)."""
        if S is None:
            return None
        roll = math.radians(self.cfg.camera_roll_sigma_deg)
        if math.sqrt(max(float(n @ S @ n), 0.0)) > math.sin(3 * roll):
            return None
        return S / roll**2

    def _level(self, n: np.ndarray, S: np.ndarray | None) -> np.ndarray:
        """The normal ``n`` (from the bodies or their feet) with the level cameras' evidence:
        the unit vector n' minimising |n' − n|² / σ_n² + mean((xᵀn')²) / σ_roll² (σ_n:
        ``min_normal_sigma_deg``), the least eigenvector of the sum of the two quadratic forms;
        ``n`` itself where the cameras are not used (:meth:`_camera_form`)."""
        M = self._camera_form(n, S)
        if M is None:
            return n
        A = M + (np.eye(3) - np.outer(n, n)) / math.radians(self.cfg.min_normal_sigma_deg) ** 2
        out = np.linalg.eigh(A)[1][:, 0]
        return out * np.sign(out @ n)

    def _normal_cov(self, n: np.ndarray, sigma_n: float, S: np.ndarray | None) -> np.ndarray | None:
        """The covariance (3,3) of the normal's error on its tangent plane, with the bodies' σ
        ``sigma_n`` and the level cameras' evidence: the inverse of the MAP objective's
        curvature on the unit sphere at ``n``, each direction's σ at least
        ``min_camera_normal_sigma_deg``. None where the cameras are not used."""
        M = self._camera_form(n, S)
        if M is None:
            return None
        A = M + (np.eye(3) - np.outer(n, n)) / sigma_n**2
        t = np.linalg.svd(np.eye(3) - np.outer(n, n))[0][:, :2]  # the tangent plane's basis
        w, V = np.linalg.eigh(t.T @ A @ t - float(n @ A @ n) * np.eye(2))
        var = np.maximum(1.0 / np.maximum(w, 1e-12), math.radians(self.cfg.min_camera_normal_sigma_deg) ** 2)
        return t @ (V * var) @ V.T @ t.T

    def state_dict(self) -> dict:
        return {
            "ups": torch.as_tensor(np.array(self.ups).reshape(-1, 3)),
            "feet": torch.as_tensor(np.array(self.feet).reshape(-1, 3)),
            "cam_x": torch.as_tensor(np.array(self.cam_x).reshape(-1, 3)),
        }

    def load_state_dict(self, d: dict) -> None:
        self.ups.clear()
        self.feet.clear()
        self.cam_x.clear()
        self.cam_x.extend(d.get("cam_x", torch.zeros(0, 3)).numpy())
        self.add(d["ups"].numpy(), d["feet"].numpy())
