import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from glopro_cli.detect.anchors import ANCHORS, decode_detections, sigmoid, ssd_anchors
from glopro_cli.detect.nms import iou, weighted_nms


def test_anchor_count_is_2254_for_the_224_detector():
    assert ANCHORS.shape == (2254, 2)


def test_anchor_centres_follow_the_merged_feature_maps():
    # stride 8: 28x28 cells, 2 anchors each, row-major; the two anchors of a cell coincide
    np.testing.assert_allclose(ANCHORS[0], [0.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(ANCHORS[1], ANCHORS[0])
    np.testing.assert_allclose(ANCHORS[2], [1.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(ANCHORS[2 * 28], [0.5 / 28, 1.5 / 28])
    # stride 16 starts after 28*28*2 anchors
    np.testing.assert_allclose(ANCHORS[1568], [0.5 / 14, 0.5 / 14])
    # the three stride-32 layers are one 7x7 map with 6 anchors per cell
    start = 1568 + 14 * 14 * 2
    np.testing.assert_allclose(ANCHORS[start : start + 6], np.tile([0.5 / 7, 0.5 / 7], (6, 1)))
    np.testing.assert_allclose(ANCHORS[start + 6], [1.5 / 7, 0.5 / 7])
    np.testing.assert_allclose(ANCHORS[-1], [6.5 / 7, 6.5 / 7])
    assert ((ANCHORS > 0) & (ANCHORS < 1)).all()


def test_anchors_of_other_strides_count_cells_times_anchors():
    assert ssd_anchors(128, (8, 16), 2).shape == (16 * 16 * 2 + 8 * 8 * 2, 2)


def test_decoding_offsets_centres_and_keypoints_but_not_sizes():
    raw = np.zeros((2254, 12))
    raw[10] = [22.4, -11.2, 44.8, 22.4, 0, 0, 2.24, 0, 0, -2.24, 0, 0]
    boxes, kps, scores = decode_detections(raw, np.zeros(2254))
    a = ANCHORS[10]
    c = a + [0.1, -0.05]
    np.testing.assert_allclose(boxes[10], [c[0] - 0.1, c[1] - 0.05, c[0] + 0.1, c[1] + 0.05])
    np.testing.assert_allclose(kps[10, 0], a)
    np.testing.assert_allclose(kps[10, 1], a + [0.01, 0])
    np.testing.assert_allclose(kps[10, 2], a + [0, -0.01])
    np.testing.assert_allclose(scores, 0.5)


def test_sigmoid_survives_huge_logits():
    s = sigmoid(np.array([-1e4, 0.0, 1e4]))
    assert np.isfinite(s).all() and s[0] < 1e-30 and s[1] == 0.5 and s[2] == 1.0


boxes_st = st.tuples(st.floats(0, 100), st.floats(0, 100), st.floats(1, 50), st.floats(1, 50)).map(
    lambda t: np.array([t[0], t[1], t[0] + t[2], t[1] + t[3]])
)


@settings(max_examples=60, deadline=None)
@given(boxes_st, boxes_st)
def test_iou_is_symmetric_bounded_and_one_on_itself(a, b):
    ab, ba = iou(a, b)[0, 0], iou(b, a)[0, 0]
    assert abs(ab - ba) < 1e-12 and 0.0 <= ab <= 1.0
    assert abs(iou(a, a)[0, 0] - 1.0) < 1e-12


def test_weighted_nms_blends_overlapping_boxes_by_score():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.3, 0.8])
    kps = np.array([[[0, 0]], [[4, 0]], [[55, 55]]], float)
    b, s, k = weighted_nms(boxes, scores, kps, iou_threshold=0.3)
    assert len(b) == 2
    np.testing.assert_allclose(s, [0.9, 0.8])  # the best score of each cluster
    np.testing.assert_allclose(b[0], [0.25, 0, 10.25, 10])  # (0.9*0 + 0.3*1) / 1.2
    np.testing.assert_allclose(k[0, 0], [1.0, 0])
    np.testing.assert_allclose(b[1], boxes[2])


def test_weighted_nms_keeps_boxes_that_overlap_little():
    boxes = np.array([[0, 0, 10, 10], [8, 0, 18, 10]], float)  # IoU 2/18
    b, s, _ = weighted_nms(boxes, np.array([0.6, 0.7]))
    assert len(b) == 2 and s[0] == 0.7


def test_weighted_nms_of_nothing_is_empty():
    b, s, k = weighted_nms(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 4, 2)))
    assert b.shape == (0, 4) and s.shape == (0,) and k.shape == (0, 4, 2)
