import math

import pytest
import torch
from helpers import random_state

from glopro_cli.geometry import se3
from glopro_cli.models.checkpoint import load_checkpoint, save_checkpoint
from glopro_cli.models.fusion import kalman_fuse
from glopro_cli.models.gaussian import BodyGaussian
from glopro_cli.models.glopro import GloPro, GloProConfig
from glopro_cli.models.image import HMRImageModel, ImageInput, ImageModelConfig, LiftImageModel
from glopro_cli.models.layers import raw_to_state, state_to_raw
from glopro_cli.models.motion import MotionModel
from glopro_cli.train.losses import gaussian_kl_2d, nll


def _obs(B=4, image=False, seed=0):
    g = torch.Generator().manual_seed(seed)
    return ImageInput(
        keypoints=torch.randn(B, 33, 2, generator=g) * 0.3,
        kp_cov=torch.eye(2).expand(B, 33, 2, 2) * 1e-3,
        confidence=torch.rand(B, 33, generator=g),
        log_scale=torch.log(torch.rand(B, generator=g) * 0.5 + 0.2),
        R_VC=se3.from_quat_trans(torch.nn.functional.normalize(torch.randn(B, 4, generator=g), dim=-1), torch.zeros(B, 3))[
            :, :3, :3
        ],
        image=torch.rand(B, 3, 64, 64, generator=g) if image else None,
    )


def _check_gaussian(g: BodyGaussian, B: int):
    assert g.mean.betas.shape == (B, 10) and g.mean.theta.shape == (B, 23, 4)
    assert g.mean.r_CH.shape == (B, 3) and g.mean.q_CH.shape == (B, 4) and g.logvar.shape == (B, 85)
    assert torch.all(g.var > 0) and torch.isfinite(g.logvar).all()
    assert torch.allclose(g.mean.theta.norm(dim=-1), torch.ones(B, 23), atol=1e-5)


def test_lift_and_hmr_models_output_gaussians_with_positive_variances():
    _check_gaussian(LiftImageModel()(_obs()), 4)
    _check_gaussian(HMRImageModel(ImageModelConfig(kind="hmr", backbone_depth=18))(_obs(image=True)), 4)


def test_hmr_backbone_has_torchvision_module_names():
    sd = HMRImageModel(ImageModelConfig(kind="hmr", backbone_depth=50)).backbone.state_dict()
    for key in ("conv1.weight", "bn1.running_mean", "layer1.0.conv3.weight", "layer4.2.bn3.bias", "layer2.0.downsample.0.weight"):
        assert key in sd


def test_motion_model_outputs_a_gaussian_in_the_current_camera():
    m = MotionModel()
    s = random_state(3, seed=1, dtype=torch.float32)
    hist = [BodyGaussian(s, torch.full((3, 85), -5.0)) for _ in range(4)]
    T = se3.from_quat_trans(torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(3, 4), torch.zeros(3, 3))
    g = m(hist, torch.stack([T] * 4, 1), T)
    _check_gaussian(g, 3)
    # an untrained model starts from the constant-velocity guess: a still person stays put
    assert torch.allclose(g.mean.r_CH, s.r_CH, atol=1e-4)


def test_frame_change_and_its_inverse_round_trip():
    s = random_state(5, seed=2, dtype=torch.float64)
    g = BodyGaussian(s, torch.randn(5, 85, dtype=torch.float64))
    q = torch.nn.functional.normalize(torch.randn(5, 4, dtype=torch.float64), dim=-1)
    T = se3.from_quat_trans(q, torch.randn(5, 3, dtype=torch.float64))
    back = g.transformed(T).transformed(se3.inverse(T))
    assert torch.allclose(back.mean.r_CH, s.r_CH, atol=1e-10)
    assert torch.allclose((back.mean.q_CH * s.q_CH).sum(-1).abs(), torch.ones(5, dtype=torch.float64), atol=1e-10)
    # diagonal variances are not closed under rotation, but their sum (the trace) is preserved
    for sl in (slice(79, 82), slice(82, 85)):
        assert torch.allclose(g.transformed(T).var[:, sl].sum(-1), g.var[:, sl].sum(-1))


def test_motion_model_moves_states_into_the_body_frame_and_back():
    """With a moving camera, a still person seen from it is predicted still in the world."""
    m = MotionModel()
    s_W = random_state(1, seed=3, dtype=torch.float32)
    T_WC = [
        se3.from_quat_trans(
            torch.nn.functional.normalize(torch.tensor([[0.0, 0.05 * j, 0.0, 1.0]]), dim=-1), torch.tensor([[0.3 * j, 0.0, 0.0]])
        )
        for j in range(5)
    ]
    hist = [BodyGaussian(s_W, torch.full((1, 85), -6.0)).transformed(se3.inverse(T)) for T in T_WC[:4]]
    g = m(hist, torch.stack(T_WC[:4], 1), T_WC[4])
    g_W = g.transformed(T_WC[4])
    assert torch.allclose(g_W.mean.r_CH, s_W.r_CH, atol=1e-4)


