"""Metrics as pure functions of arrays (numpy) and masks; no model or dataset code here.

Conventions: T frames, J joints, positions in metres in; errors in millimetres out unless a
name says otherwise. ``mask`` (T,) selects the frames that count.
"""

from __future__ import annotations

import numpy as np

CHI2_LEVELS = (0.5, 0.9, 0.95, 0.99)


def _masked_mean(x: np.ndarray, mask: np.ndarray | None) -> float:
    if mask is not None:
        x = x[mask]
    return float(np.mean(x)) if x.size else float("nan")


def mpjpe(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean per-joint position error, no alignment (G-MPJPE in the world frame; G-PVE when the
    points are vertices). pred, gt (T,J,3) m -> mm."""
    return 1000 * _masked_mean(np.linalg.norm(pred - gt, axis=-1).mean(-1), mask)


def procrustes(X: np.ndarray, Y: np.ndarray, scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Scale s, rotation R, translation t minimising ‖s R X + t − Y‖ for point sets (J,3)
    (Umeyama; ``scale=False``: a rigid fit, s = 1)."""
    mx, my = X.mean(0), Y.mean(0)
    Xc, Yc = X - mx, Y - my
    U, S, Vt = np.linalg.svd(Yc.T @ Xc)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / max((Xc**2).sum(), 1e-12)) if scale else 1.0
    return s, R, my - s * R @ mx


def similarity_procrustes(X: np.ndarray, Y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity fit of :func:`procrustes`."""
    return procrustes(X, Y, scale=True)


def pa_mpjpe(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Per-frame similarity Procrustes on pelvis-centred joints, then MPJPE. (T,J,3) -> mm."""
    err = np.empty(len(pred))
    for k in range(len(pred)):
        X, Y = pred[k] - pred[k, :1], gt[k] - gt[k, :1]
        s, R, t = similarity_procrustes(X, Y)
        err[k] = np.linalg.norm(s * X @ R.T + t - Y, axis=-1).mean()
    return 1000 * _masked_mean(err, mask)


def accel_error(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """G-Accel: mean ‖Δ²p̂ − Δ²p‖ per joint in mm/frame² (second differences over consecutive
    frames; a frame counts when it and its two neighbours are in the mask). (T,J,3)."""
    if len(pred) < 3:
        return float("nan")
    a = pred[2:] - 2 * pred[1:-1] + pred[:-2]
    b = gt[2:] - 2 * gt[1:-1] + gt[:-2]
    m = None if mask is None else (mask[2:] & mask[1:-1] & mask[:-2])
    return 1000 * _masked_mean(np.linalg.norm(a - b, axis=-1).mean(-1), m)


def chunked_world_mpjpe(pred: np.ndarray, gt: np.ndarray, chunk: int = 100, fit_frames: int | None = 2) -> float:
    """W-MPJPE100 (``fit_frames=2``: similarity fit on each chunk's first 2 frames) or
    WA-MPJPE100 (``fit_frames=None``: fit on the whole chunk), as in WHAM/GVHMR. (T,J,3) -> mm."""
    errs = []
    for s0 in range(0, len(pred), chunk):
        P, G = pred[s0 : s0 + chunk], gt[s0 : s0 + chunk]
        if len(P) < 2:
            continue
        n = len(P) if fit_frames is None else min(fit_frames, len(P))
        s, R, t = similarity_procrustes(P[:n].reshape(-1, 3), G[:n].reshape(-1, 3))
        aligned = s * P @ R.T + t
        errs.append(np.linalg.norm(aligned - G, axis=-1).mean(-1))
    return 1000 * float(np.concatenate(errs).mean()) if errs else float("nan")


def rte(pred_root: np.ndarray, gt_root: np.ndarray) -> float:
    """Root translation error in % of the GT path length, after a rigid (rotation + translation)
    fit of the whole trajectory. (T,3)."""
    _, R, t = procrustes(pred_root, gt_root, scale=False)
    aligned = pred_root @ R.T + t
    length = np.linalg.norm(np.diff(gt_root, axis=0), axis=-1).sum()
    return float(100 * np.linalg.norm(aligned - gt_root, axis=-1).mean() / max(length, 1e-9))


def jitter(pred: np.ndarray, fps: float = 30.0) -> float:
    """Mean norm of the third difference × fps³ / 10 (GVHMR's unit, 10 m/s³). (T,J,3)."""
    if len(pred) < 4:
        return float("nan")
    d3 = pred[3:] - 3 * pred[2:-1] + 3 * pred[1:-2] - pred[:-3]
    return float(np.linalg.norm(d3, axis=-1).mean() * fps**3 / 10)


def foot_sliding(pred_feet: np.ndarray, gt_feet: np.ndarray, speed_thresh: float = 0.01) -> float:
    """Mean displacement (mm/frame) of predicted foot points (toes, heels) over frames where the
    GT point is in contact (moves < ``speed_thresh`` m/frame). (T,F,3)."""
    gt_speed = np.linalg.norm(np.diff(gt_feet, axis=0), axis=-1)
    contact = gt_speed < speed_thresh
    disp = np.linalg.norm(np.diff(pred_feet, axis=0), axis=-1)
    return 1000 * float(disp[contact].mean()) if contact.any() else float("nan")


def chi2_values(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Per-point χ² = eᵀ Σ⁻¹ e: err (…,3), cov (…,3,3) -> (…)."""
    sol = np.linalg.solve(cov, err[..., None])[..., 0]
    return (err * sol).sum(-1)


def chi2_coverage(chi2: np.ndarray, dof: int = 3, levels=CHI2_LEVELS) -> dict[float, float]:
    """Empirical fraction of χ² values under the χ²_dof quantile of each nominal level."""
    from scipy.stats import chi2 as chi2_dist

    x = np.asarray(chi2).ravel()
    return {lvl: float((x <= chi2_dist.ppf(lvl, dof)).mean()) for lvl in levels}


def gaussian_nll(err: np.ndarray, var: np.ndarray) -> float:
    """Mean NLL of a diagonal Gaussian: err, var (N,D) -> 0.5 Σ (e²/σ² + log 2πσ²) per row."""
    return float(np.mean(0.5 * (err**2 / var + np.log(2 * np.pi * var)).sum(-1)))
