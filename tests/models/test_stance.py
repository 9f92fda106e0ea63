"""Stance points triangulated from still feet (models.stance) and their measurement of the root."""

import numpy as np
import torch

from glopro_cli.models import root_filter as RF
from glopro_cli.models.stance import FOOT_LANDMARKS, FootTriangulator, StanceConfig

K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])


def _pose(centre) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = centre
    return T


def _keypoints(points_W: dict[int, np.ndarray], T_WC: np.ndarray, rng, px: float = 2.0) -> np.ndarray:
    """Landmarks (33,3) of world points seen from T_WC (camera axes = world axes), with pixel
    noise, and the nose 1.6 m above the first (y down)."""
    kp = np.zeros((33, 3))
    points_W = {0: next(iter(points_W.values())) - np.array([0, 1.6, 0])} | points_W
    for i, X in points_W.items():
        xc = X - T_WC[:3, 3]
        kp[i, :2] = (K @ xc)[:2] / xc[2] + rng.normal(0, px, 2)
        kp[i, 2] = 0.9
    return kp


def test_a_still_foot_seen_from_a_camera_moving_sideways_is_triangulated_and_from_a_still_one_not():
    rng = np.random.default_rng(0)
    heel = np.array([0.3, 1.5, 6.0])  # 1.5 m below the camera (y down), 6 m ahead
    for speed, expect in ((0.04, 1), (0.0, 0)):
        f = FootTriangulator()
        points = []
        for k in range(30):
            T = _pose([speed * k, 0, 0])
            points += f.observe(_keypoints({29: heel}, T, rng), T, K, np.tile(heel, (4, 1)))
        points += f.miss()
        assert len(points) == expect
        if expect:
            _, X, cov = points[0]
            sig = np.sqrt(np.diag(cov))
            assert np.all(np.abs(X - heel) < 3 * sig + 1e-3)  # within its own 3 σ
            assert sig[1] < 0.05 and sig[2] < 0.3  # 1.2 m of baseline at 6 m: height to centimetres


def test_a_swinging_foot_ends_its_run_and_each_stance_gives_its_own_point():
    rng = np.random.default_rng(1)
    f = FootTriangulator()
    points = []
    stance_a, stance_b = np.array([0.0, 1.5, 6.0]), np.array([0.8, 1.5, 6.0])
    for k in range(45):  # 15 frames still, 10 frames of swing (0.08 m/frame), 20 frames still
        if k < 15:
            heel = stance_a
        elif k < 25:
            heel = stance_a + (stance_b - stance_a) * (k - 14) / 10 + np.array([0, -0.1, 0])
        else:
            heel = stance_b
        T = _pose([0.08 * k, 0, 0])
        points += f.observe(_keypoints({29: heel}, T, rng), T, K, np.tile(heel, (4, 1)))
    points += f.miss()
    assert len(points) == 2
    for (_, X, _), truth in zip(points, (stance_a, stance_b)):
        assert np.linalg.norm(X - truth) < 0.15


def test_an_unconfident_landmark_or_a_missed_frame_ends_a_run():
    rng = np.random.default_rng(2)
    cfg = StanceConfig(min_frames=6)
    f = FootTriangulator(cfg)
    heel = np.array([0.0, 1.5, 6.0])
    got = []
    for k in range(8):
        T = _pose([0.15 * k, 0, 0])
        got += f.observe(_keypoints({29: heel}, T, rng), T, K, np.tile(heel, (4, 1)))
    kp = _keypoints({29: heel}, T, rng)
    kp[29, 2] = 0.1  # not confident: the run of 8 frames ends here
    got += f.observe(kp, T, K, np.tile(heel, (4, 1)))
    assert len(got) == 1
    for k in range(3):
        T = _pose([0.05 * k, 0, 0])
        got += f.observe(_keypoints({29: heel}, T, rng), T, K, np.tile(heel, (4, 1)))
    assert f.miss() == []  # a run of 3 frames is too short to emit
    assert all(len(f.runs[i].rays) == 0 for i in FOOT_LANDMARKS)


def test_a_stance_point_moves_a_person_too_far_along_the_ray_to_its_foot_and_learns_the_bias():
    """A person believed 10 % too far (the image's depth bias, s unknown) and a triangulated heel
    at the true foot: the root moves onto the truth along the ray, and s takes up the bias."""
    cfg = RF.RootFilterConfig()
    T = torch.eye(4).expand(1, 4, 4)
    true_p = torch.tensor([[0.2, 0.5, 6.0]])  # pelvis, camera frame = W
    off = torch.tensor([[0.05, 0.9, 0.1]])  # the heel from the pelvis
    r_C = true_p * 1.1  # the image puts the person 10 % too far
    var = torch.tensor([[0.02**2, 0.02**2, 0.4**2]])
    b = RF.birth(r_C, var, T, cfg)
    X = true_p + off
    b2, ok = RF.foot_measurement(b, off * 1.1, X, torch.diag(torch.tensor([0.02, 0.02, 0.05]) ** 2)[None], cfg)
    assert bool(ok[0])
    before = float((b.x[0, :3] - true_p[0]).norm())
    after = float((b2.x[0, :3] - true_p[0]).norm())
    assert before > 0.5 and after < 0.15
    assert float(b2.x[0, 6]) > 0.03  # the image's distance was too large: s > 0
    assert float(b2.P[0, 2, 2]) < float(b.P[0, 2, 2]) / 4  # the depth is now known far better


def test_a_run_that_fits_a_still_point_away_from_the_tracked_foot_is_not_the_ground():
    """A heel seen still, but the tracked body puts that heel 1.5 m nearer: no point (a moving
    foot can fit one still point far from the foot); the same run with the body there gives one."""
    rng = np.random.default_rng(5)
    heel = np.array([0.0, 1.5, 6.0])
    for body, expect in ((heel - np.array([0, 0, 1.5]), 0), (heel * 1.05, 1)):
        f = FootTriangulator()
        points = []
        for k in range(20):
            T = _pose([0.08 * k, 0, 0])
            points += f.observe(_keypoints({29: heel}, T, rng), T, K, np.tile(body, (4, 1)))
        points += f.miss()
        assert len(points) == expect
