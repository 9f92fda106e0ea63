import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from glopro_cli.geometry import se3
from glopro_cli.geometry.rotations import (
    quat_boxminus,
    quat_boxplus,
    quat_normalize,
    quat_to_rotmat,
    rotvec_to_quat,
    skew,
)

finite = st.floats(-3, 3, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
quat = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(lambda q: np.linalg.norm(q) > 0.1)


@given(q=quat, d=vec3)
@settings(max_examples=200, deadline=None)
def test_quat_boxminus_inverts_boxplus(q, d):
    d = torch.tensor(d)
    if d.norm() >= np.pi - 1e-3:  # beyond the shortest arc the rotation vector is not unique
        d = d / d.norm() * (np.pi - 0.1)
    q = quat_normalize(torch.tensor(q))
    back = quat_boxminus(quat_boxplus(q, d), q)
    assert torch.allclose(back, d, atol=1e-7)


def test_boxplus_is_a_left_perturbation():
    """Exp(dphi) ⊗ q: the perturbation rotates in the outer (parent) frame."""
    q = rotvec_to_quat(torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64))
    d = torch.tensor([0.1, 0.05, -0.2], dtype=torch.float64)
    R = quat_to_rotmat(quat_boxplus(q, d))
    expected = quat_to_rotmat(rotvec_to_quat(d)) @ quat_to_rotmat(q)
    assert torch.allclose(R, expected, atol=1e-12)


def test_skew_is_the_cross_product():
    a, b = torch.randn(5, 3, dtype=torch.float64), torch.randn(5, 3, dtype=torch.float64)
    assert torch.allclose((skew(a) @ b[..., None])[..., 0], torch.linalg.cross(a, b))


@given(q=quat, t=vec3, p=arrays(np.float64, (4, 3), elements=finite))
@settings(max_examples=100, deadline=None)
def test_se3_inverse_undoes_apply(q, t, p):
    T = se3.from_quat_trans(torch.tensor(q), torch.tensor(t))
    p = torch.tensor(p)
    assert torch.allclose(se3.apply(se3.inverse(T), se3.apply(T, p)), p, atol=1e-9)
    assert torch.allclose(se3.compose(T, se3.inverse(T)), torch.eye(4, dtype=T.dtype), atol=1e-9)


def test_se3_quat_trans_round_trip():
    q = quat_normalize(torch.tensor([0.1, 0.7, -0.2, 0.6], dtype=torch.float64))
    t = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    q2, t2 = se3.to_quat_trans(se3.from_quat_trans(q, t))
    assert torch.allclose(t2, t)
    assert torch.allclose(q2 * torch.sign(q2[3]), q * torch.sign(q[3]), atol=1e-12)


def test_the_lean_conversions_agree_with_roma():
    """The conversions the filter runs per frame are constant-matrix products here; roma is the
    reference (float64 and float32, angles from 1e-8 rad to near π, gradients included)."""
    import math

    import roma

    from glopro_cli.geometry.rotations import quat_conj, quat_product, quat_to_rotvec, rotmat_to_quat
    from glopro_cli.models.layers import rot6d_to_rotmat

    torch.manual_seed(0)
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-6)):
        q, p = roma.random_unitquat((400,), dtype=dtype), roma.random_unitquat((400,), dtype=dtype)
        torch.testing.assert_close(quat_to_rotmat(q), roma.unitquat_to_rotmat(q), atol=tol, rtol=0)
        torch.testing.assert_close(quat_product(p, q), roma.quat_product(p, q), atol=tol, rtol=0)
        torch.testing.assert_close(quat_conj(q), roma.quat_conjugation(q), atol=0, rtol=0)
        R = roma.unitquat_to_rotmat(q)
        mine, ref = rotmat_to_quat(R), roma.rotmat_to_unitquat(R)
        same_sign = torch.where((mine * ref).sum(-1, keepdim=True) < 0, -mine, mine)
        torch.testing.assert_close(same_sign, ref, atol=10 * tol, rtol=0)
        angles = torch.logspace(-8, math.log10(math.pi - 1e-3), 400, dtype=dtype)[:, None]
        v = torch.nn.functional.normalize(torch.randn(400, 3, dtype=dtype), dim=-1) * angles
        torch.testing.assert_close(rotvec_to_quat(v), roma.rotvec_to_unitquat(v), atol=tol, rtol=0)
        torch.testing.assert_close(quat_to_rotvec(q), roma.unitquat_to_rotvec(q, shortest_arc=True), atol=10 * tol, rtol=0)
        torch.testing.assert_close(quat_to_rotvec(rotvec_to_quat(v)), v, atol=10 * tol, rtol=0)
        six = torch.randn(400, 6, dtype=dtype)
        ref6 = roma.special_gramschmidt(six.reshape(400, 2, 3).transpose(-1, -2), epsilon=1e-8)
        torch.testing.assert_close(rot6d_to_rotmat(six), ref6, atol=tol, rtol=0)
    x = (torch.randn(8, 3, dtype=torch.float64) * 0.7).requires_grad_()
    assert torch.autograd.gradcheck(lambda a: quat_to_rotvec(quat_product(rotvec_to_quat(a), rotvec_to_quat(a))), (x,))
    zero = torch.zeros(2, 3, requires_grad=True)
    quat_to_rotvec(rotvec_to_quat(zero)).sum().backward()
    assert torch.isfinite(zero.grad).all()  # the identity has a finite gradient (the series branch)


def test_conversions_first_used_in_inference_mode_still_train():
    """The constant matrices are made once: if the tracker (inference mode) makes them first,
    a training step afterwards must still get a gradient through them."""
    from glopro_cli.geometry import rotations

    rotations._CONSTANTS.clear()
    with torch.inference_mode():
        quat_to_rotmat(torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=torch.float64))
    q = torch.tensor([[0.0, 0.0, 0.1, 1.0]], dtype=torch.float64, requires_grad=True)
    quat_to_rotmat(q).sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()
