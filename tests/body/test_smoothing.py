"""The emitted root orientation filtered in W (body.smoothing)."""

import numpy as np
import torch

from glopro_cli.body.smoothing import OrientationSmoother, OrientationSmoothingConfig
from glopro_cli.body.state import BodyState
from glopro_cli.geometry.rotations import quat_boxminus, quat_conj, quat_product, rotmat_to_quat, rotvec_to_quat


def _camera(k: int) -> np.ndarray:
    """T_WC of a camera that turns 2° a frame about its vertical axis and moves sideways."""
    a = np.deg2rad(2.0 * k)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [0.05 * k, 1.5, 0.0]
    return T


def _in_camera(q_WH: torch.Tensor, T_WC: np.ndarray, rng) -> BodyState:
    """A body with world orientation ``q_WH`` (4,) seen from ``T_WC``, its posture random."""
    q_WC = rotmat_to_quat(torch.as_tensor(T_WC[:3, :3]))
    s = BodyState.neutral(1, dtype=torch.float64, depth=4.0)
    theta = rotvec_to_quat(torch.as_tensor(rng.normal(0, 0.2, (1, 23, 3))))
    return BodyState(s.betas, theta, s.r_CH, quat_product(quat_conj(q_WC), q_WH)[None])


def _world(s: BodyState, T_WC: np.ndarray) -> torch.Tensor:
    return quat_product(rotmat_to_quat(torch.as_tensor(T_WC[:3, :3])), s.q_CH[0])


def test_a_still_body_seen_by_a_turning_camera_keeps_its_orientation():
    """Only the body's own turning is filtered: the camera's is undone exactly, and the
    position, posture and shape pass through."""
    rng = np.random.default_rng(0)
    q_WH = rotvec_to_quat(torch.tensor([0.1, 1.2, -0.2], dtype=torch.float64))
    sm = OrientationSmoother()
    for k in range(30):
        s = _in_camera(q_WH, _camera(k), rng)
        out = sm.apply(s, _camera(k))
        assert torch.allclose(out.q_CH, s.q_CH, atol=1e-9) or torch.allclose(out.q_CH, -s.q_CH, atol=1e-9)
        assert out.theta is s.theta and out.r_CH is s.r_CH and out.betas is s.betas


def test_frame_to_frame_noise_shrinks_and_a_steady_turn_is_followed():
    rng = np.random.default_rng(1)
    sm = OrientationSmoother(OrientationSmoothingConfig(alpha=0.3))
    raw_err, out_err = [], []
    for k in range(200):
        true = rotvec_to_quat(torch.tensor([0.0, 0.01 * k, 0.0], dtype=torch.float64))  # 0.57° a frame
        noisy = quat_product(true, rotvec_to_quat(torch.as_tensor(rng.normal(0, np.deg2rad(2.0), 3))))
        out = sm.apply(_in_camera(noisy, _camera(k), rng), _camera(k))
        if k >= 20:
            raw_err.append(quat_boxminus(noisy, true).norm().item())
            out_err.append(quat_boxminus(_world(out, _camera(k)), true).norm().item())
    # white noise through a one-pole filter of α = 0.3: its σ times √(α / (2 − α)) ≈ 0.42; the
    # lag behind a 0.01 rad/frame turn is (1 − α)/α × 0.01 ≈ 0.023 rad
    assert np.sqrt(np.mean(np.square(out_err))) < 0.7 * np.sqrt(np.mean(np.square(raw_err)))
    assert np.mean(out_err) < 0.05


def test_it_resumes_exactly_restarts_without_a_pose_and_can_be_turned_off():
    rng = np.random.default_rng(2)
    a, b = OrientationSmoother(), OrientationSmoother()
    for k in range(5):
        q = rotvec_to_quat(torch.as_tensor(rng.normal(0, 0.3, 3)))
        a.apply(_in_camera(q, _camera(k), rng), _camera(k))
    b.load_state_dict(a.state_dict())
    s = _in_camera(rotvec_to_quat(torch.tensor([0.0, 0.5, 0.0], dtype=torch.float64)), _camera(5), rng)
    assert torch.equal(a.apply(s, _camera(5)).q_CH, b.apply(s, _camera(5)).q_CH)
    # a frame without a camera pose passes through and restarts the filter: the next frame is its own
    assert a.apply(s, np.full((4, 4), np.nan)) is s and a.q_W is None
    assert torch.allclose(a.apply(s, _camera(6)).q_CH, s.q_CH, atol=1e-12)
    off = OrientationSmoother(OrientationSmoothingConfig(enabled=False))
    assert off.apply(s, _camera(0)) is s


def test_an_unseen_person_keeps_the_last_written_orientation():
    rng = np.random.default_rng(3)
    sm = OrientationSmoother()
    for k in range(5):
        q = rotvec_to_quat(torch.tensor([0.0, 0.2 * k, 0.0], dtype=torch.float64))
        last = _world(sm.apply(_in_camera(q, _camera(k), rng), _camera(k)), _camera(k))
    held = rotvec_to_quat(torch.tensor([0.0, 1.5, 0.0], dtype=torch.float64))  # the filter's own, elsewhere
    for k in range(5, 9):
        out = _world(sm.apply(_in_camera(held, _camera(k), rng), _camera(k), observed=False), _camera(k))
        assert quat_boxminus(out, last).norm() < 1e-9
