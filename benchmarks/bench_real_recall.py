"""Detection recall and false positives by person height on real-photo clips and synthetic wide
shots (``clips.py``), time from a person's appearance to a detection and to a confirmed track,
and confirmed tracks on objects, for detector configurations given on the command line.

    python benchmarks/bench_real_recall.py                       # the defaults, all clips
    python benchmarks/bench_real_recall.py --config default --config track_rois=False \\
        --config tiles=192 --config detect_every=3 --json        # levers side by side
    python benchmarks/bench_real_recall.py --overlays /tmp/ov    # PNGs to look at

A ``--config`` is ``default`` or comma-separated ``key=value`` pairs: ``BlazePose`` keyword
arguments (``tiles``, ``track_rois``, ``detect_every``, ``min_support``, ...) and ``min_hits``
(the tracker's birth rule). Clips are made once under ``<cache>/bench/clips``.

Counting: a person counts in a frame when it is not ``partial`` and >= 90 % of its box is in the
frame; its height is the box's. A detection's box is its visible landmarks' box (visibility >
0.5), grown for the head; one-to-one matching (Hungarian) on IoU >= 0.4. An unmatched detection
is a false positive unless it overlaps a person that does not count (cut by an edge); it is
``on_object`` when it overlaps an annotated object. Appearance: a counted person that did not
count in the previous frame (k > 0); its delay is the frames until a detection (``detect``) and
until a confirmed track whose observed row matches it (``track``, causal: confirmation counts).
A confirmed track is a ghost when fewer than half of its observed rows match a person.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parent))

from clips import make_clips, read_gt  # noqa: E402
from real_material import bench_cache  # noqa: E402

from glopro_cli.detect.nms import iou  # noqa: E402

BINS = ((40, 60), (60, 90), (90, 150))
MATCH_IOU = 0.4
CONTAINED = 0.45  # the match score of a detection inside a person's box (see match_scores)
COUNT_VISIBLE = 0.9
TARGET_PX = 60  # people at least this tall: the recall and time-to-track targets


# -- configurations -----------------------------------------------------------------------------
def parse_config(spec: str) -> dict:
    """``default`` or ``key=value,...`` -> keyword arguments (ints, floats, True/False, a/b/c
    tuples, strings)."""
    if spec == "default":
        return {}
    out = {}
    for part in spec.split(","):
        key, _, raw = part.partition("=")
        if raw in ("True", "False"):
            value = raw == "True"
        elif "/" in raw or key == "tile_sides":  # a tuple, e.g. tile_sides=384/256
            value = tuple(float(x) for x in raw.split("/"))
        else:
            try:
                value = int(raw)
            except ValueError:
                try:
                    value = float(raw)
                except ValueError:
                    value = raw
        out[key.strip()] = value
    return out


# -- matching -----------------------------------------------------------------------------------
def det_box(d) -> np.ndarray:
    """The box of a detection's visible landmarks, grown by 12 % of its height above (the head
    top) and 5 % elsewhere: comparable with a box drawn by eye around what is in view."""
    kp = d.keypoints
    vis = kp[:, 2] > 0.5
    xy = kp[vis, :2] if vis.sum() >= 3 else kp[:, :2]
    lo, hi = xy.min(0), xy.max(0)
    w, h = hi - lo
    return np.array([lo[0] - 0.05 * w, lo[1] - 0.12 * h, hi[0] + 0.05 * w, hi[1] + 0.05 * h])


def visible_fraction(box, size) -> float:
    x0, y0, x1, y1 = box
    area = max(x1 - x0, 1e-6) * max(y1 - y0, 1e-6)
    cw = max(0.0, min(x1, size[0]) - max(x0, 0.0))
    ch = max(0.0, min(y1, size[1]) - max(y0, 0.0))
    return cw * ch / area


def frame_truth(gt: dict, k: int):
    """Frame ``k``: counted people [(item id, box)], ignored people boxes, object boxes."""
    counted, ignored, objects = [], [], []
    for it in gt["items"]:
        b = it["boxes"][k]
        if b is None:
            continue
        b = np.array(b)
        vf = visible_fraction(b, gt["size"])
        if vf <= 0:
            continue
        if it["kind"] == "object":
            objects.append(b)
        elif it["partial"] or vf < COUNT_VISIBLE:
            ignored.append(b)
        else:
            counted.append((it["id"], b))
    return counted, ignored, objects


def match_scores(boxes: np.ndarray, gt_boxes: np.ndarray) -> np.ndarray:
    """(D, G) IoU, raised to CONTAINED for a detection box lying >= 80 % inside a person's box
    and >= 60 % of its height (an upper body whose box holds an outstretched arm)."""
    M = iou(boxes, gt_boxes)
    lo = np.maximum(boxes[:, None, :2], gt_boxes[None, :, :2])
    hi = np.minimum(boxes[:, None, 2:], gt_boxes[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), -1)
    area = np.prod(boxes[:, 2:] - boxes[:, :2], -1)[:, None]
    tall = (boxes[:, None, 3] - boxes[:, None, 1]) >= 0.6 * (gt_boxes[None, :, 3] - gt_boxes[None, :, 1])
    return np.where((inter >= 0.8 * area) & tall, np.maximum(M, CONTAINED), M)


def match(boxes: list[np.ndarray], gt_boxes: list[np.ndarray]) -> dict[int, int]:
    """One-to-one detection -> GT index, score >= MATCH_IOU (Hungarian on ``match_scores``)."""
    if not boxes or not gt_boxes:
        return {}
    M = match_scores(np.stack(boxes), np.stack(gt_boxes))
    r, c = linear_sum_assignment(-M)
    return {int(i): int(j) for i, j in zip(r, c) if M[i, j] >= MATCH_IOU}


def _overlaps(b: np.ndarray, others: list[np.ndarray]) -> bool:
    if not others:
        return False
    o = np.stack(others)
    cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
    inside = (o[:, 0] <= cx) & (cx <= o[:, 2]) & (o[:, 1] <= cy) & (cy <= o[:, 3])
    return bool(inside.any() or (iou(b, o) > 0.2).any())


def bin_of(h: float) -> str | None:
    for lo, hi in BINS:
        if lo <= h < hi:
            return f"{lo}-{hi}"
    return None


# -- one configuration over one clip ------------------------------------------------------------
def detect_clip(folder: Path, kwargs: dict, step: int = 1) -> tuple[list[list | None], dict]:
    """The detector over the clip's video (as `glopro detect`/`track` decode it) -> detections
    per frame and timing {ms_per_frame, inferences_per_frame}. ``step`` > 1 (frame by frame
    detection only): every step-th frame, None for the others."""
    from glopro_cli.detect.blazepose import BlazePose
    from glopro_cli.io import video as video_io

    bp = BlazePose(**{k: v for k, v in kwargs.items() if k != "min_hits"})
    calls = {"n": 0}
    real = bp._detect_region

    def counting(image, region):
        calls["n"] += 1
        return real(image, region)

    bp._detect_region = counting
    dets, t = [], []
    for k, _t, rgb in video_io.frames(folder / "video.mp4"):
        if k % step:
            dets.append(None)
            continue
        t0 = time.perf_counter()
        dets.append(bp(rgb))
        t.append(time.perf_counter() - t0)
    return dets, {"ms_per_frame": 1e3 * float(np.mean(t)), "inferences_per_frame": calls["n"] / max(len(t), 1)}


def detect_clip_cached(folder: Path, kwargs: dict, spec: str, reuse: bool, step: int = 1):
    """``detect_clip``, its result kept in ``<clip>/dets_<spec>.pkl`` for ``--reuse`` (re-running
    the evaluation without the detector)."""
    import pickle

    path = folder / f"dets_{spec.replace('/', '_')}_step{step}.pkl"
    if reuse and path.is_file():
        return pickle.loads(path.read_bytes())
    out = detect_clip(folder, kwargs, step)
    path.write_bytes(pickle.dumps(out))
    return out


def track_clip(folder: Path, dets: list[list], min_hits: int) -> list[dict]:
    """The tracker of `glopro track` (static camera) over detections -> confirmed tracks as
    {"confirmed_at": frame, "rows": [(frame, observed, bbox)]}."""
    import torch

    from glopro_cli.body.model import load_body_model
    from glopro_cli.io.intrinsics import read_intrinsics
    from glopro_cli.models.checkpoint import load_checkpoint
    from glopro_cli.paths import weights_file
    from glopro_cli.tracking.tracker import Tracker, TrackerConfig, tracking_numerics

    gt = read_gt(folder)
    K = read_intrinsics(folder / "intrinsics.json", tuple(gt["size"]))
    model, _ = load_checkpoint(weights_file("lift"), map_location="cpu")
    tracker = Tracker(model, load_body_model(None), K, TrackerConfig(min_hits=min_hits))
    tracks: dict[int, dict] = {}
    with tracking_numerics(), torch.inference_mode():
        for k, frame_dets in enumerate(dets):
            for tid, row in tracker.step(k, frame_dets, np.eye(4)):
                t = tracks.setdefault(tid, {"confirmed_at": k, "rows": []})
                t["rows"].append((row.frame, bool(row.observed), np.asarray(row.bbox), row.keypoints2d))
    return list(tracks.values())


class _Row:
    """A track row seen as a detection (for the matching's box)."""

    def __init__(self, bbox, keypoints):
        self.bbox, self.keypoints = bbox, keypoints


def evaluate(gt: dict, dets: list[list], tracks: list[dict] | None) -> dict:
    """Recall and false positives by height bin, appearance delays, ghost tracks."""
    n = gt["frames"]
    ran = sum(d is not None for d in dets)
    stats = {b: {"counted": 0, "found": 0} for b in [f"{lo}-{hi}" for lo, hi in BINS]}
    fp = {"on_object": 0, "duplicate": 0, "other": 0}
    fp_by_bin = {b: 0 for b in stats}
    hit_frames: dict[int, set] = {}
    counted_frames: dict[int, list] = {}
    per_person: dict[int, list] = {}  # frames counted at >= TARGET_PX, found
    for k in range(n):
        if dets[k] is None:  # not run (--step)
            continue
        counted, ignored, objects = frame_truth(gt, k)
        boxes = [det_box(d) for d in dets[k]]
        m = match(boxes, [b for _, b in counted])
        for j, (pid, b) in enumerate(counted):
            h = b[3] - b[1]
            counted_frames.setdefault(pid, []).append((k, h))
            key = bin_of(h)
            found = j in m.values()
            if found:
                hit_frames.setdefault(pid, set()).add(k)
            if h >= TARGET_PX:
                pp = per_person.setdefault(pid, [0, 0])
                pp[0] += 1
                pp[1] += found
            if key:
                stats[key]["counted"] += 1
                stats[key]["found"] += found
        for i, b in enumerate(boxes):
            if i in m or _overlaps(b, ignored):
                continue
            if _overlaps(b, objects):
                fp["on_object"] += 1
            elif counted and (iou(b, np.stack([c for _, c in counted])) > 0.2).any():
                fp["duplicate"] += 1
            else:
                fp["other"] += 1
            key = bin_of(b[3] - b[1])
            if key:
                fp_by_bin[key] += 1
    out = {
        "frames": ran,
        "by_height": {b: {**s, "recall": s["found"] / s["counted"] if s["counted"] else None} for b, s in stats.items()},
        "false_positives": fp,
        "false_positives_by_height": fp_by_bin,
        "people_ge_60px": {f"{pid}: {gt['items'][pid]['what']}": f"{f}/{c}" for pid, (c, f) in sorted(per_person.items())},
    }
    # appearances: counted now, not counted in the previous frame
    events = []
    for pid, fr in counted_frames.items():
        frames = [f for f, _ in fr]
        heights = dict(fr)
        for f in frames:
            if f > 0 and (f - 1) not in heights and ran == n:
                run_end = f
                while run_end + 1 in heights:
                    run_end += 1
                ev = {"person": pid, "frame": f, "height": round(float(heights[f]), 1), "visible_frames": run_end - f + 1}
                hits = sorted(x for x in hit_frames.get(pid, ()) if f <= x <= run_end)
                ev["detect"] = hits[0] - f if hits else None
                events.append(ev)
    if tracks is not None:
        track_hits: dict[int, list] = {}
        ghosts = []
        for ti, t in enumerate(tracks):
            matched = 0
            observed = 0
            for f, obs, bbox, kp in t["rows"]:
                if not obs:
                    continue
                observed += 1
                counted, ignored, _ = frame_truth(gt, f)
                b = det_box(_Row(bbox, kp))
                m = match([b], [c for _, c in counted])
                if m:
                    matched += 1
                    track_hits.setdefault(counted[m[0]][0], []).append(max(f, t["confirmed_at"]))
                elif _overlaps(b, ignored):
                    matched += 1
            if observed and matched < 0.5 * observed:
                f0 = t["rows"][0][0]
                ghosts.append(
                    {"track": ti, "first_frame": f0, "observed_rows": observed, "box": np.round(t["rows"][0][2]).tolist()}
                )
        for ev in events:
            run_end = ev["frame"] + ev["visible_frames"] - 1
            times = [x for x in track_hits.get(ev["person"], []) if ev["frame"] <= x <= run_end]
            ev["track"] = min(times) - ev["frame"] if times else None
        out["confirmed_tracks"] = len(tracks)
        out["ghost_tracks"] = ghosts
    out["appearances"] = events
    return out


def summarise(per_clip: dict, kind: str) -> dict:
    """Pool the clips whose names start (``synth``) or do not start with ``synth``."""
    rows = [r for name, r in per_clip.items() if name.startswith("synth") == (kind == "synth")]
    if not rows:
        return {}
    by = {}
    for b in rows[0]["by_height"]:
        c = sum(r["by_height"][b]["counted"] for r in rows)
        f = sum(r["by_height"][b]["found"] for r in rows)
        by[b] = {"counted": c, "found": f, "recall": round(f / c, 3) if c else None}
    frames = sum(r["frames"] for r in rows)
    fp = {k: sum(r["false_positives"][k] for r in rows) for k in rows[0]["false_positives"]}
    target = [e for r in rows for e in r["appearances"] if e["height"] >= TARGET_PX]
    s = {
        "frames": frames,
        "by_height": by,
        "false_positives": fp,
        "false_positives_per_100_frames": round(100 * sum(fp.values()) / max(frames, 1), 2),
        "appearances_ge_60px": len(target),
        "detect_delay": [e["detect"] for e in target],
    }
    if "ghost_tracks" in rows[0]:
        s["track_delay"] = [e["track"] for e in target]
        s["confirmed_tracks"] = sum(r["confirmed_tracks"] for r in rows)
        s["ghost_tracks"] = sum(len(r["ghost_tracks"]) for r in rows)
    s["ms_per_frame"] = round(float(np.mean([r["ms_per_frame"] for r in rows])), 1)
    s["inferences_per_frame"] = round(float(np.mean([r["inferences_per_frame"] for r in rows])), 2)
    return s


def write_overlays(folder: Path, gt: dict, dets: list[list], tracks, out: Path, every: int) -> None:
    """PNG frames: counted people green, ignored orange, objects blue, detections red (their
    matching box) with landmark score and support, confirmed tracks' boxes yellow."""
    import cv2

    from glopro_cli.io import video as video_io

    out.mkdir(parents=True, exist_ok=True)
    rows_at: dict[int, list] = {}
    for ti, t in enumerate(tracks or []):
        for f, obs, bbox, _ in t["rows"]:
            if f >= t["confirmed_at"] or obs:
                rows_at.setdefault(f, []).append((ti, obs, bbox))

    def p(b):
        return (int(round(b[0])), int(round(b[1]))), (int(round(b[2])), int(round(b[3])))

    for k, _t, rgb in video_io.frames(folder / "video.mp4"):
        if k % every:
            continue
        img = np.ascontiguousarray(rgb[..., ::-1])
        counted, ignored, objects = frame_truth(gt, k)
        for _, b in counted:
            cv2.rectangle(img, *p(b), (0, 200, 0), 1)
        for b in ignored:
            cv2.rectangle(img, *p(b), (0, 160, 255), 1)
        for b in objects:
            cv2.rectangle(img, *p(b), (255, 120, 0), 1)
        for d in dets[k]:
            b = det_box(d)
            cv2.rectangle(img, *p(b), (0, 0, 255), 1)
            label = f"{d.landmark_score:.2f}/{d.support:.2f}"
            cv2.putText(img, label, p(b)[0], cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 0, 255), 1)
        for ti, obs, bbox in rows_at.get(k, []):
            cv2.rectangle(img, *p(bbox), (0, 230, 230) if obs else (0, 120, 120), 1)
            cv2.putText(img, f"T{ti}", (int(bbox[2]), int(bbox[1])), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 230, 230), 1)
        cv2.imwrite(str(out / f"{folder.name}_{k:04d}.png"), img)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", action="append", help="default, or key=value,... (repeatable)")
    ap.add_argument("--frames", type=int, default=72, help="frames per clip (30 fps)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--clips", default="astronaut,bus,zidane,synth", help="which clips (synth: the wide shot)")
    ap.add_argument("--no-track", action="store_true", help="detection only (no tracker, no track delays)")
    ap.add_argument("--overlays", type=Path, help="write overlay PNGs of the first configuration here")
    ap.add_argument("--overlay-every", type=int, default=6)
    ap.add_argument("--step", type=int, default=1, help="frame-by-frame configurations (track_rois=False): every N-th frame")
    ap.add_argument("--reuse", action="store_true", help="reuse the detections a previous run of a configuration kept")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    names = [c for c in args.clips.split(",") if c != "synth"]
    folders = make_clips(bench_cache() / "clips", args.frames, args.seed, names, synth=int("synth" in args.clips))
    report = {}
    for ci, spec in enumerate(args.config or ["default"]):
        kw = parse_config(spec)
        per_clip = {}
        for folder in folders:
            gt = read_gt(folder)
            step = args.step if kw.get("track_rois") is False else 1
            dets, timing = detect_clip_cached(folder, kw, spec, args.reuse, step)
            tracks = None if args.no_track or step > 1 else track_clip(folder, dets, int(kw.get("min_hits", 3)))
            per_clip[folder.name] = {**evaluate(gt, dets, tracks), **timing}
            if args.overlays and ci == 0:
                write_overlays(folder, gt, dets, tracks, args.overlays, args.overlay_every)
            print(f"{spec}: {folder.name} done", file=sys.stderr)
        report[spec] = {"real": summarise(per_clip, "real"), "synth": summarise(per_clip, "synth"), "clips": per_clip}
    if args.json:
        print(json.dumps(report, indent=1, default=float))
        return
    for spec, r in report.items():
        for kind in ("real", "synth"):
            s = r[kind]
            if not s:
                continue
            rec = "  ".join(f"{b}: {v['recall']} ({v['found']}/{v['counted']})" for b, v in s["by_height"].items())
            print(f"{spec:28s} {kind:5s} recall {rec}")
            print(
                f"{'':28s} {'':5s} FP {s['false_positives']} ({s['false_positives_per_100_frames']}/100 frames); "
                f"delays detect {s['detect_delay']} track {s.get('track_delay')}; ghost tracks {s.get('ghost_tracks')}/"
                f"{s.get('confirmed_tracks')}; {s['ms_per_frame']} ms/frame, {s['inferences_per_frame']} detector runs/frame"
            )


if __name__ == "__main__":
    main()
