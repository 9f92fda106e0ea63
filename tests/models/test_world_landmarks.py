"""The landmark model's metric 3D landmarks as an input of the lift image model (issue 12,
item 5): decoding into the image's axes, into V, the widened model, rows without them, and the
caches that predate them."""

import math

import numpy as np
import pytest
import torch

from glopro_cli.data.caches import ensure_observations
from glopro_cli.data.observations import TrackObservations, cache_is_current, cache_path
from glopro_cli.detect.landmarks import Roi, world_landmarks
from glopro_cli.geometry.camera import Intrinsics
from glopro_cli.models.image import WORLD_FEATURES, ImageInput, ImageModelConfig, LiftImageModel, world_features
from glopro_cli.models.inputs import lift_input


def _raw_world(points: np.ndarray) -> np.ndarray:
    raw = np.zeros((39, 3))
    raw[:33] = points
    return raw.reshape(-1)


def test_world_landmarks_turn_back_by_the_roi_angle():
    pts = np.zeros((33, 3))
    pts[0] = [0.0, -0.6, 0.1]  # the nose above the hips in the crop's axes, a little away
    upright = world_landmarks(Roi(100, 100, 200, 0.0), _raw_world(pts))
    np.testing.assert_allclose(upright[0], [0.0, -0.6, 0.1], atol=1e-12)
    # a crop rotated by +90°: its "up" (0, -1) points along (sin a, -cos a) = (1, 0) in the image
    turned = world_landmarks(Roi(100, 100, 200, math.pi / 2), _raw_world(pts))
    np.testing.assert_allclose(turned[0], [0.6, 0.0, 0.1], atol=1e-12)


def test_world_landmarks_enter_v_by_r_vc_and_missing_rows_stay_nan():
    K = Intrinsics(800.0, 800.0, 320.0, 240.0, 640, 480)
    rng = np.random.default_rng(0)
    kp = rng.uniform(300, 400, (2, 33, 2))
    kp[1] += 200  # a second person off the image centre: its V is turned away from C
    cov = np.tile(np.eye(2) * 4.0, (2, 33, 1, 1))
    box = np.concatenate([kp.min(1), kp.max(1)], 1)
    world = rng.normal(0, 0.4, (2, 33, 3))
    world[1, 5] = np.nan  # a row with a hole counts as having none
    x = lift_input(kp, cov, np.ones((2, 33)), box, K, world=world)
    expect = np.einsum("ij,kj->ki", x.R_VC[0].double().numpy(), world[0])
    np.testing.assert_allclose(x.world[0].double().numpy(), expect, atol=1e-5)
    f = world_features(x)
    assert f.shape == (2, WORLD_FEATURES)
    assert f[0, -1] == 1 and f[1, -1] == 0 and (f[1] == 0).all()
    assert lift_input(kp, cov, np.ones((2, 33)), box, K).world is None


