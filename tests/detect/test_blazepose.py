"""The real BlazePose models on real photographs and rendered wide shots."""

import numpy as np
import pytest
import skimage.data

from glopro_cli.errors import GloProError
from glopro_cli.keypoints import BLAZEPOSE33

L = {name: i for i, name in enumerate(BLAZEPOSE33)}


def _assert_sensible(d, image):
    assert 0.5 <= d.score <= 1.0
    assert d.keypoints.shape == (33, 3) and d.presence.shape == (33,) and d.kp_cov.shape == (33, 2, 2)
    assert ((d.keypoints[:, 2] >= 0) & (d.keypoints[:, 2] <= 1)).all()
    assert ((d.presence >= 0) & (d.presence <= 1)).all()
    # covariances: symmetric, positive definite, at least the half-cell floor, not absurd
    np.testing.assert_allclose(d.kp_cov, d.kp_cov.transpose(0, 2, 1))
    ev = np.linalg.eigvalsh(d.kp_cov)
    assert (ev > 0).all() and np.sqrt(ev.max()) < max(image.shape[:2])
    xy = d.keypoints[:, :2]
    np.testing.assert_allclose(d.bbox, np.concatenate([xy.min(0), xy.max(0)]))


def test_astronaut_is_one_person_with_face_and_shoulders_in_place(detector):
    img = skimage.data.astronaut()  # 512x512, upper body facing the camera
    dets = detector(img)
    assert len(dets) == 1
    d = dets[0]
    _assert_sensible(d, img)
    k = d.keypoints
    # face landmarks on the face (x 170-290, y 60-200 in this image)
    for name in ("nose", "left_eye", "right_eye", "mouth_left", "mouth_right"):
        x, y, v = k[L[name]]
        assert 170 < x < 290 and 60 < y < 200 and v > 0.9, name
    assert 200 < k[L["nose"], 0] < 255 and 115 < k[L["nose"], 1] < 160
    # she faces the camera: her left is on the image's right; eyes above the nose above the mouth
    assert k[L["left_eye"], 0] > k[L["nose"], 0] > k[L["right_eye"], 0]
    assert max(k[L["left_eye"], 1], k[L["right_eye"], 1]) < k[L["nose"], 1] < k[L["mouth_left"], 1]
    # shoulders below the chin, either side of the neck, well apart
    ls, rs = k[L["left_shoulder"]], k[L["right_shoulder"]]
    assert 200 < ls[1] < 320 and 200 < rs[1] < 320
    assert ls[0] > 270 and rs[0] < 180 and ls[0] - rs[0] > 120
    # elbows below the shoulders
    assert k[L["left_elbow"], 1] > ls[1] + 60 and k[L["right_elbow"], 1] > rs[1] + 60
    # the hips are below the bottom edge: she is cut off at the waist
    assert k[L["left_hip"], 1] > 450 and k[L["right_hip"], 1] > 450
    # the metric 3D landmarks, hip-centred in the image's axes: her shoulders above the hips,
    # her left one on the image's right, a human shoulder width apart, the nose above them
    w = d.world
    assert w.shape == (33, 3) and np.isfinite(w).all()
    lw, rw = w[L["left_shoulder"]], w[L["right_shoulder"]]
    assert lw[1] < -0.3 and rw[1] < -0.3 and lw[0] > rw[0]
    assert 0.25 < np.linalg.norm(lw - rw) < 0.5
    assert w[L["nose"], 1] < min(lw[1], rw[1])


@pytest.mark.parametrize("name", ["coffee", "chelsea", "rocket", "coins", "moon", "clock"])
def test_photographs_without_people_give_no_detection(detector, name):
    assert detector(getattr(skimage.data, name)()) == []


def test_every_small_person_of_a_wide_shot_is_found_with_tiles(detector, open_model):
    from detect_scenes import wide_shot

    img, _, gt = wide_shot(open_model, n_people=4, size=(1280, 720), person_px=80, seed=0)
    heights = gt[:, :, 1].max(1) - gt[:, :, 1].min(1)
    assert (heights > 55).all() and (heights < 100).all()  # the scene is what it claims
    detector.tiles = "auto"
    dets = detector(img)
    assert len(dets) == 4
    for p in range(4):
        lo, hi = gt[p].min(0), gt[p].max(0)
        hits = [
            d
            for d in dets
            if (d.bbox[:2] < lo + 10).all()
            and (d.bbox[2:] > hi - 10).all()
            and (d.bbox[2:] - d.bbox[:2]).max() < 2 * (hi - lo).max()
        ]
        assert len(hits) == 1, f"person {p}"
        d = hits[0]
        _assert_sensible(d, img)
        k = d.keypoints
        # upright: head above shoulders above hips above ankles
        assert k[L["nose"], 1] < k[L["left_shoulder"], 1] < k[L["left_hip"], 1] < k[L["left_ankle"], 1]
        # BlazePose hips land on the body model's hips (OpenPose 8 and 11) within a few pixels
        hips_gt = 0.5 * (gt[p, 8] + gt[p, 11])
        hips = 0.5 * (k[L["left_hip"], :2] + k[L["right_hip"], :2])
        assert np.linalg.norm(hips - hips_gt) < 0.15 * (hi - lo)[1]


def test_without_tiles_the_short_range_detector_misses_small_people(detector, open_model):
    from detect_scenes import wide_shot

    img, _, _ = wide_shot(open_model, n_people=4, size=(1280, 720), person_px=80, seed=0)
    detector.tiles = "off"
    try:
        assert len(detector(img)) < 4
    finally:
        detector.tiles = "auto"


def test_tracked_rois_follow_a_person_without_the_detector(model_dir):
    from glopro_cli.detect.blazepose import BlazePose

    img = skimage.data.astronaut()
    bp = BlazePose(track_rois=True, model_dir=model_dir, detect_every=100)
    first = bp(img)  # frame 0: the whole letterboxed frame (region 0) finds her
    ran = []
    real = bp._detect_region
    bp._detect_region = lambda im, region: (ran.append(region), real(im, region))[1]
    second = bp(img)
    assert ran == [bp.regions(512, 512)[1]]  # frame 1: one small tile, not where she is
    assert len(second) == 1  # the tracked ROI was enough
    assert np.linalg.norm(second[0].keypoints[L["nose"], :2] - first[0].keypoints[L["nose"], :2]) < 15
    bp.reset()
    ran.clear()
    bp(img)
    assert ran == [bp.regions(512, 512)[0]]  # after reset the schedule starts again


def test_bad_images_and_options_are_one_line_errors(detector, model_dir):
    from glopro_cli.detect.blazepose import BlazePose

    with pytest.raises(GloProError, match="8-bit"):
        detector(np.zeros((64, 64, 3), np.float32))
    with pytest.raises(GloProError, match="HxWx3"):
        detector(np.zeros((64, 64, 3, 2), np.uint8))
    with pytest.raises(GloProError, match="tiles"):
        BlazePose(tiles="many", model_dir=model_dir)
