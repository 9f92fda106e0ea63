"""The tracker's emitted means hold a standing person's feet still (body.footlock), leave the
pelvis and every variance as the filter gave them, and carry the locks through a resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import tracked_with

from glopro_cli.body.footlock import LEGS, FootLockConfig
from glopro_cli.body.lbs import joints45, pose_chain
from glopro_cli.body.state import BodyState
from glopro_cli.detect.detection import Detection
from glopro_cli.keypoints import JOINT_IDS, LANDMARK_IDS
from glopro_cli.models.checkpoint import load_checkpoint
from glopro_cli.models.inputs import intrinsics_from_matrix
from glopro_cli.paths import weights_file
from glopro_cli.tracking.tracker import Tracker, TrackerConfig, tracking_numerics

FRAMES = 40


@pytest.fixture(scope="module")
def standing(open_model):
    """A person standing 5 m ahead of a static, level camera 1.6 m up (W: y up); the 2D
    landmarks jitter by 2 px, so the raw estimate's feet wander from frame to frame."""
    s = BodyState.neutral(1, dtype=torch.float64, depth=5.0)
    j = joints45(open_model, pose_chain(open_model, s))[0].numpy()
    j[:, 1] -= j[29:35, 1].min()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.diag([-1.0, -1.0, 1.0]), [0.0, 1.6, 0.0]
    xc = (j - T[:3, 3]) @ T[:3, :3]
    rng = np.random.default_rng(5)
    dets = []
    for _ in range(FRAMES):
        uv = xc[:, :2] / xc[:, 2:] * 900.0 + [480, 360] + rng.normal(0, 2.0, (len(j), 2))
        kp = np.zeros((33, 3))
        kp[list(LANDMARK_IDS), :2] = uv[list(JOINT_IDS)]
        kp[list(LANDMARK_IDS), 2] = 0.95
        box = np.concatenate([kp[list(LANDMARK_IDS), :2].min(0), kp[list(LANDMARK_IDS), :2].max(0)])
        dets.append(Detection(box, 0.9, kp, np.ones(33), np.tile(4.0 * np.eye(2), (33, 1, 1)), person=0))
    K = intrinsics_from_matrix(np.array([[900.0, 0, 480], [0, 900.0, 360], [0, 0, 1]]), 960, 720)
    return {"dets": dets, "T": T, "K": K, "model": load_checkpoint(weights_file("lift"))[0], "body": open_model}


def _run(sc, lock: bool, split: int | None = None):
    cfg = TrackerConfig(min_hits=1, association="given", foot_lock=FootLockConfig(enabled=lock))
    tracker = Tracker(sc["model"], sc["body"], sc["K"], cfg)
    rows = []
    with tracking_numerics():
        for k, det in enumerate(sc["dets"]):
            if k == split:  # a resumed tracker from here on
                state = tracker.state_dict()
                tracker = Tracker(sc["model"], sc["body"], sc["K"], cfg)
                tracker.load_state_dict(state)
            rows += [r for _, r in tracker.step(k, [det], sc["T"])]
    return rows


def _ankles_W(sc, rows) -> np.ndarray:
    R, c = sc["T"][:3, :3], sc["T"][:3, 3]
    out = []
    for r in rows:
        j = pose_chain(sc["body"], r.posterior.mean.map(lambda a: a.double())).joints24[0].numpy()
        out.append(j[[a for _, _, a in LEGS]] @ R.T + c)
    return np.array(out)  # (N,2,3)


def test_standing_feet_hold_still_and_nothing_else_changes(standing):
    free, held = _run(standing, False), _run(standing, True)
    assert len(free) == len(held) == FRAMES
    for a, b in zip(free, held):
        assert torch.equal(a.posterior.mean.r_CH, b.posterior.mean.r_CH)
        assert torch.equal(a.posterior.logvar, b.posterior.logvar)
        assert torch.equal(a.posterior.mean.betas, b.posterior.mean.betas)
    step_free = np.linalg.norm(np.diff(_ankles_W(standing, free), axis=0), axis=-1)[10:]
    step_held = np.linalg.norm(np.diff(_ankles_W(standing, held), axis=0), axis=-1)[10:]
    assert step_free.mean() > 0.002  # the raw feet do wander (else the test shows nothing)
    assert step_held.mean() < 0.5 * step_free.mean()


def test_the_locks_survive_a_resume_exactly(standing):
    whole, resumed = _run(standing, True), _run(standing, True, split=23)
    for a, b in zip(whole, resumed):
        assert torch.equal(a.posterior.mean.theta, b.posterior.mean.theta)


def test_track_records_the_lock_and_no_foot_lock_moves_only_the_legs(clip, tmp_path):
    """`glopro track`'s TrackOptions.foot_lock reaches the tracker and the file's config, and
    turning it off leaves every root, shape and variance as they were."""
    (on, cfg_on), (off, cfg_off) = (tracked_with(clip, tmp_path / f"{x}.h5", foot_lock=x) for x in (True, False))
    assert cfg_on["tracker"]["foot_lock"]["enabled"] and not cfg_off["tracker"]["foot_lock"]["enabled"]
    assert cfg_on["track"]["foot_lock"] and not cfg_off["track"]["foot_lock"]
    assert on["tracks"].keys() == off["tracks"].keys()
    moved = 0
    for tid, a in on["tracks"].items():
        b = off["tracks"][tid]
        for key in ("camera/root", "camera/transl_var", "camera/body_pose_var", "camera/betas", "camera/global_orient"):
            assert np.array_equal(a[key], b[key]), key
        moved += int((np.abs(a["camera/body_pose"] - b["camera/body_pose"]) > 1e-6).any(-1).any(-1).sum())
    assert moved > 0  # some rows had a planted foot
