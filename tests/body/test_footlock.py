"""The foot lock (body.footlock): two-bone IK and planted feet on the emitted means."""

import numpy as np
import pytest
import torch

from glopro_cli.body.footlock import LEGS, FootLock, FootLockConfig, _rotation, flex_ik
from glopro_cli.body.lbs import pose_chain
from glopro_cli.body.state import BodyState, ErrSlices
from glopro_cli.geometry.rotations import rotvec_to_quat

UP_C = np.array([0.0, -1.0, 0.0])  # the camera's up (y points down in the image), T_WC = I


def _standing(body, rng) -> BodyState:
    """A mildly posed person 5 m ahead, both legs a little bent."""
    s = BodyState.neutral(1, dtype=torch.float64, depth=5.0)
    rv = rng.normal(0, 0.05, (1, 23, 3))
    rv[0, 3, 0] = rv[0, 4, 0] = 0.3  # knees (joints 4, 5) bent
    return BodyState(s.betas, rotvec_to_quat(torch.as_tensor(rv)), s.r_CH, s.q_CH)


def _moved(s: BodyState, dx: float) -> BodyState:
    return BodyState(s.betas, s.theta, s.r_CH + torch.tensor([[0.0, 0.0, dx]], dtype=s.r_CH.dtype), s.q_CH)


def _ankles(body, s: BodyState) -> np.ndarray:
    return pose_chain(body, s).joints24[0, [a for _, _, a in LEGS]].numpy()


def test_flex_ik_recovers_the_flexion_that_reached_a_target():
    rng = np.random.default_rng(3)
    for _ in range(20):
        u, v = np.array([1.0, 0, 0]), _rotation(np.array([0, 1.0, 0]), rng.normal(0, 0.1)) @ np.array([1.0, 0, 0])
        H = rng.normal(0, 0.1, 3)
        K = H + np.array([0.0, -0.42, 0.04]) + rng.normal(0, 0.03, 3)
        A = K + np.array([0.0, -0.40, -0.05]) + rng.normal(0, 0.03, 3)
        dh, dk = rng.uniform(-0.3, 0.3, 2)
        Rh = _rotation(u, dh)
        T = H + Rh @ (K - H) + Rh @ _rotation(v, dk) @ (A - K)
        got_h, got_k, R = flex_ik(H, K, A, T, u, v)
        assert (got_h, got_k) == pytest.approx((dh, dk), abs=1e-5)
        assert np.allclose(R, Rh @ _rotation(v, dk), atol=1e-5)


def test_a_standing_foot_stays_while_the_body_slides(open_model):
    """The raw body slides forward 1 cm a frame (the posture's short stride): the planted ankles move
    by the lock's strength less; the pelvis is untouched."""
    s0 = _standing(open_model, np.random.default_rng(0))
    cfg = FootLockConfig(strength=1.0, settle_frames=1)
    lock = FootLock(cfg)
    lock.apply(open_model, s0, np.eye(4), UP_C)  # the first frame: no speed yet, nothing planted
    first = _ankles(open_model, lock.apply(open_model, _moved(s0, 0.01), np.eye(4), UP_C))
    assert all(leg.pin is not None for leg in lock.legs)
    for k in range(2, 8):
        s = _moved(s0, 0.01 * k)
        out = lock.apply(open_model, s, np.eye(4), UP_C)
        assert torch.equal(out.r_CH, s.r_CH) and torch.equal(out.betas, s.betas)
        legs = [j - 1 for leg in LEGS for j in leg]
        others = [j for j in range(23) if j not in legs]
        assert torch.equal(out.theta[:, others], s.theta[:, others])  # only the legs move
        err = out.boxminus(s)[0, ErrSlices.theta].reshape(23, 3)
        assert err[:, 1:].abs().max() < 1e-9  # ... and only their flexion (the error's x)
        moved = _ankles(open_model, out) - first
        assert np.abs(moved[:, 2]).max() < 1e-4  # held along the walk
        assert np.abs(moved).max() < 2e-3  # (flexion alone leaves a sideways mm)
    # at strength 0.7 the ankle keeps 30 % of the raw slide
    lock = FootLock(FootLockConfig(strength=0.7, settle_frames=1))
    lock.apply(open_model, s0, np.eye(4), UP_C)
    lock.apply(open_model, _moved(s0, 0.01), np.eye(4), UP_C)
    out = lock.apply(open_model, _moved(s0, 0.03), np.eye(4), UP_C)
    moved = _ankles(open_model, out) - first
    assert np.allclose(moved[:, 2], 0.3 * 0.02, atol=1e-4)


