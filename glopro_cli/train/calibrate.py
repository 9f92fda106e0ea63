"""`glopro train --stage calibrate`: fit the variance calibration of a trained checkpoint
(``models/calibration.py``) on validation sequences only, never on the test split.

The tracker of `glopro track` runs with the association given (``eval.runner.predict_sequence``)
over the validation split; every posterior it emits is one sample, in the regime of its frames
since the last observation. Per regime the map of each state block's log-variances is chosen so
that the χ²₃ coverage of the 45 propagated 3D joints and of the root position matches the
nominal levels 10 ... 99 %, each gap weighed by how far that level may be off (and, with
a smaller weight, the coverage of each block's own error-state χ², which ties the blocks down
separately). Each block also gets its evidence weight γ (the variance grows with the frames the
filter has observed the person in: the filter's certainty grows faster than its accuracy). A
plain variance scale per block (with the viewing-ray and evidence terms) is tried first; where it
cannot bring both the 50 % and the 95 % joint coverage within tolerance, the slope of the monotone
map is freed too.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..body.lbs import joints45, pose_chain
from ..body.model import BodyModel, load_body_model
from ..body.propagation import joints45_jacobian
from ..body.state import BodyState, ErrSlices
from ..errors import GloProError
from ..eval.calibration import RELIABILITY_LEVELS
from ..models.calibration import (
    BLOCK_SLICES,
    BLOCKS,
    THETA_BLOCKS,
    VarianceCalibration,
    evidence_feature,
    full_root_cov,
    mapped_logvar,
    motion_feature,
    regime_names,
    scaled_root_cov,
)
from ..models.gaussian import BodyGaussian
from ..options import DEFAULT_GROUND

# joint coverage the scale-only fit must reach on validation, else the slope is freed
TOLERANCE = {0.5: 0.03, 0.95: 0.015}
MIN_FRAMES = 60  # a regime with fewer validation frames takes the previous regime's map
FIT_FRAMES = 800  # frames per regime the optimiser sees (a seeded subsample)
STEPS = 200
# how far each level's coverage may be off (0.05 where not given; tighter in the tail, where
# the errors are heavier than a Gaussian's): the objective weighs a level's squared gap by
# (0.05 / that)²
LEVEL_TOLERANCE = {0.5: 0.08, 0.95: 0.015, 0.99: 0.02}
LEVEL_WEIGHTS = tuple((0.05 / LEVEL_TOLERANCE.get(lvl, 0.05)) ** 2 for lvl in RELIABILITY_LEVELS)
# the coverage the fit aims for in the tail, above the level itself: fitted on some validation
# sequences, the map covers the others' errors less well than its own (4-fold cross-validation
# by sequence on 48 validation sequences, aiming at the levels: 95 % coverage 0.919 observed and
# 0.908 unobserved on the held-out folds; see the model card)
AIM = {0.9: 0.925, 0.95: 0.975, 0.99: 0.997}
MAX_SLOPE = 4.0  # the monotone map's slope stays in 1/MAX_SLOPE .. MAX_SLOPE
BLOCK_WEIGHT = 0.1  # weight of each block's own coverage (the 23 θ joints share one) against the joints' and the root's
TAU = 0.05  # width of the smooth step (in log χ²) of the differentiable coverage
DOF = {"betas": 10, "r_x": 1, "r_y": 1, "r_z": 1}  # of each block's own χ² (θ joints, q_CH: 3)


@dataclass
class Samples:
    """The validation posteriors of one regime: logvar (F,85); dxi (F,85) the error state of the
    GT; J (F,45,3,85) the joint Jacobian at the posterior mean; e (F,45,3) GT joints minus the
    propagated means; r (F,3) the root means; R (F,3,3) the root position's full covariance (the
    world root filter's, else the diagonal one); h (F,) the evidence feature of the frames the
    filter had observed the person in (``models.calibration.evidence_feature``); m (F,) the
    motion feature of the person's root speed (``models.calibration.motion_feature``)."""

    logvar: torch.Tensor
    dxi: torch.Tensor
    J: torch.Tensor
    e: torch.Tensor
    r: torch.Tensor
    R: torch.Tensor
    h: torch.Tensor
    m: torch.Tensor

    FIELDS = ("logvar", "dxi", "J", "e", "r", "R", "h", "m")

    def __len__(self) -> int:
        return self.logvar.shape[0]

    def rows(self, idx) -> Samples:
        return Samples(*(getattr(self, f)[idx] for f in self.FIELDS))


