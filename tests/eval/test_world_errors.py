"""The depth report and the reference predictors of the unseen frames."""

import numpy as np

from glopro_cli.eval import world_errors as W


def test_a_body_too_far_along_its_ray_has_no_lateral_error():
    gt = np.array([[0.5, -0.2, 4.0], [1.0, 0.3, 7.0]])
    along, lateral, dist = W.ray_split(gt * 1.1, gt)
    np.testing.assert_allclose(along, 0.1 * np.linalg.norm(gt, axis=-1))
    np.testing.assert_allclose(lateral, 0, atol=1e-12)
    cols = W.depth_columns(gt * 1.1, gt, np.array([True, True]))
    assert abs(cols["along_ray_pct"] - 10.0) < 1e-9
    assert cols["frames_3-6m"] == 1 and cols["frames_>6m"] == 1 and cols["frames_<3m"] == 0
    ahead = np.array([[0.0, 0.0, 5.0]])
    along, lateral, _ = W.ray_split(ahead + [0.05, 0, 0], ahead)  # across the ray of a person straight ahead
    assert abs(along[0]) < 1e-12 and abs(lateral[0] - 0.05) < 1e-12


def test_frames_since_observed_restarts_after_frames_without_an_estimate():
    observed = np.array([1, 0, 0, 1, 0, 0, 0], bool)
    frames = np.array([0, 1, 2, 3, 4, 10, 11])  # 5..9 had no estimate (the person was lost)
    np.testing.assert_array_equal(W.frames_since_observed(observed, frames), [0, 1, 2, 0, 1, -1, -1])


def test_references_over_a_gap():
    T = 30
    t = np.arange(T, dtype=float)
    gt = np.zeros((T, 2, 3))
    gt[:, :, 0] = 0.02 * t[:, None]  # walking along x at 2 cm/frame
    gt[:, 1, 1] = 0.5
    observed = t < 10
    frames = np.arange(T)
    still, cv = W.reference_predictions(gt, observed, frames)  # the model's posteriors = the GT
    assert np.isnan(still[:10]).all() and np.isnan(cv[:10]).all()
    np.testing.assert_allclose(cv[10:], gt[10:], atol=1e-12)  # constant velocity is exact here
    np.testing.assert_allclose(still[10:], np.broadcast_to(gt[9], (20, 2, 3)))
    cols = W.gap_columns(gt, gt, observed, frames)
    assert cols["G-MPJPE_unobserved_constvel"] < 1e-9
    assert abs(cols["gap_still_<=0.5s"] - 1000 * 0.02 * np.arange(1, 16).mean()) < 1e-6
    assert cols["gap_frames_<=0.5s"] == 15 and cols["gap_frames_0.5-1s"] == 5 and cols["gap_frames_1-2s"] == 0


def test_feet_height_on_stance_frames_only():
    T = 20
    gt = np.zeros((T, 1, 3))
    gt[10:, 0, 0] = 0.1 * np.arange(1, 11)  # moving: not in contact
    pred = gt.copy()
    pred[:, 0, 1] = -0.15  # 15 cm below the ground
    pred[10:, 0, 1] = 1.0  # off the ground while moving: does not count
    assert abs(W.feet_height(pred, gt, np.array([0, 1.0, 0])) + 150) < 1e-6


def test_the_summary_weighs_the_reference_columns_like_the_model_s_unobserved_column():
    """The standing-still and constant-velocity columns are means over the same unobserved frames
    as G-MPJPE_unobserved, so the summary weighs all three by the unobserved frame counts (a
    track with 290 frames and 10 unseen must not outweigh one with 100 unseen)."""
    import pandas as pd

    from glopro_cli.eval.report import _frame_mean, _weight_column

    t = pd.DataFrame({"frames": [300, 300], "observed_frames": [290, 200]})
    t["unobserved_frames"] = t["frames"] - t["observed_frames"]
    t["G-MPJPE_unobserved"] = [100.0, 500.0]
    t["G-MPJPE_unobserved_still"] = [100.0, 500.0]
    t["G-MPJPE_unobserved_constvel"] = [100.0, 500.0]
    means = {c: _frame_mean(t, c, _weight_column(c, t)) for c in t.columns[3:]}
    assert means["G-MPJPE_unobserved"] == means["G-MPJPE_unobserved_still"] == means["G-MPJPE_unobserved_constvel"]
    assert abs(means["G-MPJPE_unobserved"] - (10 * 100 + 100 * 500) / 110) < 1e-9
    assert _weight_column("coverage95_observed", t) == "observed_frames" and _weight_column("G-MPJPE", t) == "frames"


def test_the_summary_says_which_variance_map_each_variant_was_scored_with(tmp_path):
    from glopro_cli.eval.report import write_reports

    rows = [
        {"sequence": "s0", "person": p, "variant": v, "frames": 10, "observed_frames": 8, "G-MPJPE": 100.0 + p}
        | ({"calibration_ground": "up:y"} if v == "full" else {})
        for v in ("full", "box-baseline")
        for p in (0, 1)
    ]
    write_reports(rows, tmp_path)
    text = (tmp_path / "summary.md").read_text()
    assert "Variance maps (the `--ground` each was fitted with): full `up:y`." in text
    write_reports([{k: v for k, v in r.items() if k != "calibration_ground"} for r in rows], tmp_path / "plain")
    assert "Variance maps" not in (tmp_path / "plain/summary.md").read_text()