def test_a_fast_foot_is_not_planted_and_a_lifted_one_is_released(open_model):
    s0 = _standing(open_model, np.random.default_rng(1))
    lock = FootLock(FootLockConfig(fade_frames=0))
    lock.apply(open_model, s0, np.eye(4), UP_C)  # the first frame: no speed yet, nothing planted
    fast = _moved(s0, 0.08)  # 8 cm a frame: swinging
    assert torch.equal(lock.apply(open_model, fast, np.eye(4), UP_C).theta, fast.theta)
    assert all(leg.pin is None for leg in lock.legs)
    slow = _moved(s0, 0.085)
    lock.apply(open_model, slow, np.eye(4), UP_C)
    assert all(leg.pin is not None for leg in lock.legs)  # both low and slow: both stand
    far = _moved(s0, 0.085 + 0.2)  # the body 20 cm on: past off_distance, the feet lift
    assert torch.equal(lock.apply(open_model, far, np.eye(4), UP_C).theta, far.theta)
    assert all(leg.pin is None for leg in lock.legs)


def test_the_lock_resumes_exactly_and_can_be_turned_off(open_model):
    s0 = _standing(open_model, np.random.default_rng(2))
    a, b = FootLock(), FootLock()
    for k in range(4):
        a.apply(open_model, _moved(s0, 0.005 * k), np.eye(4), UP_C)
    b.load_state_dict(a.state_dict())
    s = _moved(s0, 0.03)
    assert torch.equal(a.apply(open_model, s, np.eye(4), UP_C).theta, b.apply(open_model, s, np.eye(4), UP_C).theta)
    off = FootLock(FootLockConfig(enabled=False))
    for k in range(4):
        s = _moved(s0, 0.005 * k)
        assert off.apply(open_model, s, np.eye(4), UP_C) is s
    # no up axis, or a frame without a pose: nothing is held, and every lock ends
    assert a.apply(open_model, s, np.full((4, 4), np.nan), UP_C) is s
    assert all(leg.pin is None for leg in a.legs)


def test_an_unobserved_frame_ends_the_locks_and_keeps_the_last_change(open_model):
    s0 = _standing(open_model, np.random.default_rng(4))
    lock = FootLock(FootLockConfig(settle_frames=1))
    for k in range(4):
        last = lock.apply(open_model, _moved(s0, 0.01 * k), np.eye(4), UP_C)
    assert lock.flexion.any()
    # a gap: the filter holds the posture (the same θ, the root moves on); the written legs stay
    # the last written ones, and every lock ends
    held = lock.apply(open_model, _moved(s0, 0.1), np.eye(4), UP_C, observed=False)
    assert torch.equal(held.theta, last.theta)
    assert all(leg.pin is None for leg in lock.legs)


def test_the_legs_chain_is_the_skinning_chain(open_model):
    """footlock's numpy chain of the pelvis and legs equals body.lbs.pose_chain in W."""
    from glopro_cli.body.footlock import _leg_chain

    rng = np.random.default_rng(7)
    s = BodyState(
        torch.as_tensor(rng.normal(0, 1, (1, 10))),
        rotvec_to_quat(torch.as_tensor(rng.normal(0, 0.4, (1, 23, 3)))),
        torch.as_tensor([[0.3, -0.2, 4.0]]),
        rotvec_to_quat(torch.as_tensor(rng.normal(0, 1.0, (1, 3)))),
    )
    T = np.eye(4)
    T[:3, :3] = _rotation(np.array([0.0, 0.6, 0.8]), 0.7)
    T[:3, 3] = [1.0, 2.0, -3.0]
    X, R = _leg_chain(open_model, s, T)
    ch = pose_chain(open_model, s)
    for j in (0, 1, 2, 4, 5, 7, 8):
        assert np.allclose(X[j], T[:3, :3] @ ch.joints24[0, j].numpy() + T[:3, 3], atol=1e-12)
        assert np.allclose(R[j], T[:3, :3] @ ch.R_world[0, j].numpy(), atol=1e-12)
