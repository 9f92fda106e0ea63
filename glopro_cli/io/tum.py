"""TUM trajectories: one pose per line, ``timestamp tx ty tz qx qy qz qw`` (T_WC, seconds,
metres, Hamilton xyzw), ``#`` comments. Poses are matched to frames by timestamp and
interpolated (slerp + lerp) inside the trajectory, never extrapolated beyond a tolerance."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GloProError
from .atomic import atomic_path
from .files import read_text

UNIT_TOL = 1e-3


@dataclass
class Trajectory:
    """Timestamps (N,) strictly increasing; T_WC (N,4,4)."""

    timestamps: np.ndarray
    T_WC: np.ndarray

    def __len__(self) -> int:
        return len(self.timestamps)

    def at(self, t: np.ndarray, tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """T_WC (M,4,4) at times ``t`` (M,) and a validity mask (M,): inside the trajectory the
        pose is interpolated (slerp + lerp); within ``tolerance`` seconds outside it the end pose
        is held; beyond that the pose is NaN and invalid."""
        from scipy.spatial.transform import Rotation, Slerp

        t = np.asarray(t, dtype=float)
        ts = self.timestamps
        out = np.full((len(t), 4, 4), np.nan)
        valid = (t >= ts[0] - tolerance) & (t <= ts[-1] + tolerance)
        if len(ts) == 1:
            out[valid] = self.T_WC[0]
            return out, valid
        tc = np.clip(t[valid], ts[0], ts[-1])
        rot = Slerp(ts, Rotation.from_matrix(self.T_WC[:, :3, :3]))(tc)
        pos = np.stack([np.interp(tc, ts, self.T_WC[:, d, 3]) for d in range(3)], 1)
        T = np.zeros((len(tc), 4, 4))
        T[:, :3, :3] = rot.as_matrix()
        T[:, :3, 3] = pos
        T[:, 3, 3] = 1
        out[valid] = T
        return out, valid


def read_tum(path: str | Path) -> Trajectory:
    """Parse a TUM file; every problem is a GloProError naming the file and line."""
    from scipy.spatial.transform import Rotation

    path = Path(path)
    text = read_text(path, "a TUM trajectory")
    ts, poses = [], []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        where = f"line {lineno}"
        if len(parts) != 8:
            raise GloProError(f"expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {len(parts)}", path, where)
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise GloProError("not a number in 'timestamp tx ty tz qx qy qz qw'", path, where) from None
        if not all(math.isfinite(v) for v in vals):
            raise GloProError("NaN or infinite value", path, where)
        q = np.array(vals[4:])
        n = np.linalg.norm(q)
        if abs(n - 1) > UNIT_TOL:
            raise GloProError(f"quaternion qx qy qz qw is not unit (norm {n:.4f})", path, where)
        if ts and vals[0] <= ts[-1]:
            kind = "duplicate" if vals[0] == ts[-1] else "decreasing"
            raise GloProError(f"{kind} timestamp {vals[0]} (timestamps must increase)", path, where)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q / n).as_matrix()
        T[:3, 3] = vals[1:4]
        ts.append(vals[0])
        poses.append(T)
    if not ts:
        raise GloProError("no poses in the trajectory", path)
    return Trajectory(np.array(ts), np.stack(poses))


# TUM timestamps are seconds; recorders often write nanoseconds or microseconds instead. A pose
# every ≤ MAX_POSE_STEP seconds is taken as seconds; a median step that reads as 0.1 ms .. 10 s in
# ns or µs is converted (with a warning); anything else is refused.
MAX_POSE_STEP = 10.0
MIN_POSE_STEP = 1e-4
UNITS = (("nanoseconds", 1e9), ("microseconds", 1e6))


def timestamp_unit(traj: Trajectory, video_duration: float, path: str | Path) -> tuple[str, float]:
    """(unit name, seconds per unit) of the trajectory's timestamps, judged from the median pose
    step and, where ns and µs both fit, from which makes the trajectory last about as long as
    the video (``video_duration`` s). Raises GloProError when no unit is plausible."""
    if len(traj) < 2:
        return "seconds", 1.0
    step = float(np.median(np.diff(traj.timestamps)))
    if step <= MAX_POSE_STEP:
        return "seconds", 1.0
    span = float(traj.timestamps[-1] - traj.timestamps[0])
    fits = [(name, div) for name, div in UNITS if MIN_POSE_STEP <= step / div <= MAX_POSE_STEP]
    if not fits:
        raise GloProError(
            f"timestamps are {step:.6g} apart (median): not seconds, nanoseconds or microseconds "
            f"for a {video_duration:.3g} s video (expected a pose every {MIN_POSE_STEP:g} .. {MAX_POSE_STEP:g} s)",
            path,
        )
    name, div = min(fits, key=lambda f: abs(math.log10(max(span / f[1], 1e-9) / max(video_duration, 1e-9))))
    return name, 1.0 / div


def write_tum(path: str | Path, timestamps: np.ndarray, T_WC: np.ndarray, comment: str = "") -> None:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(T_WC[:, :3, :3]).as_quat()
    lines = [f"# {comment}"] if comment else []
    lines.append("# timestamp tx ty tz qx qy qz qw (T_WC: camera pose in the world)")
    for t, T, qq in zip(timestamps, T_WC, q):
        lines.append(" ".join(f"{v:.9f}" for v in (t, *T[:3, 3], *qq)))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
