"""Detector benchmark: BlazePose detector and landmark time per frame and per person on this CPU
(medians of repeats), and the detection rate on the synthetic demo clip against its ground truth.

    python benchmarks/bench_detect.py [--repeats 30] [--frames 300] [--json]

A ground-truth person counts in a frame when all 18 OpenPose keypoints are visible (confidence
1); it is found when a detection's box has IoU >= 0.3 with the keypoint box grown by 10 %, or
contains >= 80 % of the keypoints.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from glopro_cli.detect.blazepose import BlazePose
from glopro_cli.detect.landmarks import Roi
from glopro_cli.detect.nms import iou
from glopro_cli.detect.tiles import tile_regions
from glopro_cli.eval.bench import median_ms
from glopro_cli.io.threedpw import read_3dpw

DEMO = Path(__file__).resolve().parent.parent / "examples" / "demo"


def hit(det_box: np.ndarray, kp: np.ndarray) -> bool:
    """Whether a detection box (4,) finds the person with keypoints kp (18, 2)."""
    lo, hi = kp.min(0), kp.max(0)
    pad = 0.05 * (hi - lo)  # 10 % larger in each dimension
    gt = np.concatenate([lo - pad, hi + pad])
    inside = ((kp >= det_box[:2]) & (kp <= det_box[2:])).all(1).mean()
    return bool(iou(det_box, gt)[0, 0] >= 0.3 or inside >= 0.8)


def detection_rate(seq, frames, track: bool, tiles="auto") -> dict:
    bp = BlazePose(tiles=tiles, track_rois=track)
    P = seq.poses2d.shape[0]
    counted = found = false_pos = 0
    t = []
    for k, img in frames:
        t0 = time.perf_counter()
        dets = bp(img)
        t.append(time.perf_counter() - t0)
        used = set()
        for p in range(P):
            kp = seq.poses2d[p, k]  # (3, 18)
            if not (kp[2] == 1).all():
                continue
            counted += 1
            ok = [i for i, d in enumerate(dets) if hit(d.bbox, kp[:2].T)]
            if ok:
                found += 1
                used.update(ok)
        # detections matching no person with any keypoint in view
        for i, d in enumerate(dets):
            if i in used:
                continue
            near = False
            for p in range(P):
                kp = seq.poses2d[p, k]
                vis = kp[2] > 0
                near |= bool(vis.sum() >= 3 and hit(d.bbox, kp[:2, vis].T))
            false_pos += not near
    return {
        "track_rois": track,
        "tiles": tiles,
        "person_frames": counted,
        "found": found,
        "rate": found / max(counted, 1),
        "unmatched_detections": false_pos,
        "ms_per_frame_median": 1e3 * float(np.median(t)),
        "ms_per_frame_mean": 1e3 * float(np.mean(t)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    seq = read_3dpw(DEMO / "sequenceFiles" / "test" / "demo_000.pkl")
    frames = [(k, img) for k, img in seq.frames() if k < args.frames]
    bp = BlazePose(track_rois=False)
    img = frames[100][1]
    h, w = img.shape[:2]
    rows: dict = {"frame_size": [w, h]}
    region = tile_regions(w, h, "off")[0]
    rows["detector_ms_per_inference"] = median_ms(lambda: bp._detect_region(img, region), args.repeats)
    for tiles in ("off", "auto"):
        bp.tiles = tiles
        rows[f"detector_ms_per_frame_tiles_{tiles}"] = median_ms(lambda: bp.detect(img), max(5, args.repeats // 3))
        rows[f"detector_inferences_per_frame_tiles_{tiles}"] = len(tile_regions(w, h, tiles))
    bp.tiles = "auto"
    _, kps, _ = bp.detect(img)
    rois = [Roi.from_alignment(k[0], k[1]) for k in kps]
    rows["people_in_frame"] = len(rois)
    if rois:
        rows["landmark_ms_per_person"] = median_ms(lambda: bp.landmarks(img, rois[0]), args.repeats)
    rows["full_frame_call_ms_tiles_auto"] = median_ms(lambda: bp(img), max(5, args.repeats // 3))
    rows["demo"] = [detection_rate(seq, frames, track=True), detection_rate(seq, frames, track=False)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    for k, v in rows.items():
        print(f"{k:40s} {v}")


if __name__ == "__main__":
    main()
