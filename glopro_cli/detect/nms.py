"""Box overlap and weighted non-maximum suppression (BlazePose blends overlapping detections
instead of dropping them, which steadies the boxes and the alignment keypoints)."""

from __future__ import annotations

import numpy as np


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of boxes a (N, 4) and b (M, 4), x0 y0 x1 y1 -> (N, M)."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=-1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def weighted_nms(
    boxes: np.ndarray,
    scores: np.ndarray,
    keypoints: np.ndarray | None = None,
    iou_threshold: float = 0.3,
    max_out: int | None = None,
):
    """Weighted NMS: take the best remaining box, blend it with every remaining box that overlaps
    it by more than ``iou_threshold`` (score-weighted mean of boxes and keypoints), keep the best
    score, remove the cluster, repeat.

    boxes (N, 4), scores (N,), keypoints (N, K, 2) or None -> (boxes (M, 4), scores (M,),
    keypoints (M, K, 2) or None), best first.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    order = np.argsort(-scores, kind="stable")
    remaining = order
    out_b, out_s, out_k = [], [], []
    while remaining.size and (max_out is None or len(out_b) < max_out):
        best = remaining[0]
        ov = iou(boxes[best], boxes[remaining])[0]
        cluster = remaining[ov > iou_threshold]
        cluster = cluster if cluster.size else remaining[:1]
        w = scores[cluster] / scores[cluster].sum() if scores[cluster].sum() > 0 else None
        out_b.append(np.average(boxes[cluster], axis=0, weights=w))
        out_s.append(scores[best])
        if keypoints is not None:
            out_k.append(np.average(keypoints[cluster], axis=0, weights=w))
        remaining = remaining[ov <= iou_threshold]
        remaining = remaining[remaining != best]
    b = np.array(out_b).reshape(-1, 4)
    s = np.array(out_s)
    k = None if keypoints is None else np.array(out_k).reshape(-1, *np.shape(keypoints)[1:])
    return b, s, k
