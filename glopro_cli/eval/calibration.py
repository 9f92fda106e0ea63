"""Is the uncertainty honest? The reliability of the posteriors' covariances: for each nominal
level p, the fraction of errors inside the p-region of the predicted Gaussian (χ² under the χ²
quantile), for the 45 propagated 3D joints and for the root position, on observed and on
unobserved (motion-only) frames separately; and the ProHMR-style reference of the same model,
whose joint covariance is estimated from 4,096 sampled and skinned states instead of propagated.

Shapes: T frames, 45 joints; errors in metres, χ² unitless. The pure functions come first
(:func:`coverage_curve`, :func:`reliability`); the functions that skin states wire the body model
to them. Where the tracker gives the root position a full covariance (the world root filter's
``root_cov``), it replaces the diagonal one: the root position enters every joint with the
identity Jacobian, so a joint's covariance is the propagated one with ``diag(σ²_r)`` swapped for
``root_cov`` (exactly, for the sampled estimate too).
"""

from __future__ import annotations

import numpy as np
import torch

from ..body.lbs import joints45, pose_chain
from ..body.model import BodyModel
from ..body.propagation import joints45_points, monte_carlo, propagate_points
from ..body.state import BodyState
from ..models.calibration import full_root_cov
from ..models.gaussian import BodyGaussian
from . import metrics as M

# the reliability diagram's nominal levels (10 ... 90 %, then the tail)
RELIABILITY_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
SAMPLES = 4096  # ProHMR's sample count
# sampling costs ~0.17 s per frame (4,096 skinned states): per person track, this many observed
# and this many unobserved frames, evenly spaced, get the sampled estimate
SAMPLED_FRAMES_PER_REGIME = 8
REGIMES = ("observed", "unobserved")


def coverage_curve(chi2: np.ndarray, dof: int = 3, levels=RELIABILITY_LEVELS) -> np.ndarray:
    """Empirical coverage (L,) of χ² values (any shape) at each nominal level: the fraction under
    the χ²_dof quantile of the level. NaN where there are no values."""
    x = np.asarray(chi2, np.float64).ravel()
    x = x[np.isfinite(x)]
    if not x.size:
        return np.full(len(levels), np.nan)
    return np.array([M.chi2_coverage(x, dof, (lvl,))[lvl] for lvl in levels])


def reliability(chi2: np.ndarray, observed: np.ndarray, dof: int = 3, levels=RELIABILITY_LEVELS) -> dict[str, np.ndarray]:
    """Coverage curves (L,) of per-frame χ² values (T,) or (T,P) over the frames where the person
    was ``observed`` (T,) bool and over the others: {"observed": …, "unobserved": …}."""
    observed = np.asarray(observed, bool)
    return {"observed": coverage_curve(chi2[observed], dof, levels), "unobserved": coverage_curve(chi2[~observed], dof, levels)}


def level_name(level: float) -> str:
    """0.95 -> "95" (the column suffix of a level)."""
    return f"{round(level * 100):d}"


def _with_pd(cov: np.ndarray) -> np.ndarray:
    return cov + 1e-10 * np.eye(3)


def root_swap(g: BodyGaussian, root_cov) -> np.ndarray:
    """What to add (T,1,3,3) to every joint's covariance propagated from the diagonal Σ to give
    the root position the full covariance ``root_cov`` (T,3,3) (None: nothing)."""
    lv = g.logvar.double()
    full = full_root_cov(lv, None if root_cov is None else torch.as_tensor(root_cov, dtype=torch.float64))
    return (full - full_root_cov(lv)).numpy()[:, None]


def joint_chi2(body: BodyModel, g: BodyGaussian, gt: BodyState, gt_body: BodyModel | None = None, root_cov=None) -> np.ndarray:
    """Per-joint χ² (T,45) of the GT joints under the propagated joint Gaussians of ``g`` (paper
    Eq. 6-7, camera frame: χ² does not depend on the frame). ``gt_body`` skins the GT;
    ``root_cov`` (T,3,3): the root position's full covariance (NaN rows: the diagonal one)."""
    gt_body = gt_body or body
    with torch.inference_mode():
        chain = pose_chain(body, g.mean.map(lambda a: a.float()))
        mean, cov = propagate_points(body, chain, joints45_points(body, chain), g.var.float())
        gt45 = joints45(gt_body, pose_chain(gt_body, gt.map(lambda a: a.float())))
    err = gt45.double().numpy() - mean.double().numpy()
    return M.chi2_values(err, _with_pd(cov.double().numpy() + root_swap(g, root_cov)))


