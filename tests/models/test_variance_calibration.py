"""The variance calibration: identity by default and for checkpoints without one, regimes by
the frames since the last observation, a monotone map of the log-variances per block."""

import json
import math

import pytest
import torch

from glopro_cli.body.state import ERR_DIM, BodyState, ErrSlices
from glopro_cli.models.calibration import BLOCKS, VarianceCalibration
from glopro_cli.models.checkpoint import load_checkpoint, save_checkpoint, write_calibration
from glopro_cli.models.gaussian import BodyGaussian
from glopro_cli.models.glopro import GloPro
from glopro_cli.paths import weights_file


def test_regimes_follow_the_misses_count():
    cal = VarianceCalibration()
    r = cal.regime(torch.tensor([0, 1, 5, 6, 15, 16, 45, 60]))
    assert r.tolist() == [0, 1, 1, 2, 2, 3, 3, 3]


def test_map_scales_each_block_and_keeps_the_mean():
    cal = VarianceCalibration()
    n = len(BLOCKS)
    cal.offset = [[0.0] * n for _ in range(4)]
    cal.slope = [[1.0] * n for _ in range(4)]
    cal.pivot = [[0.0] * n for _ in range(4)]
    b = {name: i for i, name in enumerate(BLOCKS)}
    cal.offset[0][b["betas"]], cal.offset[0][b["r_z"]] = math.log(2.0), math.log(9.0)
    cal.slope[0][b["theta05"]], cal.pivot[0][b["theta05"]] = 0.5, -2.0
    g = BodyGaussian(BodyState.neutral(2, depth=3.0), torch.full((2, ERR_DIM), -4.0))
    out = cal.apply(g, torch.tensor([0, 3]), torch.tensor([20, 20]))
    S = ErrSlices
    assert torch.allclose(out.var[0, S.betas], 2 * g.var[0, S.betas])
    assert torch.allclose(out.var[0, S.r_CH][2], 9 * g.var[0, S.r_CH][2])
    assert torch.allclose(out.var[0, S.r_CH][:2], g.var[0, S.r_CH][:2])
    theta = out.logvar[0, S.theta].reshape(23, 3)
    assert torch.allclose(theta[4], torch.tensor(-2.0 + 0.5 * (-4.0 + 2.0)))  # joint 5, about the pivot
    assert torch.allclose(theta[5], torch.tensor(-4.0))
    assert torch.equal(out.logvar[1], g.logvar[1])  # regime 1: identity
    assert torch.equal(out.mean.r_CH, g.mean.r_CH)


def test_evidence_term_widens_a_long_track_s_variances_by_its_observed_frames():
    """γ log(1 + n / n₀): the filter's accumulated certainty is discounted with the frames it
    has observed the person in; a block with γ = 0 and a new track (n = 0) are untouched."""
    from glopro_cli.models.calibration import EVIDENCE_FRAMES

    cal = VarianceCalibration()
    b = {name: i for i, name in enumerate(BLOCKS)}
    cal.evidence[0][b["betas"]] = 1.0
    cal.evidence[0][b["r_z"]] = 0.5
    g = BodyGaussian(BodyState.neutral(3, depth=3.0), torch.full((3, ERR_DIM), -4.0))
    n = torch.tensor([0.0, EVIDENCE_FRAMES, 9 * EVIDENCE_FRAMES])
    out = cal.apply(g, torch.tensor([0, 0, 0]), n)
    S = ErrSlices
    torch.testing.assert_close(out.logvar[0], g.logvar[0])
    torch.testing.assert_close(out.var[:, S.betas], g.var[:, S.betas] * torch.tensor([1.0, 2.0, 10.0])[:, None])
    torch.testing.assert_close(out.var[:, S.r_CH][:, 2], g.var[:, S.r_CH][:, 2] * torch.tensor([1.0, 2.0, 10.0]).sqrt())
    torch.testing.assert_close(out.logvar[:, S.theta], g.logvar[:, S.theta])
    assert not cal.is_identity
    # a calibration written before the term loads with γ = 0
    d = cal.to_dict()
    del d["evidence"], d["evidence_frames"]
    assert VarianceCalibration.from_dict(d).evidence == [[0.0] * len(BLOCKS) for _ in range(4)]


def test_motion_term_widens_a_fast_person_s_variances_by_its_root_speed():
    """μ log(1 + v / v₀): a person standing still (v = 0) is untouched, one moving at v₀ and at
    3 v₀ per frame gets exp(μ log 2) and exp(μ log 4) times the variance; the speed is the
    world-frame displacement over the trail's frames."""
    from glopro_cli.models.calibration import MOTION_SPEED, root_speed

    cal = VarianceCalibration()
    b = {name: i for i, name in enumerate(BLOCKS)}
    cal.motion[0][b["theta03"]] = 1.0
    g = BodyGaussian(BodyState.neutral(3, depth=3.0), torch.full((3, ERR_DIM), -4.0))
    out = cal.apply(g, torch.tensor([0, 0, 0]), torch.tensor([5, 5, 5]), torch.tensor([0.0, MOTION_SPEED, 3 * MOTION_SPEED]))
    theta = out.var[:, ErrSlices.theta].reshape(3, 23, 3)
    torch.testing.assert_close(theta[:, 2], g.var[:, :3] * torch.tensor([1.0, 2.0, 4.0])[:, None])
    torch.testing.assert_close(out.logvar[:, ErrSlices.betas], g.logvar[:, ErrSlices.betas])
    assert not cal.is_identity
    # 0.3 m in 3 frames, a frame between two rows missing; fewer than two rows: 0
    assert math.isclose(root_speed([[0.0, 0, 0], [0.1, 0, 0], [0.3, 0.0, 0.0]], [10, 11, 13]), 0.1)
    assert root_speed([[1.0, 2, 3]], [4]) == 0.0
    # a calibration written before the term loads with μ = 0; its constants must match
    d = cal.to_dict()
    assert VarianceCalibration.from_dict(json.loads(json.dumps(d))).motion == cal.motion
    for key in ("motion", "motion_speed", "motion_window"):
        del d[key]
    assert VarianceCalibration.from_dict(d).motion == [[0.0] * len(BLOCKS) for _ in range(4)]


