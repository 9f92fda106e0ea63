import numpy as np
import torch
from helpers import random_state
from hypothesis import given, settings
from hypothesis import strategies as st

from glopro_cli.body.state import ERR_DIM, MEAN_DIM, BodyState, ErrSlices, MeanSlices, split_err


def test_layout_sizes_are_the_papers():
    assert (MEAN_DIM, ERR_DIM) == (109, 85)
    assert MeanSlices.q_CH.stop == 109 and ErrSlices.q_CH.stop == 85
    parts = split_err(torch.arange(85.0))
    assert parts["theta"].shape == (23, 3) and parts["q_CH"].tolist() == [82.0, 83.0, 84.0]


def test_pack_unpack_round_trip():
    s = random_state(3, seed=1)
    s2 = BodyState.unpack(s.pack())
    for a, b in zip((s.betas, s.theta, s.r_CH, s.q_CH), (s2.betas, s2.theta, s2.r_CH, s2.q_CH)):
        assert torch.equal(a, b)


@given(seed=st.integers(0, 10_000), scale=st.floats(0.0, 0.5))  # rotation vectors stay below π
@settings(max_examples=60, deadline=None)
def test_boxminus_inverts_boxplus(seed, scale):
    s = random_state(2, seed=seed)
    g = torch.Generator().manual_seed(seed + 1)
    d = torch.randn(2, 85, generator=g, dtype=torch.float64) * scale
    back = s.boxplus(d).boxminus(s)
    assert torch.allclose(back, d, atol=1e-8)


def test_boxplus_of_boxminus_recovers_the_state():
    a, b = random_state(4, seed=3), random_state(4, seed=4)
    c = b.boxplus(a.boxminus(b))
    assert torch.allclose(c.betas, a.betas) and torch.allclose(c.r_CH, a.r_CH)
    # same rotation up to quaternion sign
    assert torch.allclose((c.theta * a.theta).sum(-1).abs(), torch.ones(4, 23, dtype=torch.float64))


def test_to_smpl_translation_is_root_minus_rest_pelvis():
    s = random_state(1, seed=5)
    J0 = torch.tensor([[0.01, -0.2, 0.03]], dtype=torch.float64)
    p = s.to_smpl(J0)
    assert torch.allclose(p["transl"], s.r_CH - J0)
    assert p["body_pose"].shape == (1, 23, 3) and p["global_orient"].shape == (1, 3)
    assert np.all(p["body_pose"].norm(dim=-1).numpy() <= np.pi + 1e-9)
