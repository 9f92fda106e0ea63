import numpy as np
import pytest
import torch
from helpers import make_random_model_arrays, numpy_lbs, random_state

from glopro_cli.body.lbs import joints45, pose_chain, skin
from glopro_cli.body.model import default_model_path
from glopro_cli.body.state import BodyState


@pytest.fixture(params=["random", "open"])
def model_and_arrays(request):
    if request.param == "random":
        return request.getfixturevalue("random_model"), make_random_model_arrays()
    open_model = request.getfixturevalue("open_model")
    with np.load(default_model_path()) as z:
        arrays = {k: z[k].astype(np.float64) for k in z.files}
    return open_model, arrays


def test_zero_state_reproduces_template_and_rest_joints(model_and_arrays):
    model, arrays = model_and_arrays
    s = BodyState.neutral(1, dtype=torch.float64)
    J0 = arrays["J_regressor"][0] @ arrays["v_template"]
    s.r_CH = torch.tensor(J0)[None]  # root at the rest pelvis: no displacement at all
    posed = skin(model, s)
    assert np.allclose(posed.vertices[0].numpy(), arrays["v_template"], atol=1e-12)
    rest_joints = arrays["J_regressor"] @ arrays["v_template"]
    assert np.allclose(posed.joints[0, :24].numpy(), rest_joints, atol=1e-12)


def test_lbs_matches_an_independent_rodrigues_implementation(model_and_arrays):
    model, arrays = model_and_arrays
    s = random_state(3, seed=11)
    posed = skin(model, s)
    for b in range(3):
        p = s.map(lambda a, b=b: a[b : b + 1])
        J0 = torch.as_tensor(
            arrays["J_regressor"][0] @ (arrays["v_template"] + arrays["shapedirs"][:, :, :10] @ p.betas[0].numpy())
        )
        smpl = p.to_smpl(J0[None])
        verts, joints = numpy_lbs(
            arrays,
            p.betas[0].numpy(),
            smpl["body_pose"][0].numpy(),
            smpl["global_orient"][0].numpy(),
            smpl["transl"][0].numpy(),
        )
        assert np.abs(posed.vertices[b].numpy() - verts).max() < 1e-6
        assert np.abs(posed.joints[b, :24].numpy() - joints).max() < 1e-6


def test_joints45_without_the_mesh_equals_the_full_skin(random_model):
    s = random_state(2, seed=2)
    assert torch.allclose(joints45(random_model, pose_chain(random_model, s)), skin(random_model, s).joints)


def test_float32_and_float64_agree(open_model):
    s = random_state(2, seed=7)
    v64 = skin(open_model, s).vertices
    v32 = skin(open_model, s.map(lambda a: a.float())).vertices
    assert (v64 - v32.double()).abs().max() < 1e-5
