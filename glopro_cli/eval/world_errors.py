"""Where the world error comes from: the root error split along the viewing ray and across it,
the feet's height against the true ground, and two reference predictors over the frames a
person is unseen (holding still, constant velocity in W). Pure functions of arrays (numpy).

Conventions: T frames; positions in metres in, errors in millimetres out. Camera-frame roots
(T,3) give the viewing ray (the GT root's direction from the camera centre); world-frame joints
(T,J,3) give the references.
"""

from __future__ import annotations

import numpy as np

DISTANCE_BINS = ((0.0, 3.0, "<3m"), (3.0, 6.0, "3-6m"), (6.0, np.inf, ">6m"))
# frames since the last observation (30 frames/s): up to 0.5 s, 0.5-1 s, 1-2 s, more
GAP_BINS = ((1, 15, "<=0.5s"), (16, 30, "0.5-1s"), (31, 60, "1-2s"), (61, 10**9, ">2s"))
CV_HISTORY = 4  # posteriors the constant-velocity reference reads its velocity from (the filter's M)


def ray_split(pred_root_C: np.ndarray, gt_root_C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Root errors (T,) in m: signed along the GT viewing ray (positive: too far), lateral
    (across it), and the GT distance from the camera centre."""
    dist = np.linalg.norm(gt_root_C, axis=-1)
    u = gt_root_C / np.maximum(dist, 1e-9)[:, None]
    e = pred_root_C - gt_root_C
    along = (e * u).sum(-1)
    lateral = np.linalg.norm(e - along[:, None] * u, axis=-1)
    return along, lateral, dist


def depth_columns(pred_root_C: np.ndarray, gt_root_C: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Along-ray (signed mean, mean absolute; mm and % of distance) and lateral errors over the
    frames of ``mask``, overall and per distance bin (columns named ``..._<bin>``)."""
    along, lateral, dist = ray_split(pred_root_C, gt_root_C)
    out: dict[str, float] = {}
    bins = [(mask, "")] + [((dist >= lo) & (dist < hi) & mask, f"_{name}") for lo, hi, name in DISTANCE_BINS]
    for m, suffix in bins:
        n = int(m.sum())
        if suffix:
            out[f"frames{suffix}"] = n
        nan = float("nan")
        out[f"along_ray_mm{suffix}"] = 1000 * float(along[m].mean()) if n else nan
        out[f"along_ray_abs_mm{suffix}"] = 1000 * float(np.abs(along[m]).mean()) if n else nan
        out[f"along_ray_pct{suffix}"] = 100 * float((along[m] / dist[m]).mean()) if n else nan
        out[f"lateral_mm{suffix}"] = 1000 * float(lateral[m].mean()) if n else nan
    return out


def up_axis(gt_joints_W: np.ndarray, pelvis: int = 0, neck: int = 12) -> np.ndarray:
    """The mean direction pelvis -> neck of the GT body in W (3,): the up direction of a person
    who stands on the ground, without knowing the world frame's convention."""
    d = (gt_joints_W[:, neck] - gt_joints_W[:, pelvis]).mean(0)
    return d / max(float(np.linalg.norm(d)), 1e-9)


def feet_height(pred_feet_W: np.ndarray, gt_feet_W: np.ndarray, up: np.ndarray, speed_thresh: float = 0.01) -> float:
    """Mean height (mm) of the predicted foot points above the true ground on stance frames:
    for each GT foot point in contact (moving < ``speed_thresh`` m/frame, the same rule as foot
    sliding), the predicted point's offset from it along ``up``. (T,F,3)."""
    speed = np.linalg.norm(np.diff(gt_feet_W, axis=0), axis=-1)
    contact = np.concatenate([speed[:1], speed]) < speed_thresh
    h = ((pred_feet_W - gt_feet_W) @ up)[contact]
    return 1000 * float(h.mean()) if h.size else float("nan")


def frames_since_observed(observed: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(T,) frames since the last observed frame of the same run of estimates (0 on observed
    frames, -1 where no observed frame precedes in the run). ``frames`` (T,) the frame numbers
    of the rows: a jump in them (frames without an estimate) ends a run."""
    out = np.full(len(observed), -1)
    last = None
    for k in range(len(observed)):
        if k and frames[k] != frames[k - 1] + 1:
            last = None
        if observed[k]:
            last, out[k] = k, 0
        elif last is not None:
            out[k] = frames[k] - frames[last]
    return out


def reference_predictions(pred_W: np.ndarray, observed: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two references at every unobserved row (NaN elsewhere), from the model's own
    posteriors before the gap: *still* holds the last observed posterior's joints in W;
    *constant velocity* moves them on with the root's mean velocity over the last
    ``CV_HISTORY`` posteriors up to it (of the same run). pred_W (T,J,3) world joints,
    observed (T,), frames (T,) frame numbers."""
    since = frames_since_observed(observed, frames)
    run = np.cumsum(np.r_[True, np.diff(frames) != 1])  # a run of consecutive estimates
    still = np.full_like(pred_W, np.nan)
    cv = np.full_like(pred_W, np.nan)
    k0 = -1
    for k in range(len(since)):
        if since[k] == 0:
            k0 = k
        if since[k] <= 0:
            continue
        first = k0
        while first > k0 - (CV_HISTORY - 1) and first > 0 and run[first - 1] == run[k0]:
            first -= 1
        v = (pred_W[k0, 0] - pred_W[first, 0]) / max(frames[k0] - frames[first], 1)
        still[k] = pred_W[k0]
        cv[k] = pred_W[k0] + since[k] * v
    return still, cv


def gap_columns(pred_W: np.ndarray, gt_W: np.ndarray, observed: np.ndarray, frames: np.ndarray) -> dict[str, float]:
    """Unobserved-frame joint error (mm) of the model and of the two references, overall and
    per gap-length bin, and the count of frames in each bin. pred_W, gt_W (T,J,3) world joints
    of the rows with an estimate; observed (T,); frames (T,) their frame numbers."""
    since = frames_since_observed(observed, frames)
    still, cv = reference_predictions(pred_W, observed, frames)
    err = lambda p, m: 1000 * float(np.linalg.norm(p[m] - gt_W[m], axis=-1).mean()) if m.any() else float("nan")  # noqa: E731
    out: dict[str, float] = {}
    unseen = since > 0
    out["G-MPJPE_unobserved_still"] = err(still, unseen)
    out["G-MPJPE_unobserved_constvel"] = err(cv, unseen)
    for lo, hi, name in GAP_BINS:
        m = (since >= lo) & (since <= hi)
        out[f"gap_frames_{name}"] = int(m.sum())
        out[f"gap_model_{name}"] = err(pred_W, m)
        out[f"gap_still_{name}"] = err(still, m)
        out[f"gap_constvel_{name}"] = err(cv, m)
    return out
