import numpy as np
from scipy.spatial.transform import Rotation

from glopro_cli.eval import metrics as M


def test_procrustes_of_a_similar_copy_is_zero():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(24, 3))
    R = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    Y = 1.7 * X @ R.T + np.array([0.5, -2.0, 3.0])
    s, R2, t = M.similarity_procrustes(X, Y)
    assert abs(s - 1.7) < 1e-9 and np.allclose(R2, R)
    pred = np.stack([X] * 5)
    gt = np.stack([Y] * 5)
    assert M.pa_mpjpe(pred, gt) < 1e-6
    assert M.mpjpe(pred, gt) > 100


def test_mpjpe_is_in_millimetres_and_respects_the_mask():
    gt = np.zeros((4, 2, 3))
    pred = gt.copy()
    pred[:, :, 0] = 0.01  # 1 cm everywhere
    pred[3] += 1.0
    mask = np.array([True, True, True, False])
    assert np.isclose(M.mpjpe(pred, gt, mask), 10.0)


def test_constant_velocity_motion_has_zero_acceleration_error():
    t = np.arange(50)[:, None, None]
    gt = np.zeros((50, 24, 3)) + t * np.array([0.01, 0.0, 0.02])
    pred = gt + np.array([0.3, 0.1, -0.2]) + t * np.array([0.005, 0.0, 0.0])  # other velocity and offset
    assert M.accel_error(pred, gt) < 1e-9
    wobble = pred.copy()
    wobble[10] += 0.002
    assert M.accel_error(wobble, gt) > 0


def test_chunked_world_mpjpe_on_a_hand_made_case():
    """200 frames: the prediction is the GT shifted by 1 m and scaled by 2 about the origin in
    the first chunk; in the second, GT plus a 10 mm drift per frame. A fit on each chunk's first
    two frames removes the first chunk's error entirely and leaves the drift in the second."""
    rng = np.random.default_rng(1)
    base = rng.normal(size=(24, 3))
    gt = np.stack([base + [0.01 * k, 0, 0] for k in range(200)])
    pred = gt.copy()
    pred[:100] = 2 * gt[:100] + 1.0
    drift = np.arange(100)[:, None, None] * np.array([0.0, 0.0, 0.01])
    pred[100:] = gt[100:] + drift
    w = M.chunked_world_mpjpe(pred, gt, 100, fit_frames=2)
    # chunk 1: 0 mm; chunk 2: the fit on frames 0-1 absorbs ~0.5 frames of drift: mean |k - 0.5| * 10 mm
    expected = (0 + np.mean(np.abs(np.arange(100) - 0.5)) * 10) / 2
    assert abs(w - expected) < 1.0, (w, expected)
    assert M.chunked_world_mpjpe(pred[:100], gt[:100], 100, fit_frames=None) < 1e-6


def test_rte_is_zero_for_a_rigidly_moved_path_and_scales_with_the_path():
    t = np.linspace(0, 1, 50)
    gt = np.stack([3 * t, 0 * t, np.sin(3 * t)], 1)
    R = Rotation.from_rotvec([0, 0.7, 0]).as_matrix()
    assert M.rte(gt @ R.T + 5, gt) < 1e-8
    assert M.rte(gt + np.array([0, 0, 0.1]) * t[:, None], gt) > 0


def test_chi2_coverage_of_samples_from_the_gaussian_is_nominal():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 3))
    cov = A @ A.T + 0.1 * np.eye(3)
    e = rng.multivariate_normal(np.zeros(3), cov, size=10_000)
    chi2 = M.chi2_values(e, np.broadcast_to(cov, (10_000, 3, 3)))
    cov_levels = M.chi2_coverage(chi2)
    assert abs(cov_levels[0.95] - 0.95) < 0.02
    for lvl, v in cov_levels.items():
        assert abs(v - lvl) < 0.03
    # an over-confident Gaussian under-covers
    assert M.chi2_coverage(M.chi2_values(e, np.broadcast_to(cov / 4, (10_000, 3, 3))))[0.95] < 0.8


def test_jitter_and_foot_sliding_are_zero_for_still_points():
    still = np.zeros((20, 6, 3))
    assert M.jitter(still) == 0 and M.foot_sliding(still, still) == 0
    moving = still + np.arange(20)[:, None, None] * 0.001
    assert np.isclose(M.foot_sliding(moving, still), 1000 * 0.001 * np.sqrt(3))


def test_gaussian_nll_of_a_standard_normal_point():
    assert np.isclose(M.gaussian_nll(np.zeros((1, 2)), np.ones((1, 2))), np.log(2 * np.pi))


def test_eval_uses_the_gendered_gt_model(tmp_path, clip):
    """With --smpl-dir, each person's GT comes from the body model of its 3DPW gender."""
    import shutil
    from pathlib import Path

    from glopro_cli.body.model import load_body_model
    from glopro_cli.data.observations import build_observations
    from glopro_cli.eval.runner import evaluate_split
    from glopro_cli.paths import weights_dir

    root = tmp_path / "ds"
    (root / "sequenceFiles/test").mkdir(parents=True)
    shutil.copy(clip / "sequenceFiles/test/synth_000.pkl", root / "sequenceFiles/test")
    build_observations(root / "sequenceFiles/test/synth_000.pkl", "gt")
    body = load_body_model()
    variants = {"box-baseline": None}
    plain = evaluate_split(root, "test", body, variants, "gt")
    # a "neutral" GT model whose template is shifted 5 cm: every GT joint moves by 5 cm
    a = dict(np.load(weights_dir() / "open_body_model.npz"))
    a["v_template"] = a["v_template"] + np.array([0.05, 0.0, 0.0], np.float32)
    np.savez(tmp_path / "SMPL_NEUTRAL.npz", **a)
    shifted = evaluate_split(root, "test", body, variants, "gt", gt_bodies={"n": load_body_model(tmp_path / "SMPL_NEUTRAL.npz")})
    assert plain[0]["G-MPJPE"] != shifted[0]["G-MPJPE"]
    assert Path(root).is_dir()
