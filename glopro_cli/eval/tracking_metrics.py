"""Multi-object tracking metrics of person tracks against the GT persons of a sequence, computed
by the field's libraries, not here: py-motmetrics (CLEAR MOT: MOTA, ID switches, recall; the
identity measures IDF1, IDP, IDR) and TrackEval's HOTA where the ``trackeval`` package is
installed (its PyPI wheel requires the GUI ``opencv-python``, which clashes with this project's
``opencv-python-headless``, so it is not a dependency: ``pip install --no-deps trackeval``).

Pure functions of boxes and masks. A GT person at a frame is either a *target* (visible: the
tracker should report it), *ignored* (in the view but hidden, e.g. behind an occluder: a box
reported there is neither a hit nor a false positive, as MOTChallenge treats its distractors)
or absent (a box reported there is a false positive: a ghost). A track box matches a GT box at
IoU ≥ ``IOU_MIN``.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

IOU_MIN = 0.5  # the CLEAR-MOT / IDF1 match threshold on box IoU (MOTChallenge's)
COLUMNS = ("MOTA", "IDF1", "HOTA", "IDsw", "GT_coverage", "FP", "FN", "IDP", "IDR", "DetA", "AssA", "tracks", "gt_persons")


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A,4), (B,4) x0 y0 x1 y1 -> (A,B) IoU."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(hi - lo, 0, None).prod(-1)
    area = lambda x: np.clip(x[:, 2:] - x[:, :2], 0, None).prod(-1)  # noqa: E731
    union = area(a)[:, None] + area(b)[None] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


@dataclass
class FrameBoxes:
    """One frame after ignore regions are applied: GT target ids (G,) and boxes (G,4); track ids
    (H,) and boxes (H,4) (those matching an ignored GT person removed)."""

    gt_ids: np.ndarray
    gt_boxes: np.ndarray
    track_ids: np.ndarray
    track_boxes: np.ndarray


@dataclass
class SequenceBoxes:
    """A sequence's frames, after ignore regions (``sequence_boxes``)."""

    frames: list[FrameBoxes] = field(default_factory=list)


def sequence_boxes(
    gt_boxes: np.ndarray,
    gt_target: np.ndarray,
    gt_ignored: np.ndarray,
    tracks: dict[int, tuple[np.ndarray, np.ndarray]],
    image_size: tuple[int, int] | None = None,
) -> SequenceBoxes:
    """gt_boxes (P,N,4) px per GT person and frame; gt_target (P,N) bool (visible);
    gt_ignored (P,N) bool (in view but hidden); tracks: id -> (frame_index (R,), boxes (R,4)).
    Boxes are clipped to ``image_size`` (width, height) when given (a predicted box may run out
    of the image; one wholly outside claims nothing). A track box that matches (IoU ≥ IOU_MIN, one-to-one over all GT persons of the
    frame) an ignored GT person is dropped from that frame."""
    P, N = gt_target.shape
    clip = (lambda b: b) if image_size is None else (lambda b: np.clip(b, 0, [image_size[0], image_size[1]] * 2))
    by_frame: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(N)]
    for tid, (fi, boxes) in tracks.items():
        for k, b in zip(np.asarray(fi), np.asarray(boxes, np.float64)):
            if not (0 <= k < N and np.isfinite(b).all()):
                continue
            b = clip(b)
            if (b[2] - b[0]) * (b[3] - b[1]) >= 1.0:  # a box wholly outside the image claims nothing in it
                by_frame[int(k)].append((int(tid), b))
    out = SequenceBoxes()
    for k in range(N):
        tid = np.array([t for t, _ in by_frame[k]], np.int64)
        tb = np.stack([b for _, b in by_frame[k]]) if by_frame[k] else np.zeros((0, 4))
        people = np.nonzero(gt_target[:, k] | gt_ignored[:, k])[0]
        gb = clip(np.asarray(gt_boxes[people, k], np.float64))
        keep = np.ones(len(tid), bool)
        if len(people) and len(tid):
            iou = box_iou(gb, tb)
            rows, cols = linear_sum_assignment(-iou)
            for r, c in zip(rows, cols):
                if iou[r, c] >= IOU_MIN and gt_ignored[people[r], k] and not gt_target[people[r], k]:
                    keep[c] = False
        targets = people[gt_target[people, k]]
        out.frames.append(FrameBoxes(targets, clip(np.asarray(gt_boxes[targets, k], np.float64)), tid[keep], tb[keep]))
    return out


def _accumulator(seq: SequenceBoxes):
    import motmetrics as mm

    acc = mm.MOTAccumulator(auto_id=False)
    for k, f in enumerate(seq.frames):
        # the distances as py-motmetrics' iou_matrix gives them (1 - IoU, NaN: no match); its
        # own iou_matrix calls np.asfarray, which numpy 2 removed
        dist = 1.0 - box_iou(f.gt_boxes, f.track_boxes)
        dist[dist > 1 - IOU_MIN] = np.nan
        acc.update(f.gt_ids.tolist(), f.track_ids.tolist(), dist, frameid=k)
    return acc


