import pytest
import torch
from helpers import random_state

from glopro_cli.body.lbs import joints45, pose_chain, skin
from glopro_cli.body.propagation import (
    joints45_jacobian,
    monte_carlo,
    propagate_joints,
    propagate_joints_2d,
    vertex_jacobian,
)
from glopro_cli.geometry.camera import project


def _central_differences(fn, state, eps=1e-6):
    cols = []
    for d in range(85):
        e = torch.zeros(state.betas.shape[0], 85, dtype=torch.float64)
        e[:, d] = eps
        cols.append((fn(state.boxplus(e)) - fn(state.boxplus(-e))) / (2 * eps))
    return torch.stack(cols, -1)


@pytest.mark.parametrize("which", ["random", "open"])
def test_joint_jacobian_matches_finite_differences(which, request):
    model = request.getfixturevalue(f"{which}_model")
    s = random_state(2, seed=3)
    J = joints45_jacobian(model, pose_chain(model, s))
    num = _central_differences(lambda x: joints45(model, pose_chain(model, x)), s)
    scale = num.abs().amax(dim=(0, 1, 2), keepdim=True).clamp_min(1e-3)  # per column
    assert ((J - num).abs() / scale).max() < 1e-4


def test_vertex_jacobian_matches_finite_differences(random_model):
    """The random model has pose blend shapes, so their Jacobian term is checked too."""
    s = random_state(1, seed=4)
    J = vertex_jacobian(random_model, pose_chain(random_model, s))
    num = _central_differences(lambda x: skin(random_model, x).vertices, s)
    scale = num.abs().amax(dim=(0, 1, 2), keepdim=True).clamp_min(1e-3)
    assert ((J - num).abs() / scale).max() < 1e-4


def test_vertex_jacobian_of_a_subset_equals_rows_of_the_full(open_model):
    s = random_state(1, seed=5)
    chain = pose_chain(open_model, s)
    ids = torch.tensor([0, 17, 4000, 6000])
    assert torch.allclose(vertex_jacobian(open_model, chain, ids), vertex_jacobian(open_model, chain)[:, ids])


def test_linear_propagation_agrees_with_monte_carlo(open_model):
    s = random_state(1, seed=6, scale=0.3)
    g = torch.Generator().manual_seed(0)
    var = (torch.rand(1, 85, generator=g, dtype=torch.float64) * 0.8 + 0.2) * 0.02**2  # σ ≈ 1-2 cm / °
    mean, cov = propagate_joints(open_model, s, var)
    mc_mean, mc_cov = monte_carlo(open_model, s, var, 40_000, generator=g)
    assert (mean[0] - mc_mean).abs().max() < 3e-3  # second-order bias of the nonlinear mean
    # each joint's covariance within 5 % (Frobenius, relative)
    rel = torch.linalg.matrix_norm(cov[0] - mc_cov) / torch.linalg.matrix_norm(mc_cov)
    assert rel.max() < 0.05, rel.max()


def test_2d_propagation_is_the_projected_3d_gaussian(open_model):
    s = random_state(1, seed=8)
    var = torch.full((1, 85), 1e-4, dtype=torch.float64)
    K = torch.tensor([[900.0, 0, 320], [0, 900.0, 240], [0, 0, 1]], dtype=torch.float64)
    mean2, cov2 = propagate_joints_2d(open_model, s, var, K)
    mean3, _ = propagate_joints(open_model, s, var)
    assert torch.allclose(mean2, project(mean3, K))
    assert torch.all(torch.linalg.eigvalsh(cov2) > 0)


@pytest.mark.parametrize("posedirs", [False, True])
def test_quadratic_form_covariance_equals_the_jacobian_product(posedirs, tmp_path):
    """The fast covariance path (no 85-column Jacobian) gives exactly J diag(σ²) Jᵀ."""
    import numpy as np
    from helpers import make_random_model_arrays

    from glopro_cli.body import propagation as P
    from glopro_cli.body.model import load_body_model

    path = tmp_path / "m.npz"
    np.savez(path, **make_random_model_arrays(posedirs=posedirs))
    model = load_body_model(path)
    s = random_state(2, seed=9)
    var = torch.rand(2, 85, dtype=torch.float64) * 1e-3
    chain = pose_chain(model, s)
    for pts in (P.vertex_points(model, chain), P.joints45_points(model, chain)):
        mean, cov = P.propagate_points(model, chain, pts, var)
        ref = P.covariances(P.jacobian(model, chain, pts), var)
        assert torch.allclose(cov, ref, atol=1e-14, rtol=1e-10)
    assert torch.allclose(P.propagate_points(model, chain, P.vertex_points(model, chain), var)[0], skin(model, s).vertices)