def misses_of(observed: np.ndarray) -> np.ndarray:
    """Frames since the last observation (N,) at each frame, as the filter counts them (0 where
    observed)."""
    out = np.zeros(len(observed), np.int64)
    for k in range(len(observed)):
        out[k] = 0 if observed[k] else (out[k - 1] + 1 if k else 1)
    return out


def collect(
    model, body: BodyModel, root: Path, split: str, observations: str, log=print, ground: str = DEFAULT_GROUND
) -> tuple[list, list[str], list[str]]:
    """Run the tracker over ``split`` with ``ground`` (`glopro track --ground`, the mode the map
    is for): per person track the emitted posteriors (uncalibrated),
    the GT states, the misses count, the full root covariances (or None) and the rows'
    observed-frame counts, over the frames with an estimate and a camera pose. Returns
    ([(BodyGaussian, BodyState, misses, root_cov, seen, speed)], the sequence names, each
    track's sequence name)."""
    from ..data.observations import load_observations
    from ..data.sequences import load_tracks, sequence_files
    from ..eval.runner import predict_sequence

    files = sequence_files(root, split)
    if not files:
        raise GloProError(f"no sequences under {root}/sequenceFiles/{split}")
    raw, raw_modes = model.calibration, model.ground_calibrations
    model.calibration, model.ground_calibrations = VarianceCalibration(), {}  # fit on what the network emits
    out, names, of_track = [], [], []
    try:
        for f in files:
            tracks = load_tracks(f, body)
            obs = [load_observations(root, t, observations) for t in tracks]
            log(f"calibrate: tracking {f.stem} ({len(tracks)} persons)")
            for t, pred in zip(tracks, predict_sequence(model, body, tracks, obs, ground=ground)):
                ok = np.isfinite(pred.g.mean.r_CH.numpy()).all(-1) & t.valid.numpy().astype(bool)
                idx = np.nonzero(ok)[0]
                cov = None if pred.root_cov is None else pred.root_cov[idx]
                g, gt = pred.g.map(lambda a, i=idx: a[i]), t.gt_C.map(lambda a, i=idx: a[i])
                out.append((g, gt, misses_of(pred.observed)[idx], cov, pred.seen[idx], pred.speed[idx]))
                of_track.append(f.stem)
            names.append(f.stem)
    finally:
        model.calibration, model.ground_calibrations = raw, raw_modes
    return out, names, of_track


def samples_of(body: BodyModel, g: BodyGaussian, gt: BodyState, root_cov, seen, speed, chunk: int = 256) -> Samples:
    """The fitting tensors (float64 logvar and errors, float32 Jacobians) of posteriors ``g``
    (``root_cov`` (F,3,3) or None: their full root covariances; ``seen`` (F,) their filters'
    observed-frame counts; ``speed`` (F,) the root speeds the tracker measured)."""
    R = full_root_cov(g.logvar.double(), None if root_cov is None else torch.as_tensor(root_cov, dtype=torch.float64))
    h = evidence_feature(torch.as_tensor(seen, dtype=torch.float64))
    m = motion_feature(torch.as_tensor(speed, dtype=torch.float64))
    parts = []
    for s in range(0, g.logvar.shape[0], chunk):
        rows = slice(s, s + chunk)
        gs, ts = g.map(lambda a, r=rows: a[r].double()), gt.map(lambda a, r=rows: a[r].double())
        with torch.inference_mode():
            chain = pose_chain(body, gs.mean.map(lambda a: a.float()))
            J = joints45_jacobian(body, chain)
            mean45 = joints45(body, chain)
            gt45 = joints45(body, pose_chain(body, ts.map(lambda a: a.float())))
        parts.append(
            Samples(
                gs.logvar.clone(),
                ts.boxminus(gs.mean),
                J.clone(),
                (gt45 - mean45).double(),
                gs.mean.r_CH.clone(),
                R[rows],
                h[rows],
                m[rows],
            )
        )
    return Samples(*(torch.cat([getattr(p, f) for p in parts]) for f in Samples.FIELDS))


