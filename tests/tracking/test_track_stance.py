"""The tracker triangulates a standing person's feet from a camera that moves sideways
(models.stance): the stance points reach the world root filter, bring the depth onto the truth
where they land, and the runs in progress survive a state_dict round trip exactly."""

from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch

from glopro_cli.body.lbs import joints45, pose_chain
from glopro_cli.body.state import BodyState
from glopro_cli.detect.detection import Detection
from glopro_cli.keypoints import JOINT_IDS, LANDMARK_IDS
from glopro_cli.models import root_filter as RF
from glopro_cli.models.checkpoint import load_checkpoint
from glopro_cli.models.inputs import intrinsics_from_matrix
from glopro_cli.models.stance import StanceConfig
from glopro_cli.paths import weights_file
from glopro_cli.tracking.tracker import Tracker, TrackerConfig, tracking_numerics

N_FRAMES = 90
R_WC = np.diag([-1.0, -1.0, 1.0])  # W: y up; the camera looks along +z with its y axis down


@pytest.fixture(scope="module")
def scene(open_model):
    """A person standing 6 m ahead, feet on y = 0, and a camera 1.5 m up sliding 5 cm/frame."""
    s = BodyState.neutral(1, dtype=torch.float64, depth=6.0)
    j = joints45(open_model, pose_chain(open_model, s))[0].numpy()
    j[:, 1] -= j[29:35, 1].min()  # the soles on the floor
    K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
    rng = np.random.default_rng(0)
    frames = []
    for k in range(N_FRAMES):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R_WC, [-2.0 + 0.05 * k, 1.5, 0.0]
        xc = (j - T[:3, 3]) @ R_WC  # = R_CW (x − c)
        uv = xc[:, :2] / xc[:, 2:] * 1000.0 + [640, 360] + rng.normal(0, 1.0, (len(j), 2))
        kp = np.zeros((33, 3))
        kp[list(LANDMARK_IDS), :2] = uv[list(JOINT_IDS)]
        kp[list(LANDMARK_IDS), 2] = 0.95
        box = np.concatenate([kp[list(LANDMARK_IDS), :2].min(0), kp[list(LANDMARK_IDS), :2].max(0)])
        det = Detection(box, 0.9, kp, np.ones(33), np.tile(4.0 * np.eye(2), (33, 1, 1)), person=0)
        frames.append((det, T))
    model, _ = load_checkpoint(weights_file("lift"))
    pelvis = j[0]
    return {"frames": frames, "K": intrinsics_from_matrix(K, 1280, 720), "model": model, "body": open_model, "pelvis": pelvis}


def _run(scene, stance: bool, tracker=None, start=0, stop=N_FRAMES, ground="off"):
    """``ground`` off: nothing else measures the depth (with ``auto`` the plane from this
    person's own feet carries its stature, and competes)."""
    cfg = TrackerConfig(min_hits=1, stance=StanceConfig(enabled=stance), ground=ground)
    tracker = tracker or Tracker(scene["model"], scene["body"], scene["K"], cfg)
    rows = []
    with tracking_numerics():
        for k in range(start, stop):
            det, T = scene["frames"][k]
            for _, r in tracker.step(k, [copy.deepcopy(det)], T):
                rows.append((r.frame, r.posterior.mean.r_CH[0].double().numpy().copy()))
    return tracker, rows


def _depth_error(scene, rows, frames: range) -> float:
    """Mean |error| of the pelvis along the viewing ray over ``frames`` (mm)."""
    errs = []
    for frame, r_C in rows:
        if frame not in frames:
            continue
        T = scene["frames"][frame][1]
        truth_C = (scene["pelvis"] - T[:3, 3]) @ T[:3, :3]
        u = truth_C / np.linalg.norm(truth_C)
        errs.append(abs(float((r_C - truth_C) @ u)))
    return 1000 * float(np.mean(errs))


def test_stance_points_reach_the_root_filter_and_bring_the_depth_closer(scene, monkeypatch):
    calls = []
    measure = RF.foot_measurement

    def counted(*a, **kw):
        calls.append(1)
        return measure(*a, **kw)

    monkeypatch.setattr(RF, "foot_measurement", counted)
    _, with_points = _run(scene, True)
    assert len(calls) >= 1  # the heels and toes stand still all along
    n = len(calls)
    _, without = _run(scene, False)
    assert len(calls) == n  # disabled: no stance measurement
    # the first runs end at max_frames (60): from there the depth is the stance point's (the
    # image, 30 cm too far here, pulls it back over the next frames, until the next point)
    after = range(60, 65)
    assert _depth_error(scene, with_points, after) < 0.5 * _depth_error(scene, without, after)
    assert _depth_error(scene, with_points, range(0, 59)) == pytest.approx(_depth_error(scene, without, range(0, 59)))


def test_the_stance_runs_in_progress_survive_a_state_round_trip(scene):
    _, whole = _run(scene, True)
    first, head = _run(scene, True, stop=70)  # the second run of each landmark is under way
    buf = io.BytesIO()
    torch.save(first.state_dict(), buf)
    buf.seek(0)
    again = Tracker(scene["model"], scene["body"], scene["K"], TrackerConfig(min_hits=1, ground="off"))
    again.load_state_dict(torch.load(buf, weights_only=True))
    assert any(len(r.rays) for t in again.tracks for r in t.stance.runs.values())
    _, tail = _run(scene, True, tracker=again, start=70)
    assert [f for f, _ in head + tail] == [f for f, _ in whole]
    for (_, a), (_, b) in zip(head + tail, whole):
        np.testing.assert_array_equal(a, b)
