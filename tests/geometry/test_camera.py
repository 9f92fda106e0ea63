import torch

from glopro_cli.geometry.camera import (
    Intrinsics,
    pixel_rays,
    project,
    project_gaussian,
    project_jacobian,
)
from glopro_cli.geometry.virtual_camera import (
    crop_homography,
    virtual_camera_rotation,
    virtual_intrinsics,
)

K = torch.tensor([[1000.0, 0, 640], [0, 990.0, 360], [0, 0, 1]], dtype=torch.float64)


def test_projection_jacobian_matches_finite_differences():
    p = torch.tensor([[0.3, -0.4, 3.0], [-1.0, 0.2, 6.0]], dtype=torch.float64)
    J = project_jacobian(p, K)
    eps = 1e-6
    for a in range(3):
        dp = torch.zeros(3, dtype=torch.float64)
        dp[a] = eps
        num = (project(p + dp, K) - project(p - dp, K)) / (2 * eps)
        assert torch.allclose(J[..., a], num, rtol=1e-6, atol=1e-6)


def test_projected_gaussian_matches_samples_for_small_noise():
    g = torch.Generator().manual_seed(0)
    mean = torch.tensor([0.2, -0.1, 4.0], dtype=torch.float64)
    L = torch.tensor([[0.02, 0, 0], [0.005, 0.03, 0], [0.0, 0.01, 0.02]], dtype=torch.float64)
    cov = L @ L.T
    s = mean + torch.randn(200_000, 3, generator=g, dtype=torch.float64) @ L.T
    uv = project(s, K)
    m2, c2 = project_gaussian(mean, cov, K)
    assert torch.allclose(uv.mean(0), m2, atol=0.05)
    assert torch.allclose(torch.cov(uv.T), c2, rtol=0.03)


def test_pixel_rays_project_back_to_their_pixel():
    uv = torch.tensor([[10.0, 20.0], [640.0, 360.0], [1200.0, 700.0]], dtype=torch.float64)
    assert torch.allclose(project(pixel_rays(uv, K) * 5.0, K), uv)


def test_virtual_camera_looks_at_the_box_centre():
    c = torch.tensor([1100.0, 150.0], dtype=torch.float64)
    R_VC = virtual_camera_rotation(c, K)
    assert torch.allclose(R_VC @ R_VC.T, torch.eye(3, dtype=torch.float64), atol=1e-12)
    assert torch.isclose(torch.det(R_VC), torch.tensor(1.0, dtype=torch.float64))
    ray_V = R_VC @ pixel_rays(c, K)
    assert torch.allclose(ray_V, torch.tensor([0.0, 0, 1], dtype=torch.float64), atol=1e-12)


def test_point_keeps_its_ray_through_the_virtual_camera():
    """A 3D point seen in the virtual crop maps back (homography inverse) to its real pixel."""
    c = torch.tensor([300.0, 500.0], dtype=torch.float64)
    R_VC = virtual_camera_rotation(c, K)
    K_V = virtual_intrinsics(500.0, 224, dtype=torch.float64)
    H = crop_homography(R_VC, K, K_V)
    p_C = torch.tensor([[-0.8, 0.4, 3.0], [-0.7, 0.6, 3.2]], dtype=torch.float64)
    uv_C = project(p_C, K)
    uv_V = project(p_C @ R_VC.T, K_V)
    h = torch.cat([uv_C, torch.ones(2, 1, dtype=torch.float64)], 1) @ H.T
    assert torch.allclose(h[:, :2] / h[:, 2:], uv_V, atol=1e-8)


def test_intrinsics_validation_names_the_problem():
    assert Intrinsics(500, 500, 320, 240, 640, 480).problems() == []
    assert "positive" in Intrinsics(-1, 500, 320, 240, 640, 480).problems()[0]
    assert "outside" in Intrinsics(500, 500, 900, 240, 640, 480).problems()[0]