def chi2_parts(x: Samples, logvar: torch.Tensor) -> dict[str, torch.Tensor]:
    """χ² values under the variances ``exp(logvar)`` (F,85): 'joints' (F,45), 'root' (F,) and each
    block's own (F,) ('betas', 'theta01' ... 'theta23', 'r_x' ..., 'q_CH')."""
    var = logvar.exp()
    R = scaled_root_cov(x.R, x.logvar, logvar)  # the full root covariance under the map
    swap = R - torch.diag_embed(var[:, ErrSlices.r_CH])  # every joint moves with the root
    A = x.J * var.sqrt().float()[:, None, None, :]  # float32: the optimiser's hot loop
    cov = A @ A.transpose(-1, -2) + swap.float()[:, None] + 1e-9 * torch.eye(3)
    e = x.e.float()
    joints = (e * torch.linalg.solve(cov, e[..., None])[..., 0]).sum(-1).double()
    z = x.dxi**2 / var
    er = x.dxi[:, ErrSlices.r_CH]
    root = (er * torch.linalg.solve(R + 1e-12 * torch.eye(3, dtype=R.dtype), er[..., None])[..., 0]).sum(-1)
    out = {"joints": joints, "root": root}
    for name in BLOCKS:
        out[name] = z[:, BLOCK_SLICES[name]].sum(-1)
    return out


@functools.cache
def _quantiles(levels: tuple, dof: int) -> torch.Tensor:
    from scipy.stats import chi2 as chi2_dist

    return torch.tensor([math.log(chi2_dist.ppf(p, dof)) for p in levels], dtype=torch.float64)


def coverage(chi2: torch.Tensor, dof: int, levels=RELIABILITY_LEVELS, smooth: float = 0.0) -> torch.Tensor:
    """Coverage (L,) of χ² values at ``levels``; ``smooth`` > 0: a sigmoid step of that width in
    log χ² (differentiable)."""
    q = _quantiles(tuple(levels), dof)
    lx = chi2.reshape(-1).clamp_min(1e-12).log()[:, None]
    if smooth > 0:
        return torch.sigmoid((q[None] - lx) / smooth).mean(0)
    return (lx <= q[None]).double().mean(0)


def objective(x: Samples, logvar: torch.Tensor, smooth: float = TAU) -> torch.Tensor:
    """Squared coverage gaps at the reliability levels: joints and root (weight 1), the blocks'
    own χ² (``BLOCK_WEIGHT``)."""
    levels = torch.tensor([AIM.get(lvl, lvl) for lvl in RELIABILITY_LEVELS], dtype=torch.float64)
    lw = torch.tensor(LEVEL_WEIGHTS, dtype=torch.float64)
    parts = chi2_parts(x, logvar)
    loss = 0.0
    for name, v in parts.items():
        w = 1.0 if name in ("joints", "root") else BLOCK_WEIGHT / (len(THETA_BLOCKS) if name in THETA_BLOCKS else 1)
        dof = DOF.get(name, 3)  # joints and root: 3
        loss = loss + w * (lw * (coverage(v, dof, smooth=smooth) - levels) ** 2).sum()
    return loss


def initial_offsets(x: Samples) -> tuple[torch.Tensor, torch.Tensor]:
    """Per block the maximum-likelihood log scale, log mean(e²/σ²), and the pivot c, the
    block's median log-variance."""
    a, c = [], []
    for name in BLOCKS:
        sl = BLOCK_SLICES[name]
        a.append(math.log(float((x.dxi[:, sl] ** 2 / x.logvar[:, sl].exp()).mean().clamp_min(1e-12))))
        c.append(float(x.logvar[:, sl].median()))
    return torch.tensor(a, dtype=torch.float64), torch.tensor(c, dtype=torch.float64)


def initial_evidence(x: Samples, h: torch.Tensor | None = None) -> torch.Tensor:
    """Per block a first weight of a feature (``h`` (F,); None: the evidence feature): the
    slope of the maximum-likelihood log scale (log mean e²/σ²) over four quantile bins of it
    (0 where it hardly varies)."""
    h = x.h if h is None else h
    q = torch.quantile(h, torch.tensor([0.25, 0.5, 0.75], dtype=h.dtype))
    bins = torch.bucketize(h, q)
    centres = torch.stack(
        [h[bins == b].mean() if (bins == b).any() else torch.tensor(float("nan"), dtype=h.dtype) for b in range(4)]
    )
    ok = torch.isfinite(centres)
    if ok.sum() < 2 or float(centres[ok].max() - centres[ok].min()) < 0.1:
        return torch.zeros(len(BLOCKS), dtype=torch.float64)
    out = []
    for name in BLOCKS:
        sl = BLOCK_SLICES[name]
        z = (x.dxi[:, sl] ** 2 / x.logvar[:, sl].exp()).mean(-1)
        ls = torch.stack(
            [z[bins == b].mean().clamp_min(1e-12).log() if ok[b] else torch.tensor(0.0, dtype=z.dtype) for b in range(4)]
        )
        c, y = centres[ok].double(), ls[ok].double()
        out.append(float(((c - c.mean()) * (y - y.mean())).sum() / ((c - c.mean()) ** 2).sum()))
    return torch.tensor(out, dtype=torch.float64).clamp(-1.0, 2.0)


