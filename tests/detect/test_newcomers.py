"""The detector's schedule on video: a person stepping into view gets a confirmed track within
3 frames, and a person-shaped blob never does (issue 14)."""

import cv2
import numpy as np
import pytest
import torch

from glopro_cli.detect.blazepose import DETECT_EVERY, BlazePose
from glopro_cli.tracking.tracker import Tracker, tracking_numerics

APPEARS = 4  # the frame person 1 steps into view
WITHIN = 3  # a track confirmed at most this many frames after the person's first frame


def _tracker(open_model, K):
    from glopro_cli.models.checkpoint import load_checkpoint
    from glopro_cli.paths import weights_file

    model, _ = load_checkpoint(weights_file("lift"), map_location="cpu")
    return Tracker(model, open_model, K)


def _confirmed_boxes(detector, tracker, frames) -> dict[int, list[tuple[int, np.ndarray]]]:
    """Frame k -> the (track id, box) rows that exist (are confirmed) by frame k, causally."""
    seen: dict[int, list] = {}
    with tracking_numerics(), torch.inference_mode():
        for k, image in enumerate(frames):
            rows = tracker.step(k, detector(image), np.eye(4))
            seen[k] = [(tid, r.bbox) for tid, r in rows]
    return seen


def _covers(box, kp) -> bool:
    lo, hi = kp.min(0), kp.max(0)
    return bool((box[:2] < lo + 15).all() and (box[2:] > hi - 15).all())


def test_every_region_is_searched_once_every_detect_every_frames(model_dir):
    bp = BlazePose(model_dir=model_dir)
    ran: list[list] = []
    real = bp._detect_region
    bp._detect_region = lambda image, region: (ran[-1].append(region), real(image, region))[1]
    image = np.zeros((480, 640, 3), np.uint8)
    for _ in range(2 * DETECT_EVERY):
        ran.append([])
        bp(image)
    regions = bp.regions(640, 480)
    for k in range(DETECT_EVERY):  # each window of DETECT_EVERY frames covers every region once
        window = [r for frame in ran[k : k + DETECT_EVERY] for r in frame]
        assert sorted(window) == sorted(regions)
    assert max(len(f) for f in ran) <= -(-len(regions) // DETECT_EVERY)  # a share per frame, not all


def test_a_person_stepping_into_view_has_a_confirmed_track_within_3_frames(model_dir, open_model):
    from detect_scenes import wide_shot

    before, K, gt = wide_shot(open_model, n_people=2, size=(640, 360), person_px=90, seed=3, hidden=(1,))
    after, _, _ = wide_shot(open_model, n_people=2, size=(640, 360), person_px=90, seed=3)
    frames = [before] * APPEARS + [after] * (WITHIN + 2)
    seen = _confirmed_boxes(BlazePose(model_dir=model_dir), _tracker(open_model, K), frames)
    first = {p: min((k for k, rows in seen.items() if any(_covers(b, gt[p]) for _, b in rows)), default=None) for p in (0, 1)}
    assert first[0] is not None and first[0] <= WITHIN  # in view from frame 0
    assert first[1] is not None and first[1] <= APPEARS + WITHIN, f"person 1 confirmed at frame {first[1]}"
    # nothing but the two people
    assert all(any(_covers(b, gt[p]) for p in (0, 1)) for rows in seen.values() for _, b in rows)


def _blob_frame(rng) -> np.ndarray:
    """A person-shaped dark blob (body ellipse, round head, two legs) on grey noise: the
    detector scores it above 0.9, the landmark model's pose flag near 0."""
    img = (np.full((360, 640, 3), 120.0) + rng.normal(0, 12, (360, 640, 3))).clip(0, 255).astype(np.uint8)
    col, (cx, cy), h = (90, 70, 50), (320, 200), 90
    cv2.ellipse(img, (cx, cy), (h // 6, h // 3), 0, 0, 360, col, -1)
    cv2.circle(img, (cx, cy - h // 3 - h // 9), h // 9, col, -1)
    cv2.rectangle(img, (cx - h // 14, cy + h // 4), (cx - h // 30, cy + h // 2 + 10), col, -1)
    cv2.rectangle(img, (cx + h // 30, cy + h // 4), (cx + h // 14, cy + h // 2 + 10), col, -1)
    return img


def test_a_person_shaped_blob_is_never_a_confirmed_track(model_dir, open_model):
    from glopro_cli.geometry.camera import Intrinsics

    frames = [_blob_frame(np.random.default_rng(k)) for k in range(8)]  # static blob, fresh sensor noise
    bp = BlazePose(model_dir=model_dir)
    _, _, scores = bp.detect(frames[0])
    assert scores.size and scores.max() > 0.5  # the detector alone takes it for a person
    K = Intrinsics(fx=576.0, fy=576.0, cx=320.0, cy=180.0, width=640, height=360)
    seen = _confirmed_boxes(bp, _tracker(open_model, K), frames)
    assert not any(seen.values())


@pytest.mark.parametrize("share", [(0, 2), (1, 2)])
def test_a_share_of_the_regions_runs_only_those(model_dir, share):
    bp = BlazePose(model_dir=model_dir, track_rois=False)
    ran = []
    real = bp._detect_region
    bp._detect_region = lambda image, region: (ran.append(region), real(image, region))[1]
    bp.detect(np.zeros((480, 640, 3), np.uint8), share)
    assert ran == bp.regions(640, 480)[share[0] :: share[1]]
