import os
import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import make_random_model_arrays

from glopro_cli.body.joints import SMPL_EXTRA_JOINT_VERTEX_IDS
from glopro_cli.body.model import load_body_model
from glopro_cli.errors import GloProError


@pytest.fixture
def fake_chumpy(monkeypatch):
    """A stand-in ``chumpy.ch.Ch`` class so a test can write pickles shaped like SMPL's."""
    mod = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x
            self._cache = {"unrelated": 1}

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    mod.Ch = Ch
    monkeypatch.setitem(sys.modules, "chumpy", types.ModuleType("chumpy"))
    monkeypatch.setitem(sys.modules, "chumpy.ch", mod)
    return Ch


def _smpl_like_pickle(path, Ch, n_vertices=6890, protocol=2):
    a = make_random_model_arrays(n_vertices=n_vertices, seed=3)
    d = {
        "v_template": Ch(a["v_template"]),
        "shapedirs": Ch(np.concatenate([a["shapedirs"]] * 3, -1)),  # 30 betas, as SMPL 1.1 has 300
        "posedirs": Ch(a["posedirs"]),
        "weights": Ch(a["weights"]),
        "J_regressor": sp.csc_matrix(a["J_regressor"] * (a["J_regressor"] > 1e-3)),
        "kintree_table": a["kintree_table"],
        "f": a["f"].astype(np.uint32),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    path.write_bytes(pickle.dumps(d, protocol=protocol))
    return a


@pytest.mark.parametrize("protocol", [0, 2])
def test_chumpy_style_smpl_pickle_loads(tmp_path, fake_chumpy, protocol):
    path = tmp_path / "SMPL_FAKE.pkl"
    a = _smpl_like_pickle(path, fake_chumpy, protocol=protocol)
    m = load_body_model(path)
    assert m.n_vertices == 6890 and m.shapedirs.shape == (6890, 3, 10)
    assert np.allclose(m.v_template, a["v_template"])
    assert np.allclose(m.J_regressor, a["J_regressor"] * (a["J_regressor"] > 1e-3))
    assert m.parents[0] == -1
    assert tuple(m.extra_vertex_ids) == SMPL_EXTRA_JOINT_VERTEX_IDS  # official topology's ids


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_pickle_that_runs_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "SMPL_EVIL.pkl"
    path.write_bytes(pickle.dumps({"v_template": _Evil(marker)}, protocol=2))
    with pytest.raises(GloProError, match="refused to load global"):
        load_body_model(path)
    assert not marker.exists()


def test_pickle_with_other_classes_is_refused(tmp_path):
    path = tmp_path / "m.pkl"
    path.write_bytes(pickle.dumps({"v_template": __import__("collections").OrderedDict()}))
    with pytest.raises(GloProError, match="collections.OrderedDict"):
        load_body_model(path)


def test_npz_with_missing_keys_names_them(tmp_path):
    a = make_random_model_arrays()
    del a["weights"]
    path = tmp_path / "m.npz"
    np.savez(path, **a)
    with pytest.raises(GloProError, match="weights"):
        load_body_model(path)


def test_truncated_npz_is_a_one_line_error(tmp_path):
    path = tmp_path / "m.npz"
    np.savez(path, **make_random_model_arrays())
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(GloProError) as e:
        load_body_model(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


def test_open_model_has_the_documented_layout(open_model):
    info = open_model.info()
    assert 6000 <= info["vertices"] <= 7500
    assert info["betas"] == 10 and info["joints"] == 45 and not info["pose_blend_shapes"]
    v = open_model.v_template
    height = v[:, 1].max() - v[:, 1].min()
    assert 1.55 < height < 1.85  # a mean adult, Y up
    # facing +Z: the nose is in front of the head joint; +X is the subject's left
    nose = v[open_model.extra_vertex_ids[0]]
    head = open_model.J_regressor[15] @ v
    assert nose[2] > head[2]
    assert (open_model.J_regressor[16] @ v)[0] > 0.1  # left shoulder at +X
    assert np.allclose(open_model.weights.sum(1), 1, atol=1e-5)
    assert np.allclose(open_model.J_regressor.sum(1), 1, atol=1e-5)