def fit_regime(
    x: Samples, free_slope: bool, evidence: bool = True, motion: bool = False, steps: int = STEPS, seed: int = 0
) -> tuple:
    """(offset, slope, pivot) per block, the ray weight k and each block's evidence weight γ
    (``evidence``, else 0) and motion weight μ (``motion``, else 0) minimising
    :func:`objective` on (a subsample of) ``x``."""
    gen = torch.Generator().manual_seed(seed)
    fit = x.rows(torch.randperm(len(x), generator=gen)[:FIT_FRAMES]) if len(x) > FIT_FRAMES else x
    a0, c = initial_offsets(fit)
    zero = torch.zeros(len(BLOCKS), dtype=torch.float64)
    g0 = initial_evidence(fit) if evidence else zero
    m0 = initial_evidence(fit, fit.m) if motion else zero
    # the offsets at the mean features, so that γ and μ start as tilts about them
    a = (a0 - g0 * fit.h.mean() - m0 * fit.m.mean()).clone().requires_grad_(True)
    gamma, mu = g0.clone().requires_grad_(True), m0.clone().requires_grad_(True)
    u = torch.zeros(len(BLOCKS), dtype=torch.float64, requires_grad=True)  # the slope, monotone, in 1/4 .. 4
    v = torch.tensor(-2.0, dtype=torch.float64, requires_grad=True)  # k = softplus(v) >= 0
    free = [a, v] + ([u] if free_slope else []) + ([gamma] if evidence else []) + ([mu] if motion else [])
    opt = torch.optim.Adam(free, lr=0.05)
    for _ in range(steps):
        opt.zero_grad()
        lv = mapped_logvar(fit.logvar, fit.r, a, _slope(u), c, torch.nn.functional.softplus(v), gamma, fit.h, mu, fit.m)
        loss = objective(fit, lv)
        loss.backward()
        opt.step()
    s = _slope(u) if free_slope else torch.ones_like(u)
    k = float(torch.nn.functional.softplus(v.detach()))
    return a.detach().tolist(), s.detach().tolist(), c.tolist(), k, gamma.detach().tolist(), mu.detach().tolist()


def _slope(u: torch.Tensor) -> torch.Tensor:
    return torch.exp(math.log(MAX_SLOPE) * torch.tanh(u))


def figures(x: Samples, a, s, c, k, gamma, mu) -> dict[str, float]:
    """Validation figures of a fitted map: joint and root coverage at 50/95 %, χ² mean."""
    a, s, c, k, gamma, mu = (torch.as_tensor(p, dtype=torch.float64) for p in (a, s, c, k, gamma, mu))
    with torch.no_grad():
        lv = mapped_logvar(x.logvar, x.r, a, s, c, k, gamma, x.h, mu, x.m)
        parts = chi2_parts(x, lv)
    out = {"frames": len(x), "chi2_mean": float(parts["joints"].mean())}
    for name in ("joints", "root"):
        for lvl, v in zip((0.5, 0.95), coverage(parts[name], 3, (0.5, 0.95))):
            out[f"{name}{round(lvl * 100)}"] = float(v)
    return out


def meets_targets(f: dict) -> bool:
    return all(abs(f[f"joints{round(lvl * 100)}"] - lvl) <= tol for lvl, tol in TOLERANCE.items())


