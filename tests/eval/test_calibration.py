"""The reliability computation measures what it claims: errors drawn from the Gaussian that is
scored are covered at the nominal rate, on observed and unobserved frames alike; the propagated
joint χ² and the 4,096-sample (ProHMR-style) estimate agree where the linearisation holds."""

import numpy as np
import torch

from glopro_cli.body.model import load_body_model
from glopro_cli.body.state import ERR_DIM, BodyState
from glopro_cli.eval import metrics as M
from glopro_cli.eval.calibration import (
    RELIABILITY_LEVELS,
    calibration_columns,
    coverage_curve,
    joint_chi2,
    reliability,
    root_chi2,
    sample_frames,
    sampled_joint_chi2,
)
from glopro_cli.models.gaussian import BodyGaussian


def test_samples_from_a_known_gaussian_cover_95_percent():
    rng = np.random.default_rng(0)
    n = 40_000
    A = rng.normal(size=(3, 3))
    cov = A @ A.T + 0.1 * np.eye(3)  # a full, anisotropic covariance
    err = rng.multivariate_normal(np.zeros(3), cov, size=n)
    chi2 = M.chi2_values(err, np.broadcast_to(cov, (n, 3, 3)))
    observed = rng.random(n) < 0.6
    curves = reliability(chi2, observed)
    for regime in ("observed", "unobserved"):
        at95 = curves[regime][RELIABILITY_LEVELS.index(0.95)]
        assert abs(at95 - 0.95) <= 0.01, (regime, at95)
        # and the whole curve is on the diagonal
        assert np.abs(curves[regime] - np.array(RELIABILITY_LEVELS)).max() <= 0.015
    # a Gaussian twice as wide as the errors covers more than nominal, half as wide less
    assert coverage_curve(M.chi2_values(err, np.broadcast_to(4 * cov, (n, 3, 3))), levels=(0.5,))[0] > 0.85
    assert coverage_curve(M.chi2_values(err, np.broadcast_to(cov / 4, (n, 3, 3))), levels=(0.95,))[0] < 0.6


def test_no_frames_give_nan_not_zero():
    assert np.isnan(reliability(np.ones(4), np.ones(4, bool))["unobserved"]).all()


def _posterior(T: int, sigma: float, seed: int = 0):
    """A posterior (T rows, one state repeated) and GT states drawn from it."""
    gen = torch.Generator().manual_seed(seed)
    mean = BodyState.neutral(T, depth=4.0, dtype=torch.float64)
    var = torch.full((T, ERR_DIM), sigma**2, dtype=torch.float64)
    gt = mean.boxplus(torch.randn(T, ERR_DIM, generator=gen, dtype=torch.float64) * sigma).normalized()
    return BodyGaussian(mean, var.log()), gt


def test_states_drawn_from_the_posterior_give_nominal_joint_and_root_coverage():
    body = load_body_model()
    g, gt = _posterior(600, 0.02)
    chi2 = joint_chi2(body, g, gt)
    assert chi2.shape == (600, 45)
    # per frame the 45 joints share one draw, so the tolerance is that of ~600 samples
    assert abs(coverage_curve(chi2, levels=(0.95,))[0] - 0.95) < 0.03
    assert abs(coverage_curve(chi2, levels=(0.5,))[0] - 0.5) < 0.05
    root = root_chi2(g, gt)
    assert abs(coverage_curve(root, levels=(0.95,))[0] - 0.95) < 0.03


def test_sampled_estimate_agrees_with_propagation_for_small_variances():
    body = load_body_model()
    g, gt = _posterior(3, 0.01, seed=1)
    rows = np.arange(3)
    analytic = joint_chi2(body, g, gt)
    sampled = sampled_joint_chi2(body, g, gt, rows, n_samples=4096)
    # same Gaussian up to the linearisation and the sample noise of 4,096 draws
    assert np.median(np.abs(np.log(sampled / analytic))) < 0.1


def test_sample_frames_take_both_regimes_evenly():
    observed = np.array([True] * 50 + [False] * 10)
    rows = sample_frames(observed, per_regime=4)
    assert observed[rows].sum() == 4 and (~observed[rows]).sum() == 4
    assert rows[0] == 0 and rows[3] == 49 and rows[-1] == 59


def test_calibration_columns_split_observed_and_unobserved():
    body = load_body_model()
    g, gt = _posterior(20, 0.02, seed=2)
    observed = np.arange(20) < 12
    out = calibration_columns(body, g, gt, observed, sampled=False)
    for key in ("coverage95", "coverage50_observed", "coverage95_unobserved", "coverage99_root_observed", "chi2_mean"):
        assert key in out and np.isfinite(out[key])
    chi2 = out["_chi2"]
    assert out["coverage95_observed"] == coverage_curve(chi2[observed], levels=(0.95,))[0]


def test_full_root_covariance_replaces_the_diagonal_one():
    body = load_body_model()
    g, gt = _posterior(400, 0.01, seed=3)
    diag = np.tile(np.eye(3) * 1e-4, (400, 1, 1))
    np.testing.assert_allclose(joint_chi2(body, g, gt, root_cov=diag), joint_chi2(body, g, gt), rtol=1e-5)
    # a root error along a tilted axis, covered by its full covariance but not by the diagonal
    rng = np.random.default_rng(4)
    u = np.array([0.6, 0.0, 0.8])
    full = 1e-4 * np.eye(3) + 0.04 * np.outer(u, u)
    gt.r_CH = g.mean.r_CH + torch.as_tensor(rng.multivariate_normal(np.zeros(3), full, 400))
    root_cov = np.tile(full, (400, 1, 1))
    assert abs(coverage_curve(root_chi2(g, gt, root_cov), levels=(0.95,))[0] - 0.95) < 0.03
    assert coverage_curve(root_chi2(g, gt), levels=(0.95,))[0] < 0.5
    assert abs(coverage_curve(joint_chi2(body, g, gt, root_cov=root_cov), levels=(0.95,))[0] - 0.95) < 0.03
