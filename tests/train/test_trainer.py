"""The staged trainer runs each stage end to end on a tiny synthetic dataset, through the same
filter step as inference (fusion windows), and writes loadable, resumable checkpoints."""

import numpy as np
import pytest
import torch
from helpers import tiny_splits

from glopro_cli.models.checkpoint import load_checkpoint
from glopro_cli.train.trainer import TrainConfig, prepare_caches, train


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    tiny_splits(root, (("train", 5, 2), ("val", 6, 2)))
    base = TrainConfig(data_root=str(root), observations="gt", batch=4, steps_per_epoch=2, epochs=1, window=8, rollout=3)
    assert prepare_caches(base, "gt") == 4
    assert prepare_caches(base, "gt") == 0  # cached
    return root, base


def test_preparing_splits_that_hold_no_sequence_is_an_error_not_a_silent_no_op(tiny_data):
    from glopro_cli.errors import GloProError

    root, base = tiny_data
    cfg = TrainConfig(**{**base.__dict__, "train_split": "test", "val_split": "nope"})
    with pytest.raises(GloProError, match=r"no sequences in sequenceFiles/test/, sequenceFiles/nope/"):
        prepare_caches(cfg, "gt")


def test_a_split_named_as_train_and_validation_is_built_once(tmp_path):
    tiny_splits(tmp_path, (("val", 5, 2),))
    cfg = TrainConfig(data_root=str(tmp_path), observations="gt", train_split="val", val_split="val")
    assert prepare_caches(cfg, "gt") == 2  # two sequences, not four builds


@pytest.mark.parametrize("stage", ["image", "motion", "fusion"])
def test_each_stage_trains_and_writes_a_loadable_checkpoint(stage, tiny_data, tmp_path):
    root, base = tiny_data
    out = tmp_path / f"{stage}.pt"
    cfg = TrainConfig(**{**base.__dict__, "stage": stage, "out": str(out)})
    before = {k: v.clone() for k, v in load_checkpoint_or_new(cfg).items()}
    assert train(cfg, log=lambda m: None) == out
    model, extra = load_checkpoint(out)
    assert extra["epoch"] == 1 and extra["stage"] == stage
    log = (tmp_path / f"{stage}.csv").read_text().splitlines()
    assert len(log) == 2 and np.isfinite(float(log[1].split(",")[2]))
    # the stage's own parameters moved
    part = {"image": "image_model.", "motion": "motion_model.", "fusion": "fusion."}[stage]
    after = model.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith(part))


def load_checkpoint_or_new(cfg):
    from glopro_cli.models.glopro import GloPro

    torch.manual_seed(cfg.seed)
    return GloPro(cfg.model).state_dict()


def test_resume_continues_after_the_last_epoch(tiny_data, tmp_path):
    _, base = tiny_data
    out = tmp_path / "m.pt"
    cfg = TrainConfig(**{**base.__dict__, "stage": "motion", "out": str(out)})
    train(cfg, log=lambda m: None)
    logs = []
    train(TrainConfig(**{**cfg.__dict__, "epochs": 2, "resume": True}), log=logs.append)
    assert any("after epoch 1" in m for m in logs)
    assert load_checkpoint(out)[1]["epoch"] == 2
    assert len((tmp_path / "m.csv").read_text().splitlines()) == 3


@pytest.mark.parametrize("stage", ["image", "motion", "fusion"])
def test_stages_train_with_the_3d_joint_and_world_root_terms(stage, tiny_data, tmp_path):
    from glopro_cli.train.losses import LossWeights

    _, base = tiny_data
    out = tmp_path / f"{stage}.pt"
    cfg = TrainConfig(**{**base.__dict__, "stage": stage, "out": str(out), "loss": LossWeights(joints3d=1.0, root_world=1.0)})
    train(cfg, log=lambda m: None)
    assert np.isfinite(float((tmp_path / f"{stage}.csv").read_text().splitlines()[1].split(",")[2]))


def test_spike_guard_skips_an_outlier_batch_and_keeps_the_rest():
    from glopro_cli.train.trainer import SpikeGuard

    rng = np.random.default_rng(0)
    losses = list(-300 + 5 * rng.standard_normal(60))  # an NLL, below 0, noisy
    losses[40] = 1e8  # a near-zero variance met a large error
    losses[50] = -300 + 30  # high, but within 10 robust σ
    guard = SpikeGuard()
    kept = [guard.keep(x) for x in losses]
    assert kept.count(False) == 1 and not kept[40] and kept[50]
    assert guard.skipped == 1 and max(guard.recent) < 0  # the spike never joins the window


def test_training_skips_a_spiking_batch_and_says_so(tiny_data, tmp_path, monkeypatch):
    import glopro_cli.train.trainer as T

    _, base = tiny_data
    calls = {"n": 0}
    real = T.motion_loss

    def spiking(*a, **kw):
        calls["n"] += 1
        loss = real(*a, **kw)
        return loss.abs() * 1e6 if calls["n"] == 25 else loss  # far above the recent losses

    monkeypatch.setattr(T, "motion_loss", spiking)
    logs = []
    cfg = TrainConfig(**{**base.__dict__, "stage": "motion", "out": str(tmp_path / "m.pt"), "steps_per_epoch": 30})
    train(cfg, log=logs.append)
    assert calls["n"] == 30
    assert any("1 outlier batches skipped" in m for m in logs), logs


def test_an_image_stage_with_3d_landmarks_widens_its_init_and_trains_the_new_input(tiny_data, tmp_path):
    """``--set init=... --set model.image.world_landmarks=true``: the loaded lift model gains the
    3D-landmark input (zero weights: the same output at the start), and training moves them. The
    tiny data's observation caches get 3D landmarks here (the ``gt`` source has none), so the
    path from the cache through the batches to the new weights is the one that runs."""
    import dataclasses
    import shutil

    from glopro_cli.models.checkpoint import save_checkpoint
    from glopro_cli.models.glopro import GloPro
    from glopro_cli.models.image import WORLD_FEATURES

    src, base = tiny_data
    root = tmp_path / "data"
    shutil.copytree(src, root)
    rng = np.random.default_rng(0)
    for f in (root / "observations" / "gt").glob("*.npz"):
        with np.load(f) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["world"] = rng.normal(0, 0.4, (*arrays["found"].shape, 33, 3))
        np.savez(f, **arrays)
    torch.manual_seed(0)
    init = tmp_path / "init.pt"
    save_checkpoint(init, GloPro(base.model), {})
    model_cfg = dataclasses.replace(base.model, image=dataclasses.replace(base.model.image, world_landmarks=True))
    out = tmp_path / "image_wl.pt"
    cfg = TrainConfig(
        **{**base.__dict__, "data_root": str(root), "stage": "image", "init": str(init), "out": str(out), "model": model_cfg}
    )
    said = []
    train(cfg, log=said.append)
    assert any("3D landmarks" in m for m in said)
    model, _ = load_checkpoint(out)
    assert model.cfg.image.world_landmarks
    w = model.image_model.encoder.inp.weight
    assert w.shape[1] == 33 * 6 + 1 + WORLD_FEATURES
    assert w[:, -WORLD_FEATURES:].abs().max() > 0  # the new input's weights left zero: they trained