def fit(per_track: list, edges=None, evidence: bool = True, motion: bool = False, log=print) -> VarianceCalibration:
    """The calibration of the posteriors ``per_track`` [(BodyGaussian, BodyState, misses,
    root_cov, seen, speed)]; ``evidence`` / ``motion`` False: no evidence term (γ = 0) / no
    motion term (μ = 0)."""
    body = load_body_model()
    cal = VarianceCalibration() if edges is None else VarianceCalibration(edges=tuple(edges))
    regimes: dict[int, list] = {}
    for g, gt, misses, root_cov, seen, speed in per_track:
        seen, speed = (torch.as_tensor(v, dtype=torch.float64) for v in (seen, speed))
        r = cal.regime(torch.as_tensor(misses)).numpy()
        R = full_root_cov(g.logvar.double(), None if root_cov is None else torch.as_tensor(root_cov, dtype=torch.float64))
        for i in np.unique(r):
            m = torch.as_tensor(r == i)
            regimes.setdefault(int(i), []).append(
                (g.map(lambda a, m=m: a[m]), gt.map(lambda a, m=m: a[m]), R[m], seen[m], speed[m])
            )
    n_b = len(BLOCKS)
    identity = ([0.0] * n_b, [1.0] * n_b, [0.0] * n_b, 0.0, [0.0] * n_b, [0.0] * n_b)
    params, report = [], {}
    for i, name in enumerate(regime_names(cal.edges)):
        items = regimes.get(i, [])
        n = sum(int(it[0].logvar.shape[0]) for it in items)
        if n < MIN_FRAMES:
            params.append(params[-1] if params else identity)
            report[name] = {"frames": n, "map": "the previous regime's (too few frames)"}
            log(f"calibrate: {name}: {n} frames, takes the previous regime's map")
            continue
        g = BodyGaussian.cat([it[0] for it in items])
        gt = BodyState.cat([it[1] for it in items]).map(lambda a: a.double())
        x = samples_of(body, g, gt, *(torch.cat([it[j] for it in items]) for j in (2, 3, 4)))
        before = figures(x, *identity)
        best, kind = fit_regime(x, free_slope=False, evidence=evidence, motion=motion), "scale"
        f = figures(x, *best)
        if not meets_targets(f):
            other = fit_regime(x, free_slope=True, evidence=evidence, motion=motion)
            f2 = figures(x, *other)
            if _gap(f2) < _gap(f):
                best, f, kind = other, f2, "monotone map"
        params.append(best)
        report[name] = {"map": kind, "before": before, "after": f}
        log(
            f"calibrate: {name}: {len(x)} frames, {kind}; joints cov50 {before['joints50']:.3f} -> {f['joints50']:.3f}, "
            f"cov95 {before['joints95']:.3f} -> {f['joints95']:.3f}; root cov95 {before['root95']:.3f} -> {f['root95']:.3f}"
        )
    cal.offset, cal.slope, cal.pivot, cal.ray, cal.evidence, cal.motion = (list(p) for p in zip(*params))
    cal.fitted_on = {"regimes": report}
    return cal


def held_out_chi2(cal: VarianceCalibration, body: BodyModel, per_track: list) -> dict[str, np.ndarray]:
    """The χ² of the joints (F,45) and of the root (F,) of the posteriors ``per_track`` (as
    :func:`fit` takes them) under ``cal``, and each row's misses (F,) (0: observed). Without
    the tracker's floor on predicted rows (the last emitted row's variances), so predicted
    rows may come out a little less covered than `glopro eval` reports."""
    out = {"joints": [], "root": [], "misses": []}
    for g, gt, misses, root_cov, seen, speed in per_track:
        if g.logvar.shape[0] == 0:
            continue
        x = samples_of(body, g, gt.map(lambda a: a.double()), root_cov, seen, speed)
        a, s, c, k, gamma, mu = cal.params(cal.regime(torch.as_tensor(misses)))
        with torch.no_grad():
            parts = chi2_parts(x, mapped_logvar(x.logvar, x.r, a, s, c, k, gamma, x.h, mu, x.m))
        out["joints"].append(parts["joints"].numpy())
        out["root"].append(parts["root"].numpy())
        out["misses"].append(np.asarray(misses))
    return {k: np.concatenate(v) for k, v in out.items()}


CV_LEVELS = (0.5, 0.9, 0.95, 0.99)


