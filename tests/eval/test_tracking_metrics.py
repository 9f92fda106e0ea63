"""Tracking metrics (eval.tracking_metrics) on boxes whose answers are known: py-motmetrics'
MOTA, IDF1 and ID switches, a ghost box counted as a false positive, a box on a hidden person
ignored, boxes outside the image dropped; TrackEval's HOTA where it is installed."""

from __future__ import annotations

import numpy as np
import pytest

from glopro_cli.eval.tracking_metrics import sequence_boxes, tracking_metrics

N = 40
A = np.array([10.0, 10.0, 60.0, 110.0])
B = np.array([200.0, 10.0, 250.0, 110.0])


def _gt(target=None, ignored=None):
    boxes = np.stack([np.tile(A, (N, 1)), np.tile(B, (N, 1))])
    target = np.ones((2, N), bool) if target is None else target
    ignored = np.zeros((2, N), bool) if ignored is None else ignored
    return boxes, target, ignored


def _metrics(tracks, **gt):
    return tracking_metrics({"s": sequence_boxes(*_gt(**gt), tracks, (320, 240))})["s"]


def test_perfect_tracks_score_one_and_switch_never():
    m = _metrics({0: (np.arange(N), np.tile(A, (N, 1))), 1: (np.arange(N), np.tile(B, (N, 1)))})
    assert m["MOTA"] == 1.0 and m["IDF1"] == 1.0 and m["IDsw"] == 0 and m["GT_coverage"] == 1.0
    assert m["tracks"] == 2 and m["gt_persons"] == 2


def test_a_new_id_halfway_is_one_switch_and_costs_idf1():
    half = N // 2
    m = _metrics(
        {
            0: (np.arange(half), np.tile(A, (half, 1))),
            5: (np.arange(half, N), np.tile(A, (half, 1))),
            1: (np.arange(N), np.tile(B, (N, 1))),
        }
    )
    assert m["IDsw"] == 1 and m["GT_coverage"] == 1.0
    assert m["IDF1"] == pytest.approx(0.75)  # person A's best id covers half of its frames
    assert m["MOTA"] == pytest.approx(1 - 1 / (2 * N))


def test_a_ghost_is_a_false_positive_but_a_box_on_a_hidden_person_is_not():
    target, ignored = _gt()[1].copy(), np.zeros((2, N), bool)
    target[1, 20:], ignored[1, 20:] = False, True  # person B hidden behind something from frame 20
    ghost = np.tile([100.0, 100.0, 150.0, 200.0], (10, 1))  # a box on nothing
    m = _metrics(
        {0: (np.arange(N), np.tile(A, (N, 1))), 1: (np.arange(N), np.tile(B, (N, 1))), 2: (np.arange(10), ghost)},
        target=target,
        ignored=ignored,
    )
    assert m["FP"] == 10 and m["FN"] == 0  # B's predicted boxes while hidden count neither way


def test_a_box_outside_the_image_claims_nothing():
    outside = np.tile([400.0, 10.0, 450.0, 110.0], (N, 1))
    m = _metrics({0: (np.arange(N), np.tile(A, (N, 1))), 1: (np.arange(N), np.tile(B, (N, 1))), 2: (np.arange(N), outside)})
    assert m["FP"] == 0


def test_hota_from_trackeval():
    pytest.importorskip("trackeval")
    m = _metrics({0: (np.arange(N), np.tile(A, (N, 1))), 1: (np.arange(N), np.tile(B, (N, 1)))})
    assert m["HOTA"] == pytest.approx(1.0) and m["AssA"] == pytest.approx(1.0)
