"""Track life and identity (tracking.tracker, tracking.reid): a person gone for 100 frames gets
their id back, a track whose person is visibly gone ends after ``max_vanished`` frames (sooner
than one that is occluded or out of view), a static object-like blob without landmark support
is never confirmed, and the lost-track memory survives a state_dict round trip exactly.

The tracker is stepped directly on the test clip's GT detections played forwards and back (a
ping-pong of its 72 frames), so a long sequence costs no rendering."""

from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch

from glopro_cli.detect.sources import ThreeDPWSource
from glopro_cli.io.intrinsics import read_intrinsics
from glopro_cli.io.threedpw import read_3dpw
from glopro_cli.io.tum import read_tum
from glopro_cli.models.checkpoint import load_checkpoint
from glopro_cli.paths import weights_file
from glopro_cli.tracking.tracker import Tracker, TrackerConfig, tracking_numerics

GONE = range(30, 130)  # person 0 has no detection here: 100 frames
N_FRAMES = 170


@pytest.fixture(scope="module")
def scene(clip, open_model):
    seq = read_3dpw(clip / "sequenceFiles/test/synth_000.pkl")
    src = ThreeDPWSource(seq)
    n = seq.n_frames
    order = [k % (2 * n - 2) for k in range(N_FRAMES)]
    order = [k if k < n else 2 * n - 2 - k for k in order]  # forwards, then backwards, ...
    traj = read_tum(clip / "traj.txt")
    K = read_intrinsics(clip / "intrinsics.json", (320, 240))
    model, _ = load_checkpoint(weights_file("lift"))
    return {"src": src, "order": order, "T_WC": traj.T_WC, "K": K, "model": model, "body": open_model}


def _detections(scene, k, drop=()):
    return [d for d in scene["src"](scene["order"][k]) if not (d.person == 0 and k in drop)]


def _run(scene, frames, drop=(), tracker=None, start=0):
    tracker = tracker or Tracker(scene["model"], scene["body"], scene["K"], TrackerConfig())
    rows = []
    with tracking_numerics():
        for k in range(start, frames):
            T = scene["T_WC"][scene["order"][k]]
            for tid, r in tracker.step(k, _detections(scene, k, drop), T):
                rows.append((tid, r.frame, r.observed, r.bbox.copy(), r.posterior.mean.r_CH.clone()))
    return tracker, rows


@pytest.fixture(scope="module")
def gone_run(scene):
    """The whole sequence with person 0 gone for 100 frames."""
    return _run(scene, N_FRAMES, drop=GONE)


def _person_ids(scene, rows):
    """The ids seen on person 0's and person 1's detections (by the box they carry)."""
    out = {0: set(), 1: set()}
    for tid, k, observed, box, _ in rows:
        if observed:
            for d in scene["src"](scene["order"][k]):
                if np.allclose(d.bbox, box):
                    out[d.person].add(tid)
    return out


def test_reidentification_after_a_100_frame_gap_keeps_the_id(scene, gone_run):
    tracker, rows = gone_run
    ids = _person_ids(scene, rows)
    assert len(ids[0]) == 1 and len(ids[1]) == 1 and ids[0] != ids[1]
    assert tracker.next_id == 2  # no third id was ever given
    (pid,) = ids[0]
    frames = sorted(k for tid, k, *_ in rows if tid == pid)
    assert frames[-1] == N_FRAMES - 1 and GONE[-1] + 1 in frames  # back right after the gap
    assert len(set(frames)) == len(frames)  # one row per frame for the id


def test_a_visibly_gone_track_ends_after_max_vanished_frames(scene, gone_run):
    cfg = TrackerConfig()
    _, rows = gone_run
    (pid,) = _person_ids(scene, rows)[0]
    predicted = [k for tid, k, observed, *_ in rows if tid == pid and not observed and k < GONE[-1]]
    # in plain view, no detection over its box: predicted for max_vanished frames, not max_age
    assert predicted == list(range(GONE[0], GONE[0] + cfg.max_vanished))
    assert cfg.max_vanished < cfg.filter.max_age