def coverage_summary(chi2: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Joint and root χ²₃ coverage at ``CV_LEVELS`` and the joints' χ² mean, for the observed
    and the unobserved rows of :func:`held_out_chi2`'s output."""
    out = {}
    for regime, rows in (("observed", chi2["misses"] == 0), ("unobserved", chi2["misses"] > 0)):
        f: dict[str, float] = {"frames": int(rows.sum())}
        if rows.any():
            for name in ("joints", "root"):
                cov = coverage(torch.as_tensor(chi2[name][rows]), 3, CV_LEVELS)
                f.update({f"{name}{round(lvl * 100)}": round(float(c), 4) for lvl, c in zip(CV_LEVELS, cov)})
            f["chi2_mean"] = round(float(chi2["joints"][rows].mean()), 3)
        out[regime] = f
    return out


def cross_validate(per_track: list, sequence_of: list[str], folds: int = 4, motion: bool = False, log=print) -> dict:
    """How the map covers sequences it was not fitted on: the sequences sorted by name, fold k
    takes every ``folds``-th from the k-th; each fold's map is fitted (:func:`fit`) on the other
    folds' tracks and scored on its own. Returns the pooled held-out figures
    (:func:`coverage_summary`) and each fold's, for ``fitted_on['cross_validation']``."""
    names = sorted(set(sequence_of))
    if len(names) < folds:
        raise GloProError(f"{folds}-fold cross-validation needs at least {folds} sequences, the split has {len(names)}")
    body = load_body_model()
    fold_of = {n: i % folds for i, n in enumerate(names)}
    pooled, per_fold = [], []
    for k in range(folds):
        held = [fold_of[n] == k for n in sequence_of]
        train_items = [t for t, h in zip(per_track, held) if not h]
        test_items = [t for t, h in zip(per_track, held) if h]
        cal = fit(train_items, motion=motion, log=lambda m: None)
        chi2 = held_out_chi2(cal, body, test_items)
        pooled.append(chi2)
        figs = coverage_summary(chi2)
        per_fold.append({"sequences": [n for n in names if fold_of[n] == k], **figs})
        o = figs["observed"]
        log(
            f"calibrate: fold {k + 1}/{folds}: observed joints cov50 {o.get('joints50', float('nan')):.3f} cov95 {o.get('joints95', float('nan')):.3f}"
        )
    total = coverage_summary({key: np.concatenate([c[key] for c in pooled]) for key in pooled[0]})
    for regime, f in total.items():
        log(
            f"calibrate: {folds}-fold held out, {regime}: joints cov50/90/95/99 "
            + " / ".join(f"{f.get(f'joints{round(lvl * 100)}', float('nan')):.3f}" for lvl in CV_LEVELS)
            + f", chi2 mean {f.get('chi2_mean', float('nan')):.2f}"
        )
    return {"folds": folds, "pooled": total, "per_fold": per_fold}


def _gap(f: dict) -> float:
    return abs(f["joints50"] - 0.5) + abs(f["joints95"] - 0.95)


def fit_calibration(cfg, log: Callable[[str], None] = print) -> Path:
    """The calibrate stage of ``train``: ``cfg.init`` (default: the shipped full lift weights)
    calibrated on ``cfg.data_root``'s ``cfg.val_split``, written to ``cfg.out``."""
    from ..data.caches import ensure_observations
    from ..models.checkpoint import load_checkpoint, write_calibration
    from ..models.ground import ground_mode
    from ..options import parse_ground
    from ..paths import weights_file

    if cfg.val_split.strip().lower() == "test":
        raise GloProError("the calibration is fitted on validation sequences, never on the test split (val_split = 'test')")
    mode = ground_mode(parse_ground(cfg.calibrate_ground))  # a bad --ground: refused before anything runs
    src = Path(cfg.init) if cfg.init else weights_file("lift", "full")
    model, _ = load_checkpoint(src)
    if model.cfg.variant == "no-cov":
        raise GloProError("the no-cov variant has no meaningful variances to calibrate", src)
    if model.cfg.image.kind != "lift":
        raise GloProError("the calibrate stage runs the lift image model only (the hmr one needs validation crops)", src)
    root = Path(cfg.data_root)
    ensure_observations(root, [cfg.val_split], cfg.observations)
    body = load_body_model()
    per_track, names, of_track = collect(model.eval(), body, root, cfg.val_split, cfg.observations, log, cfg.calibrate_ground)
    cal = fit(per_track, motion=cfg.calibrate_motion, log=log)
    if cfg.calibrate_folds > 1:
        cal.fitted_on["cross_validation"] = cross_validate(
            per_track, of_track, cfg.calibrate_folds, motion=cfg.calibrate_motion, log=log
        )
    cal.fitted_on.update(
        {
            "split": cfg.val_split,
            "root": str(root),
            "sequences": names,
            "observations": cfg.observations,
            "source": src.name,
            "ground": cfg.calibrate_ground,
            "motion_term": cfg.calibrate_motion,
        }
    )
    write_calibration(src, Path(cfg.out), cal, mode)
    log(f"calibrate: wrote {cfg.out} (the map for --ground {mode})")
    return Path(cfg.out)
