"""The optional training terms on what the evaluation scores: the NLL of the propagated 3D joints
and of the root in W. Off by default (the objective is unchanged), right where on."""

import numpy as np
import torch

from glopro_cli.body.model import load_body_model
from glopro_cli.body.propagation import propagate_joints
from glopro_cli.body.state import ERR_DIM, BodyState, ErrSlices
from glopro_cli.geometry import se3
from glopro_cli.models.gaussian import BodyGaussian
from glopro_cli.train.losses import LossWeights, evaluated_terms, joints_nll, nll, root_world_nll


def _case(seed=0, B=3):
    gen = torch.Generator().manual_seed(seed)
    mean = BodyState.neutral(B, depth=4.0, dtype=torch.float64).boxplus(
        0.1 * torch.randn(B, ERR_DIM, generator=gen, dtype=torch.float64)
    )
    logvar = (-5 + torch.randn(B, ERR_DIM, generator=gen, dtype=torch.float64)).requires_grad_(True)
    gt = mean.boxplus(0.05 * torch.randn(B, ERR_DIM, generator=gen, dtype=torch.float64)).normalized()
    return BodyGaussian(mean.normalized(), logvar), gt


def test_default_weights_add_nothing():
    g, gt = _case()
    assert LossWeights().joints3d == 0 and LossWeights().root_world == 0
    assert evaluated_terms(g, gt, LossWeights()) == 0.0


def test_joint_nll_is_the_gaussian_nll_of_the_propagated_joints():
    body = load_body_model()
    g, gt = _case()
    got = joints_nll(body, g, gt)
    from glopro_cli.body.lbs import joints45, pose_chain

    mean, cov = propagate_joints(body, g.mean, g.var)
    e = (joints45(body, pose_chain(body, gt)) - mean).detach().numpy()
    C = cov.detach().numpy() + 1e-8 * np.eye(3)
    want = (np.einsum("bjc,bjc->bj", e, np.linalg.solve(C, e[..., None])[..., 0]) + np.linalg.slogdet(C)[1]).mean(-1)
    np.testing.assert_allclose(got.detach().numpy(), want, rtol=1e-6)
    got.sum().backward()
    assert torch.isfinite(g.logvar.grad).all() and g.logvar.grad.abs().sum() > 0


def test_root_nll_in_world_equals_its_camera_frame_terms():
    g, gt = _case(1)
    from glopro_cli.geometry.rotations import rotvec_to_quat

    q = rotvec_to_quat(torch.tensor([[0.3, -1.2, 0.7]], dtype=torch.float64)).expand(3, 4)
    T = se3.from_quat_trans(q, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64).expand(3, 3))
    w = root_world_nll(g, gt, T)
    e = (gt.r_CH - g.mean.r_CH).detach()
    lv = g.logvar[:, ErrSlices.r_CH].detach()
    torch.testing.assert_close(w.detach(), (e * e * torch.exp(-lv) + lv).sum(-1), rtol=1e-6, atol=1e-6)
    # so a weight on it reweights the r_CH terms of the 85-dim NLL
    assert torch.isfinite(nll(g, gt)).all()