def test_a_predicted_box_counts_as_seen_only_in_view_and_unoccluded(scene):
    tracker = Tracker(scene["model"], scene["body"], scene["K"])
    box = np.array([100.0, 60.0, 140.0, 180.0])  # inside the 320x240 image
    assert tracker._should_be_seen(box, np.zeros((0, 4)))
    assert not tracker._should_be_seen(box + [300, 0, 300, 0], np.zeros((0, 4)))  # out of view
    person_in_front = np.array([[90.0, 50.0, 135.0, 200.0]])
    assert not tracker._should_be_seen(box, person_in_front)  # occluded
    far_away = np.array([[250.0, 50.0, 300.0, 200.0]])
    assert tracker._should_be_seen(box, far_away)


def test_a_static_blob_without_landmark_support_is_never_confirmed(scene):
    blob = _detections(scene, 0)[0]  # a person-shaped detection, frozen in place
    weak = copy.copy(blob)
    weak.support = 0.05  # Detection.support: the share of confident landmark heatmaps
    T = scene["T_WC"][0]
    with tracking_numerics():
        tracker = Tracker(scene["model"], scene["body"], scene["K"])
        rows = [row for k in range(30) for row in tracker.step(k, [weak], T)]
        assert rows == [] and tracker.next_id == 0
        # the same blob with a person's support is a (standing) person: confirmed after min_hits
        tracker = Tracker(scene["model"], scene["body"], scene["K"])
        rows = [row for k in range(5) for row in tracker.step(k, [blob], T)]
    assert tracker.next_id == 1 and len(rows) == 5


def test_the_lost_track_memory_survives_a_state_dict_round_trip(scene, gone_run):
    cut = 80  # inside the gap: person 0's track has ended and is remembered
    _, ref_rows = gone_run
    first, rows = _run(scene, cut, drop=GONE)
    assert len(first.lost) == 1
    sd = first.state_dict()
    buf = io.BytesIO()
    torch.save(sd, buf)
    buf.seek(0)
    resumed = Tracker(scene["model"], scene["body"], scene["K"])
    resumed.load_state_dict(torch.load(buf, weights_only=True))
    _, rest = _run(scene, GONE[-1] + 10, drop=GONE, tracker=resumed, start=cut)  # past the re-identification
    rows += rest
    assert any(tid == first.lost[0].id and k > GONE[-1] for tid, k, *_ in rest)
    ref_rows = ref_rows[: len(rows)]  # the reference's rows of the same steps
    assert [r[:3] for r in rows] == [r[:3] for r in ref_rows]
    for a, b in zip(rows, ref_rows):
        assert np.array_equal(a[3], b[3]) and torch.equal(a[4], b[4])


def test_a_detection_over_or_inside_a_stronger_one_is_the_same_person(scene):
    tracker = Tracker(scene["model"], scene["body"], scene["K"])
    a, b = _detections(scene, 0)[:2]  # two people
    part = copy.copy(a)  # a second, weaker box on a part of a's body
    x0, y0, x1, y1 = a.bbox
    part.bbox, part.score = np.array([x0, y0, x1, 0.5 * (y0 + y1)]), 0.6 * a.score
    assert tracker._distinct([part, a, b]) == [a, b]


def test_a_person_back_from_out_of_view_takes_over_their_searching_track(scene):
    # every predicted box counts as out of view (in_view > 1): person 0's track is predicted
    # through a 30-frame gap (< max_age) and, unseen for more than max_vanished frames, is only
    # found again by re-identification: the new track of person 0 takes its id, the old one ends
    cfg = TrackerConfig(in_view=1.01)
    tracker = Tracker(scene["model"], scene["body"], scene["K"], cfg)
    gap = range(20, 50)
    tracker, rows = _run(scene, 70, drop=gap, tracker=tracker)
    ids = _person_ids(scene, rows)
    assert len(ids[0]) == 1 and tracker.next_id == 2
    (pid,) = ids[0]
    frames = [k for tid, k, *_ in rows if tid == pid]
    assert frames == list(range(frames[0], 70))  # predicted through the gap, then the new track's rows: once each
    assert len([t for t in tracker.tracks if t.id == pid]) == 1
