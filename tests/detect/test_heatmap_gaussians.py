"""The landmark heatmaps' 2D Gaussians, computed for all landmarks at once, against the
definition written out one landmark at a time."""

import numpy as np

from glopro_cli.detect import landmarks as LM
from glopro_cli.detect.anchors import sigmoid


def _one_by_one(heatmap: np.ndarray, uv_crop: np.ndarray):
    """The docstring of ``heatmap_gaussians``, literally: each landmark's window clipped to the
    heatmap, its sigmoid weights, their mean and second moment."""
    h, w, L = heatmap.shape
    cell = np.array([LM.LANDMARK_INPUT / w, LM.LANDMARK_INPUT / h])
    pos = uv_crop[:L] / cell
    offs = np.arange(LM.HEATMAP_KERNEL) - LM.HEATMAP_KERNEL // 2
    unsure = LM.UNSURE_VAR_CELLS2 + LM.COV_FLOOR_CELLS2
    mean, cov, confident = pos.copy(), np.empty((L, 2, 2)), np.zeros(L, bool)
    for j in range(L):
        cols = [c for c in int(np.floor(pos[j, 0])) + offs if 0 <= c < w]
        rows = [r for r in int(np.floor(pos[j, 1])) + offs if 0 <= r < h]
        if not cols or not rows:
            cov[j] = np.eye(2) * unsure
            continue
        m, S = np.zeros(2), np.zeros((2, 2))
        cells = [(np.array([c + 0.5, r + 0.5]), sigmoid(heatmap[r, c, j])) for r in rows for c in cols]
        total = sum(p for _, p in cells)
        if total > 1e-9:
            m = sum(p * g for g, p in cells) / total
            S = sum(p * np.outer(g - m, g - m) for g, p in cells) / total
        confident[j] = max(p for _, p in cells) > LM.HEATMAP_MIN_CONFIDENCE
        if confident[j]:
            mean[j] = m
        cov[j] = S + np.eye(2) * (LM.COV_FLOOR_CELLS2 if confident[j] else unsure)
    return mean, cov, confident


def test_all_landmarks_at_once_match_the_definition_inside_at_the_edges_and_outside():
    rng = np.random.default_rng(0)
    for _ in range(40):
        heatmap = rng.normal(-3, 3, (64, 64, 33))
        heatmap[..., ::4] -= 300  # flat, far below 0.5: unsure landmarks
        uv = rng.uniform(-40, 300, (33, 2))  # some windows cut by the edge, some wholly outside
        for got, want in zip(LM.heatmap_gaussians(heatmap, uv), _one_by_one(heatmap, uv)):
            np.testing.assert_allclose(got, want, atol=1e-10, rtol=0)