def test_ray_term_adds_depth_variance_off_the_optical_axis():
    cal = VarianceCalibration()
    cal.ray = [1.0, 0.0, 0.0, 0.0]
    mean = BodyState.neutral(2, depth=4.0)
    mean.r_CH[1, 0] = 2.0  # the second person half a depth off axis: (x/z)² = 1/4
    g = BodyGaussian(mean, torch.full((2, ERR_DIM), -4.0))
    out = cal.apply(g, torch.tensor([0, 0]), torch.tensor([5, 5]))
    v, v0 = out.var[:, ErrSlices.r_CH], g.var[:, ErrSlices.r_CH]
    torch.testing.assert_close(v[0], v0[0])  # on the axis nothing changes
    torch.testing.assert_close(v[1, 0], v0[1, 0] + 0.25 * v0[1, 2])
    torch.testing.assert_close(v[1, 1:], v0[1, 1:])


def test_checkpoints_without_a_calibration_load_the_identity(tmp_path):
    model, _ = load_checkpoint(weights_file("lift"))
    path = tmp_path / "old.pt"
    save_checkpoint(path, GloPro(model.cfg))
    blob = torch.load(path, weights_only=True)
    del blob["calibration"]  # as written before calibration existed
    torch.save(blob, path)
    assert load_checkpoint(path)[0].calibration.is_identity


def test_write_calibration_round_trips_and_keeps_everything_else(tmp_path):
    cal = VarianceCalibration()
    cal.offset = [[0.1 * (i + j) for j in range(len(BLOCKS))] for i in range(4)]
    cal.ray = [0.5, 0.0, 0.0, 1.0]
    cal.fitted_on = {"split": "val"}
    src, dst = weights_file("lift"), tmp_path / "cal.pt"
    write_calibration(src, dst, cal)
    a, b = torch.load(src, weights_only=True), torch.load(dst, weights_only=True)
    assert json.loads(b["calibration"]) == cal.to_dict()
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in a["state_dict"])
    assert b["state_dict"][next(iter(b["state_dict"]))].dtype == a["state_dict"][next(iter(a["state_dict"]))].dtype
    assert load_checkpoint(dst)[0].calibration.to_dict() == cal.to_dict()


def test_each_ground_mode_gets_its_own_map_and_the_others_the_default_one(tmp_path):
    from glopro_cli.errors import GloProError
    from glopro_cli.options import parse_ground

    up = VarianceCalibration()
    up.offset = [[0.3] * len(BLOCKS) for _ in range(4)]
    up.fitted_on = {"ground": "up:y"}
    src, dst = tmp_path / "main_only.pt", tmp_path / "up.pt"
    blob = torch.load(weights_file("lift"), weights_only=True)
    blob["ground_calibrations"] = "{}"  # the shipped weights' main map only
    torch.save(blob, src)
    write_calibration(src, dst, up, "up")
    shipped, _ = load_checkpoint(src)
    model, _ = load_checkpoint(dst)
    assert model.calibration.to_dict() == shipped.calibration.to_dict()  # the default map, untouched
    assert model.calibration_for(parse_ground("up:y")).to_dict() == up.to_dict()
    assert model.calibration_for(parse_ground("up:-z")).to_dict() == up.to_dict()
    for other in ("auto", "off", "0,1,0,0"):
        assert model.calibration_for(parse_ground(other)) is model.calibration
    # writing the default map again keeps the mode's
    write_calibration(dst, tmp_path / "both.pt", VarianceCalibration())
    both, _ = load_checkpoint(tmp_path / "both.pt")
    assert both.calibration.is_identity and both.ground_calibrations["up"].to_dict() == up.to_dict()
    with pytest.raises(GloProError, match="no ground mode 'sideways'"):
        write_calibration(src, tmp_path / "bad.pt", up, "sideways")
    assert not (tmp_path / "bad.pt").exists()


def test_full_root_covariance_is_scaled_with_its_diagonal():
    import numpy as np

    cal = VarianceCalibration()
    b = {name: i for i, name in enumerate(BLOCKS)}
    cal.offset[0][b["r_x"]], cal.offset[0][b["r_z"]] = math.log(4.0), math.log(9.0)
    cov = np.array([[0.04, 0.0, 0.03], [0.0, 0.01, 0.0], [0.03, 0.0, 0.09]])
    logvar = torch.full((1, ERR_DIM), -4.0)
    logvar[0, ErrSlices.r_CH] = torch.log(torch.as_tensor(np.diag(cov).copy(), dtype=torch.float32))
    g = BodyGaussian(BodyState.neutral(1, depth=3.0), logvar)
    out, cov2 = cal.apply_frame(g, torch.tensor([0]), 12, cov)
    np.testing.assert_allclose(np.diag(cov2), out.var[0, ErrSlices.r_CH].numpy(), rtol=1e-5)
    corr = lambda c: c[0, 2] / np.sqrt(c[0, 0] * c[2, 2])  # noqa: E731
    np.testing.assert_allclose(corr(cov2), corr(cov), rtol=1e-6)
    np.testing.assert_allclose(cal.apply_frame(g, torch.tensor([3]), 12, cov)[1], cov, rtol=1e-6)  # identity regime
