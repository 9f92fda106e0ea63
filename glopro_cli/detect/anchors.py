"""SSD anchors of the BlazePose detector and the decoding of its raw outputs.

The detector (224×224 input) predicts, per anchor, 12 numbers: box centre x, y, width, height
and 4 keypoints (x, y), all in input pixels relative to the anchor, plus one score logit.
"""

from __future__ import annotations

import numpy as np

INPUT_SIZE = 224
STRIDES = (8, 16, 32, 32, 32)
ANCHORS_PER_LAYER = 2
N_KEYPOINTS = 4  # 0 hip centre, 1 full-body scale/rotation point, 2 shoulder centre, 3 upper-body point


def ssd_anchors(input_size: int = INPUT_SIZE, strides=STRIDES, per_layer: int = ANCHORS_PER_LAYER) -> np.ndarray:
    """Anchor centres (A, 2) in [0, 1] input coordinates, in the order of the model's outputs.

    Layers of equal stride are merged into one feature map with all their anchors at each cell
    (the model was trained that way), so strides 8, 16, 32, 32, 32 give 28²·2 + 14²·2 + 7²·6
    = 2,254 anchors for a 224 input. All anchors have the same fixed size 1, so only centres matter.
    """
    out = []
    i = 0
    while i < len(strides):
        j = i
        while j < len(strides) and strides[j] == strides[i]:
            j += 1
        n = per_layer * (j - i)
        side = int(np.ceil(input_size / strides[i]))
        ys, xs = np.meshgrid((np.arange(side) + 0.5) / side, (np.arange(side) + 0.5) / side, indexing="ij")
        cells = np.stack([xs.ravel(), ys.ravel()], 1)
        out.append(np.repeat(cells, n, axis=0))  # all anchors of a cell are consecutive
        i = j
    return np.concatenate(out).astype(np.float64)


ANCHORS = ssd_anchors()


def sigmoid(x: np.ndarray) -> np.ndarray:
    # clip: raw logits can reach ±1e3 on flat images and exp would overflow
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


def decode_detections(
    raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray = ANCHORS, input_size: int = INPUT_SIZE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw outputs (A, 12) and (A,) or (A, 1) -> boxes (A, 4) x0 y0 x1 y1, keypoints (A, 4, 2),
    scores (A,), all in [0, 1] input coordinates.

    Centres and keypoints are offsets from the anchor centre (``raw / input_size + anchor``);
    width and height are absolute sizes (``raw / input_size`` times the anchor size, which is 1),
    not offsets, so the anchor centre is not added to them.
    """
    r = raw_boxes.astype(np.float64) / input_size
    centre = r[:, 0:2] + anchors
    half = 0.5 * r[:, 2:4]
    boxes = np.concatenate([centre - half, centre + half], 1)
    kps = r[:, 4 : 4 + 2 * N_KEYPOINTS].reshape(-1, N_KEYPOINTS, 2) + anchors[:, None, :]
    return boxes, kps, sigmoid(raw_scores.reshape(-1).astype(np.float64))