def _trackeval_hota():
    """TrackEval's HOTA class, or None where the package is missing (its import prints a
    notice about optional datasets on stdout: kept off ours)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            from trackeval.metrics import HOTA
    except ImportError:
        return None
    return HOTA


def _hota_data(seq: SequenceBoxes) -> dict:
    """The per-sequence input of TrackEval's metrics: ids renumbered from 0, IoU similarities."""
    gt_all = sorted({int(i) for f in seq.frames for i in f.gt_ids})
    tr_all = sorted({int(i) for f in seq.frames for i in f.track_ids})
    g_of, t_of = {g: j for j, g in enumerate(gt_all)}, {t: j for j, t in enumerate(tr_all)}
    gt_ids, tr_ids, sims = [], [], []
    for f in seq.frames:
        gt_ids.append(np.array([g_of[int(i)] for i in f.gt_ids], int))
        tr_ids.append(np.array([t_of[int(i)] for i in f.track_ids], int))
        sims.append(box_iou(f.gt_boxes, f.track_boxes))
    return {
        "num_gt_dets": int(sum(len(g) for g in gt_ids)),
        "num_tracker_dets": int(sum(len(t) for t in tr_ids)),
        "num_gt_ids": len(gt_all),
        "num_tracker_ids": len(tr_all),
        "gt_ids": gt_ids,
        "tracker_ids": tr_ids,
        "similarity_scores": sims,
    }


MOTMETRICS = {  # our column -> py-motmetrics' metric name
    "MOTA": "mota",
    "IDF1": "idf1",
    "IDP": "idp",
    "IDR": "idr",
    "IDsw": "num_switches",
    "GT_coverage": "recall",  # matched GT person-frames / GT person-frames
    "FP": "num_false_positives",
    "FN": "num_misses",
    "gt_persons": "num_unique_objects",
}


def tracking_metrics(sequences: dict[str, SequenceBoxes]) -> dict[str, dict[str, float]]:
    """The metrics per sequence name and over all of them (key ``"OVERALL"``: the libraries'
    own combination of the sequences' events, not a mean of the rows). HOTA, DetA and AssA are
    the means over TrackEval's localisation thresholds α (NaN without trackeval)."""
    import motmetrics as mm

    names = list(sequences)
    accs = [_accumulator(sequences[n]) for n in names]
    mh = mm.metrics.create()
    summary = mh.compute_many(accs, metrics=list(MOTMETRICS.values()), names=names, generate_overall=True)
    out = {
        str(n): {col: float(summary.loc[n, m]) for col, m in MOTMETRICS.items()}
        for n in [*names, "OVERALL"]
        if n in summary.index
    }
    for n in names:  # distinct track ids reported in the GT frames (ids are per sequence)
        out[n]["tracks"] = float(len({int(i) for f in sequences[n].frames for i in f.track_ids}))
    if "OVERALL" in out:
        out["OVERALL"]["tracks"] = float(sum(out[n]["tracks"] for n in names))
    HOTA = _trackeval_hota()
    res = {}
    if HOTA is not None:
        metric = HOTA()
        res = {n: metric.eval_sequence(_hota_data(sequences[n])) for n in names}
        if res:
            res["OVERALL"] = metric.combine_sequences(res)
    for n, row in out.items():
        for col in ("HOTA", "DetA", "AssA"):
            row[col] = float(np.mean(res[n][col])) if n in res else float("nan")
    return out


SUMMARY_COLUMNS = ("MOTA", "IDF1", "HOTA", "IDsw", "GT_coverage", "FP", "FN", "tracks", "gt_persons")


def summary_lines(rows: list[dict]) -> list[str]:
    """summary.md's tracking table: per variant, the metrics over all its sequences (the
    ``_tracking`` entry the evaluation runner puts on each row); [] when there are none."""
    per_variant = {r["variant"]: r["_tracking"] for r in rows if "_tracking" in r}
    if not per_variant:
        return []
    lines = [
        "",
        f"## Tracking (py-motmetrics; HOTA: TrackEval), boxes matched at IoU ≥ {IOU_MIN}, over all sequences",
        "",
        "| variant | " + " | ".join(SUMMARY_COLUMNS) + " |",
        "|---|" + "---|" * len(SUMMARY_COLUMNS),
    ]
    for v, m in per_variant.items():
        cells = [
            "—" if np.isnan(m[c]) else (f"{m[c]:.0f}" if c in ("IDsw", "FP", "FN", "tracks", "gt_persons") else f"{m[c]:.3f}")
            for c in SUMMARY_COLUMNS
        ]
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    return lines
