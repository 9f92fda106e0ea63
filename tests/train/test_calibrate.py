"""The calibrate stage fits on the validation split only, stores its map in the checkpoint, and
the tracker applies it to the posteriors it emits, never to the filter's memory."""

import math

import numpy as np
import pytest
import torch
from helpers import tiny_splits

from glopro_cli.body.model import load_body_model
from glopro_cli.data.observations import load_observations
from glopro_cli.data.sequences import load_tracks, sequence_files
from glopro_cli.errors import GloProError
from glopro_cli.eval.runner import predict_sequence
from glopro_cli.models.calibration import BLOCKS, EDGES, VarianceCalibration
from glopro_cli.models.checkpoint import load_checkpoint
from glopro_cli.paths import weights_file
from glopro_cli.train.calibrate import misses_of
from glopro_cli.train.trainer import TrainConfig, prepare_caches, train


@pytest.fixture(scope="module")
def val_and_test(tmp_path_factory):
    """Two tiny validation sequences and one test sequence under one root."""
    root = tmp_path_factory.mktemp("cal")
    tiny_splits(root, (("val", 6, 2), ("test", 7, 1)), frames=40)
    prepare_caches(TrainConfig(data_root=str(root), observations="gt", train_split="test", val_split="val"), "gt")
    return root


def _calibrate_config(root, out, **kw) -> TrainConfig:
    """The calibrate stage on ``root``'s validation split from the shipped lift weights."""
    return TrainConfig(
        stage="calibrate", data_root=str(root), observations="gt", init=str(weights_file("lift")), out=str(out), **kw
    )


def test_calibration_is_fitted_on_validation_sequences_only(val_and_test, tmp_path, monkeypatch):
    import glopro_cli.data.sequences as seqs

    opened = []
    real = seqs.load_tracks
    monkeypatch.setattr(seqs, "load_tracks", lambda f, *a, **k: opened.append(f) or real(f, *a, **k))
    out = tmp_path / "cal.pt"
    cfg = _calibrate_config(val_and_test, out, calibrate_folds=2, calibrate_motion=True)
    assert train(cfg, log=lambda m: None) == out
    test_names = {f.stem for f in sequence_files(val_and_test, "test")}
    assert opened and all("/val/" in str(f) for f in opened)
    model, _ = load_checkpoint(out)
    cal = model.calibration
    assert cal.fitted_on["split"] == "val" and cal.fitted_on["sequences"] == ["val_000", "val_001"]
    assert not test_names & set(cal.fitted_on["sequences"])
    assert not cal.is_identity
    # the root-speed term, asked for, is fitted (the shipped map leaves it at 0)
    assert cal.fitted_on["motion_term"] is True and any(m != 0.0 for row in cal.motion for m in row)
    # the cross-validation's folds split the validation sequences, one held out at a time
    cv = cal.fitted_on["cross_validation"]
    assert [f["sequences"] for f in cv["per_fold"]] == [["val_000"], ["val_001"]]
    assert cv["pooled"]["observed"]["frames"] == sum(f["observed"]["frames"] for f in cv["per_fold"]) > 0
    assert 0.0 <= cv["pooled"]["observed"]["joints95"] <= 1.0
    # the weights are the source's, untouched
    src, _ = load_checkpoint(weights_file("lift"))
    assert all(torch.equal(a, b) for a, b in zip(src.state_dict().values(), model.state_dict().values()))
    with pytest.raises(GloProError, match="never on the test split"):
        train(TrainConfig(**{**cfg.__dict__, "val_split": "test"}), log=lambda m: None)


def test_the_stage_fits_the_map_of_the_ground_it_runs_with_and_the_tracker_picks_it(val_and_test, tmp_path):
    out = tmp_path / "up.pt"
    cfg = _calibrate_config(val_and_test, out, calibrate_ground="up:y")
    assert train(cfg, log=lambda m: None) == out
    model, _ = load_checkpoint(out)
    shipped, _ = load_checkpoint(weights_file("lift"))
    assert model.calibration.to_dict() == shipped.calibration.to_dict()  # the default ground's map, kept
    up = model.ground_calibrations["up"]
    assert up.fitted_on["ground"] == "up:y" and not up.is_identity
    # the tracker with a known up direction emits that map's variances, with auto the default's
    body = load_body_model()
    f = sequence_files(val_and_test, "val")[0]
    tracks = load_tracks(f, body)
    obs = [load_observations(val_and_test, t, "gt") for t in tracks]
    cal = VarianceCalibration()
    cal.offset = [[math.log(4.0)] * len(BLOCKS)] + [[0.0] * len(BLOCKS) for _ in EDGES[1:]]  # observed ×4
    model.calibration, model.ground_calibrations = VarianceCalibration(), {"up": cal}
    scaled = predict_sequence(model, body, tracks, obs, ground="up:y")[0]
    model.ground_calibrations = {}
    raw = predict_sequence(model, body, tracks, obs, ground="up:y")[0]
    seen = raw.observed
    assert seen.sum() > 0 and torch.equal(scaled.g.mean.r_CH, raw.g.mean.r_CH)
    assert torch.allclose(scaled.g.logvar[seen] - raw.g.logvar[seen], torch.tensor(math.log(4.0)), atol=1e-5)
    model.ground_calibrations = {"up": cal}
    auto = predict_sequence(model, body, tracks, obs, ground="auto")[0]
    model.ground_calibrations = {}
    assert torch.equal(auto.g.logvar, predict_sequence(model, body, tracks, obs, ground="auto")[0].g.logvar)