def test_kalman_fusion_of_1d_gaussians_matches_the_closed_form():
    s = random_state(1, seed=4, dtype=torch.float64)
    mI, mM = s, s.boxplus(torch.full((1, 85), 0.1, dtype=torch.float64))
    vI, vM = 0.04, 0.01
    post, K, _ = kalman_fuse(
        BodyGaussian(mI, torch.full((1, 85), math.log(vI), dtype=torch.float64)),
        BodyGaussian(mM, torch.full((1, 85), math.log(vM), dtype=torch.float64)),
    )
    # 1-D: μ = (μ_I/σ_I² + μ_M/σ_M²) / (1/σ_I² + 1/σ_M²), σ² = 1 / (1/σ_I² + 1/σ_M²)
    mu = (0.0 / vI + 0.1 / vM) / (1 / vI + 1 / vM)
    assert torch.allclose(post.mean.betas - s.betas, torch.full((1, 10), mu, dtype=torch.float64))
    assert torch.allclose(post.mean.r_CH - s.r_CH, torch.full((1, 3), mu, dtype=torch.float64))
    assert torch.allclose(post.var, torch.full((1, 85), 1 / (1 / vI + 1 / vM), dtype=torch.float64))


def test_nll_equals_a_hand_computed_value():
    s = random_state(1, seed=5, dtype=torch.float64)
    e = torch.zeros(1, 85, dtype=torch.float64)
    e[0, 0], e[0, 80] = 0.2, -0.1
    logvar = torch.zeros(1, 85, dtype=torch.float64)
    logvar[0, 0], logvar[0, 80] = math.log(0.04), math.log(0.25)
    value = nll(BodyGaussian(s, logvar), s.boxplus(e))
    hand = 0.2**2 / 0.04 + math.log(0.04) + 0.1**2 / 0.25 + math.log(0.25)
    assert value.item() == pytest.approx(hand, rel=1e-9)


def test_kl_of_identical_gaussians_is_zero_and_positive_otherwise():
    m = torch.tensor([1.0, 2.0])
    S = torch.tensor([[2.0, 0.3], [0.3, 1.0]])
    assert gaussian_kl_2d(m, S, m, S).abs() < 1e-6
    assert gaussian_kl_2d(m, S, m + 1, S * 2) > 0


def test_raw_parametrisation_round_trips():
    s = random_state(4, seed=6, dtype=torch.float64)
    ls = torch.log(torch.tensor([0.2, 0.3, 0.5, 0.9], dtype=torch.float64))
    back = raw_to_state(state_to_raw(s, ls), ls)
    assert torch.allclose(back.r_CH, s.r_CH) and torch.allclose(back.betas, s.betas)
    assert torch.allclose((back.theta * s.theta).sum(-1).abs(), torch.ones(4, 23, dtype=torch.float64))


@pytest.mark.parametrize("variant", ["full", "no-world", "no-cov"])
def test_checkpoints_round_trip(variant, tmp_path):
    m = GloPro(GloProConfig(variant=variant))
    path = tmp_path / "m.pt"
    save_checkpoint(path, m, {"epoch": 3})
    m2, extra = load_checkpoint(path)
    assert extra["epoch"] == 3 and m2.cfg.variant == variant
    obs = _obs(2)
    a, b = m.eval().image_model(obs), m2.eval().image_model(obs)
    assert torch.equal(a.mean.r_CH, b.mean.r_CH) and torch.equal(a.logvar, b.logvar)
    blob = torch.load(path, weights_only=True)  # loadable without arbitrary pickles
    assert blob["format"] == "glopro-checkpoint"


def test_no_cov_variant_is_deterministic():
    m = GloPro(GloProConfig(variant="no-cov"))
    assert torch.all(m.image_model(_obs()).logvar == 0)
    assert m.motion_model.cfg.deterministic and m.cfg.motion.use_world


def _overfit(variant_deterministic: bool, steps: int = 400):
    torch.manual_seed(0)
    model = LiftImageModel(ImageModelConfig(hidden=128, blocks=1, deterministic=variant_deterministic))
    obs = _obs(8, seed=1)
    gt = random_state(8, seed=7, dtype=torch.float32)
    gt.r_CH = gt.r_CH + torch.tensor([0.0, 0.0, 2.0])
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(steps):
        loss = nll(model(obs), gt, deterministic=variant_deterministic).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses


def test_a_tiny_batch_can_be_overfit():
    """8 samples: the (non-negative) L2 loss of the deterministic variant falls by ≥ 90 %, and
    the NLL of the full model falls too (it is unbounded below, so no percentage applies)."""
    l2 = _overfit(True)
    assert l2[-1] < 0.1 * l2[0], (l2[0], l2[-1])
    full = _overfit(False, steps=150)
    assert full[-1] < full[0] - 100
