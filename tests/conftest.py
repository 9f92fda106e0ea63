"""Shared fixtures: a small random SMPL-format model (with pose blend shapes, which the open
model lacks) and the shipped open model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from glopro_cli.body.model import BodyModel, load_body_model
from helpers import make_random_model_arrays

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