def test_tracker_applies_the_map_to_emitted_posteriors_not_to_its_memory(val_and_test):
    body = load_body_model()
    f = sequence_files(val_and_test, "val")[0]
    tracks = load_tracks(f, body)
    obs = [load_observations(val_and_test, t, "gt") for t in tracks]
    obs[0].found[15:25] = False  # ten unobserved frames
    model, _ = load_checkpoint(weights_file("lift"))
    # the shipped maps are not the identity; the main one is set below, the modes' are dropped
    model.calibration, model.ground_calibrations = VarianceCalibration(), {}
    # no floor: it measures the feet through the gap, so the raw predicted variances may shrink
    # there and the prediction floor (the last emitted row) would bind in one run and not the other
    raw = predict_sequence(model, body, tracks, obs, ground="off")[0]
    cal = VarianceCalibration()
    # observed frames only, ×1/4 (so that the predicted rows' floor, the last emitted row,
    # stays under their own)
    cal.offset = [[math.log(0.25)] * len(BLOCKS)] + [[0.0] * len(BLOCKS) for _ in EDGES[1:]]
    model.calibration = cal
    out = predict_sequence(model, body, tracks, obs, ground="off")[0]
    seen = raw.observed
    assert seen.sum() > 0 and (~seen[1:]).sum() == 10
    assert torch.equal(out.g.mean.r_CH, raw.g.mean.r_CH)
    assert torch.allclose(out.g.logvar[seen] - raw.g.logvar[seen], torch.tensor(math.log(0.25)), atol=1e-5)
    # the predicted frames run on the raw memory: their variances are those of the identity run
    pred = ~seen & torch.isfinite(raw.g.logvar).all(-1).numpy()
    assert pred.sum() == 10 and torch.equal(out.g.logvar[pred], raw.g.logvar[pred])


def test_emitted_predictions_never_gain_certainty_at_a_regime_boundary(val_and_test):
    body = load_body_model()
    f = sequence_files(val_and_test, "val")[0]
    tracks = load_tracks(f, body)
    obs = [load_observations(val_and_test, t, "gt") for t in tracks]
    obs[0].found[15:25] = False  # ten unobserved frames: misses 1-5, then 6-10
    model, _ = load_checkpoint(weights_file("lift"))
    model.ground_calibrations = {}  # the main map below applies with every --ground
    cal = VarianceCalibration()
    cal.offset = [[0.0] * len(BLOCKS), [math.log(8.0)] * len(BLOCKS)] + [[0.0] * len(BLOCKS) for _ in EDGES[2:]]  # 1-5: ×8
    model.calibration = cal
    out = predict_sequence(model, body, tracks, obs, ground="off")[0]
    gap = out.g.logvar[15:25]
    assert (gap[1:] >= gap[:-1]).all()  # without the floor every block would drop ×8 at misses 6
    assert torch.isfinite(gap).all()


def test_misses_count_like_the_filter():
    obs = np.array([True, False, False, True, False, True])
    assert misses_of(obs).tolist() == [0, 1, 2, 0, 1, 0]


def test_rows_carry_the_observed_frames_their_filter_has_seen(val_and_test):
    """The evidence term's count: +1 per observed frame, held through a gap."""
    body = load_body_model()
    tracks = load_tracks(sequence_files(val_and_test, "val")[0], body)
    obs = [load_observations(val_and_test, t, "gt") for t in tracks]
    obs[0].found[15:25] = False
    model, _ = load_checkpoint(weights_file("lift"))
    pred = predict_sequence(model, body, tracks, obs, ground="off")[0]
    rows = np.isfinite(pred.g.mean.r_CH.numpy()).all(-1)
    expected = np.cumsum(pred.observed)
    assert rows.sum() > 20
    np.testing.assert_array_equal(pred.seen[rows], expected[rows])
    assert (pred.seen[15:25] == pred.seen[14]).all()
