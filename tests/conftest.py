"""Shared fixtures: a small random SMPL-format model (with pose blend shapes, which the open
model lacks) and the shipped open model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from glopro_cli.body.joints import SMPL_PARENTS
from glopro_cli.body.model import BodyModel, load_body_model
from glopro_cli.body.state import BodyState

# A rough SMPL-like rest skeleton (metres, Y up, facing +Z) to hang random vertices on.
REST_JOINTS = np.array([
    [0.00, -0.22, 0.03], [0.07, -0.31, 0.02], [-0.07, -0.31, 0.02], [0.00, -0.11, 0.00],
    [0.10, -0.68, 0.02], [-0.11, -0.67, 0.02], [0.00, 0.03, 0.03], [0.09, -1.07, -0.03],
    [-0.09, -1.07, -0.03], [0.00, 0.08, 0.03], [0.11, -1.13, 0.09], [-0.12, -1.13, 0.10],
    [0.00, 0.30, 0.01], [0.08, 0.21, 0.01], [-0.08, 0.21, 0.01], [0.00, 0.38, 0.05],
    [0.17, 0.25, 0.01], [-0.17, 0.25, 0.01], [0.44, 0.23, -0.02], [-0.43, 0.23, -0.03],
    [0.71, 0.23, -0.02], [-0.70, 0.23, -0.03], [0.78, 0.22, -0.04], [-0.79, 0.22, -0.03],
])  # fmt: skip


def make_random_model_arrays(n_vertices: int = 300, seed: int = 0, posedirs: bool = True) -> dict:
    """SMPL-layout arrays of a random but well-formed model (float64)."""
    rng = np.random.default_rng(seed)
    owner = rng.integers(0, 24, n_vertices)
    v = REST_JOINTS[owner] + rng.normal(0, 0.04, (n_vertices, 3))
    d = np.linalg.norm(v[:, None] - REST_JOINTS[None], axis=-1)
    w = np.exp(-((d / 0.06) ** 2))
    w /= w.sum(1, keepdims=True)
    Jreg = np.exp(-((d.T / 0.05) ** 2))
    Jreg /= Jreg.sum(1, keepdims=True)
    faces = rng.integers(0, n_vertices, (2 * n_vertices, 3))
    kintree = np.stack([np.array(SMPL_PARENTS) % (2**32), np.arange(24)]).astype(np.int64)
    return {
        "v_template": v,
        "shapedirs": rng.normal(0, 0.01, (n_vertices, 3, 10)),
        "posedirs": rng.normal(0, 0.005, (n_vertices, 3, 207)) if posedirs else np.zeros((n_vertices, 3, 207)),
        "J_regressor": Jreg,
        "weights": w,
        "kintree_table": kintree,
        "f": faces,
        "extra_joint_vertex_ids": rng.choice(n_vertices, 21, replace=False),
    }


@pytest.fixture(scope="session")
def random_model_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("models") / "random_model.npz"
    np.savez(path, **make_random_model_arrays())
    return path


@pytest.fixture(scope="session")
def random_model(random_model_path) -> BodyModel:
    return load_body_model(random_model_path)


@pytest.fixture(scope="session")
def open_model() -> BodyModel:
    return load_body_model()


def random_state(batch: int, seed: int = 0, dtype=torch.float64, scale: float = 0.4) -> BodyState:
    g = torch.Generator().manual_seed(seed)
    s = BodyState.neutral(batch, dtype=dtype, depth=3.0)
    d = torch.randn(batch, 85, generator=g, dtype=dtype) * scale
    d[:, 79:82] *= 0.2
    return s.boxplus(d)
