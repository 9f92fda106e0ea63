"""Shared fixtures: a small random SMPL-format model (with pose blend shapes, which the open
model lacks) and the shipped open model."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from helpers import GAP, make_random_model_arrays

from glopro_cli.body.model import BodyModel, load_body_model
from glopro_cli.detect.json_io import write_detections
from glopro_cli.detect.sources import ThreeDPWSource
from glopro_cli.io.threedpw import read_3dpw
from glopro_cli.synth.scene import SynthConfig, make_sequence

# Under pytest-xdist (pyproject's addopts: two workers, one per core) each worker and the CLI
# processes it starts use one thread, so the workers do not fight over the cores.
if os.environ.get("PYTEST_XDIST_WORKER"):
    import torch

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)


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


# A short synthetic clip with GT-derived detections; person 0's detections are removed for the
# frames GAP (an occlusion the tracker must bridge with its motion model).
@pytest.fixture(scope="session")
def clip(tmp_path_factory, open_model):
    out = tmp_path_factory.mktemp("clip")
    cfg = SynthConfig(
        frames=72, persons=2, camera="handheld", resolution=(320, 240), seed=11, images=False, occluders=0, split="test"
    )
    make_sequence(open_model, cfg, 0, out, single=True)
    seq = read_3dpw(out / "sequenceFiles/test/synth_000.pkl")
    src = ThreeDPWSource(seq)
    frames = {}
    for k in range(seq.n_frames):
        dets = src(k)
        frames[k] = [d for d in dets if not (d.person == 0 and k in GAP)]
    write_detections(out / "dets.json", frames, 320, 240)
    return out