def root_chi2(g: BodyGaussian, gt: BodyState, root_cov=None) -> np.ndarray:
    """χ² (T,) of the GT root position under the posterior's root Gaussian (in C; the same
    value in W, where the covariance is R Σ_r Rᵀ): full where ``root_cov`` has it, else diagonal."""
    err = (gt.r_CH.double() - g.mean.r_CH.double()).numpy()
    cov = full_root_cov(g.logvar.double(), None if root_cov is None else torch.as_tensor(root_cov, dtype=torch.float64))
    return M.chi2_values(err, _with_pd(cov.numpy()))


def sample_frames(observed: np.ndarray, per_regime: int = SAMPLED_FRAMES_PER_REGIME) -> np.ndarray:
    """Row indices (sorted) of up to ``per_regime`` evenly spaced observed rows and as many
    unobserved ones."""
    observed = np.asarray(observed, bool)
    out = []
    for rows in (np.nonzero(observed)[0], np.nonzero(~observed)[0]):
        if len(rows):
            out.append(rows[np.unique(np.linspace(0, len(rows) - 1, min(per_regime, len(rows))).round().astype(int))])
    return np.sort(np.concatenate(out)) if out else np.zeros(0, int)


def sampled_joint_chi2(
    body: BodyModel,
    g: BodyGaussian,
    gt: BodyState,
    rows: np.ndarray,
    n_samples: int = SAMPLES,
    gt_body: BodyModel | None = None,
    seed: int = 0,
    root_cov=None,
) -> np.ndarray:
    """The ProHMR-style estimate at ``rows``: for each, ``n_samples`` states drawn from the
    posterior, skinned, their sample mean and covariance of the 45 joints; the per-joint χ²
    (R,45) of the GT joints under that Gaussian (``root_cov``: as in :func:`joint_chi2`)."""
    gt_body = gt_body or body
    gen = torch.Generator().manual_seed(seed)
    swap = root_swap(g, root_cov)
    out = np.empty((len(rows), 45))
    with torch.inference_mode():
        for i, k in enumerate(rows):
            gk = g.map(lambda a, k=int(k): a[k : k + 1].float())
            mean, cov = monte_carlo(body, gk.mean, gk.var, n_samples, generator=gen)
            gt45 = joints45(gt_body, pose_chain(gt_body, gt.map(lambda a, k=int(k): a[k : k + 1].float())))[0]
            cov = cov.double().numpy() + swap[int(k)]
            out[i] = M.chi2_values(gt45.double().numpy() - mean.double().numpy(), _with_pd(cov))
    return out


def calibration_columns(
    body: BodyModel,
    g: BodyGaussian,
    gt: BodyState,
    observed: np.ndarray,
    gt_body: BodyModel | None = None,
    sampled: bool = True,
    root_cov: np.ndarray | None = None,
) -> dict:
    """The calibration columns of one person track: χ² means and coverage at 50/90/95/99 % of
    the joints (``coverage95``: all frames; ``coverage95_observed``, ``coverage95_unobserved``)
    and of the root (``coverage95_root_observed`` ...), the same for the 4,096-sample estimate
    on a few frames (``coverage95_sampled``, ``sampled_frames``); and, for the plots, the raw
    values (keys starting with ``_``). ``root_cov`` (T,3,3): the root's full covariance."""
    observed = np.asarray(observed, bool)
    chi2 = joint_chi2(body, g, gt, gt_body, root_cov)
    chi2_root = root_chi2(g, gt, root_cov)
    out: dict = {"chi2_mean": float(np.mean(chi2))}
    for name, mask in (("observed", observed), ("unobserved", ~observed)):
        out[f"chi2_mean_{name}"] = float(np.mean(chi2[mask])) if mask.any() else float("nan")
    for suffix, x in (("", chi2), ("_root", chi2_root)):
        split = reliability(x, observed, levels=M.CHI2_LEVELS)
        if not suffix:
            for lvl, v in zip(M.CHI2_LEVELS, coverage_curve(x, levels=M.CHI2_LEVELS)):
                out[f"coverage{level_name(lvl)}"] = float(v)
        for regime in REGIMES:
            for lvl, v in zip(M.CHI2_LEVELS, split[regime]):
                out[f"coverage{level_name(lvl)}{suffix}_{regime}"] = float(v)
    out.update({"_chi2": chi2, "_chi2_root": chi2_root, "_observed": observed})
    if sampled:
        rows = sample_frames(observed)
        chi2_s = sampled_joint_chi2(body, g, gt, rows, gt_body=gt_body, root_cov=root_cov)
        out["sampled_frames"] = int(len(rows))
        out["chi2_mean_sampled"] = float(np.mean(chi2_s)) if len(rows) else float("nan")
        out["coverage95_sampled"] = float(coverage_curve(chi2_s, levels=(0.95,))[0])
        out.update({"_chi2_sampled": chi2_s, "_chi2_sampled_analytic": chi2[rows], "_sampled_observed": observed[rows]})
    return out