def _inputs(B=5, world=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    R = torch.linalg.qr(torch.randn(B, 3, 3, generator=g))[0]
    R = R * torch.det(R)[:, None, None]
    return ImageInput(
        keypoints=torch.randn(B, 33, 2, generator=g) * 0.3,
        kp_cov=torch.eye(2).expand(B, 33, 2, 2) * 1e-3,
        confidence=torch.rand(B, 33, generator=g),
        log_scale=torch.log(torch.rand(B, generator=g) * 0.5 + 0.2),
        R_VC=R,
        world=torch.randn(B, 33, 3, generator=g) * 0.4 if world else None,
    )


def test_a_widened_model_starts_as_the_model_it_was_and_then_reads_the_3d_landmarks():
    torch.manual_seed(0)
    old = LiftImageModel(ImageModelConfig(hidden=64, blocks=1)).eval()
    x = _inputs()
    before = old(x)
    old.add_world_landmarks()
    assert old.cfg.world_landmarks and old.encoder.inp.in_features == 33 * 6 + 1 + WORLD_FEATURES
    after = old(x)
    torch.testing.assert_close(after.mean.pack(), before.mean.pack())
    torch.testing.assert_close(after.logvar, before.logvar)
    with torch.no_grad():  # once the new weights move, the 3D landmarks change the output
        old.encoder.inp.weight[:, -WORLD_FEATURES:].normal_(0, 0.1)
    moved = old(x)  # (an untrained regressor's mean head is zero: the variances show it)
    assert not torch.allclose(moved.logvar, before.logvar)
    # rows without 3D landmarks (a detections JSON without them) still give finite Gaussians
    bare = old(_inputs(world=False))
    assert torch.isfinite(bare.mean.pack()).all() and torch.isfinite(bare.logvar).all()


def test_training_hides_the_3d_landmarks_of_some_rows_and_inference_never():
    torch.manual_seed(1)
    m = LiftImageModel(ImageModelConfig(hidden=64, blocks=1, world_landmarks=True, world_dropout=0.5))
    with torch.no_grad():
        m.encoder.inp.weight[:, -WORLD_FEATURES:].normal_(0, 0.1)
    x = _inputs(B=64)
    hidden = x.rows(slice(None))
    hidden.world = None
    m.eval()
    seen, bare = m(x).logvar, m(hidden).logvar
    m.train()
    mixed = m(x).logvar
    like_bare = torch.isclose(mixed, bare, atol=1e-5).all(-1)
    like_seen = torch.isclose(mixed, seen, atol=1e-5).all(-1)
    assert (like_bare | like_seen).all()
    assert 15 <= int(like_bare.sum()) <= 49  # about half of 64 rows hidden


def test_image_inputs_with_and_without_3d_landmarks_join():
    a, b = _inputs(B=2), _inputs(B=3, world=False)
    j = ImageInput.cat([a, b])
    assert j.world.shape == (5, 33, 3)
    assert torch.isfinite(j.world[:2]).all() and torch.isnan(j.world[2:]).all()
    assert ImageInput.cat([b, b]).world is None


def test_a_landmark_cache_without_3d_landmarks_is_rebuilt(tmp_path, monkeypatch):
    from glopro_cli.data import caches

    seq_dir = tmp_path / "sequenceFiles" / "val"
    seq_dir.mkdir(parents=True)
    (seq_dir / "s_000.pkl").write_bytes(b"")
    monkeypatch.setattr(caches, "sequence_files", lambda root, split: [seq_dir / "s_000.pkl"])
    monkeypatch.setattr(caches, "read_3dpw", lambda f: type("S", (), {"name": "s_000"})())
    built = []

    def build(f, source, detector, seed=0):
        built.append(f)
        path = cache_path(tmp_path, source, "s_000")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, kp=np.zeros((1, 2, 33, 2)), world=np.zeros((1, 2, 33, 3)))

    monkeypatch.setattr(caches, "build_observations", build)
    monkeypatch.setitem(__import__("sys").modules, "glopro_cli.detect.blazepose", type("M", (), {"BlazePose": object}))
    old = cache_path(tmp_path, "landmarks", "s_000")
    old.parent.mkdir(parents=True)
    np.savez(old, kp=np.zeros((1, 2, 33, 2)))  # written before the 3D landmarks were kept
    assert not cache_is_current(old, "landmarks")
    assert ensure_observations(tmp_path, ["val"], "landmarks") == 1 and len(built) == 1
    assert cache_is_current(old, "landmarks")
    assert ensure_observations(tmp_path, ["val"], "landmarks") == 0  # current now: kept
    gt = cache_path(tmp_path, "gt", "s_000")
    gt.parent.mkdir(parents=True)
    np.savez(gt, kp=np.zeros((1, 2, 33, 2)))
    assert cache_is_current(gt, "gt")  # gt observations never have 3D landmarks


@pytest.mark.parametrize("with_world", [True, False])
def test_track_observations_pass_their_3d_landmarks_to_the_inputs(with_world):
    K = Intrinsics(800.0, 800.0, 320.0, 240.0, 640, 480)
    rng = np.random.default_rng(2)
    N = 3
    kp = rng.uniform(280, 360, (N, 33, 2))
    world = rng.normal(0, 0.4, (N, 33, 3)) if with_world else None
    o = TrackObservations(
        kp,
        np.tile(np.eye(2), (N, 33, 1, 1)),
        np.ones((N, 33)),
        np.concatenate([kp.min(1), kp.max(1)], 1),
        np.ones(N, bool),
        world,
    )
    x = o.inputs(K)
    assert (x.world is not None) == with_world
