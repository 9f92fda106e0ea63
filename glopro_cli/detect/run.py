"""`glopro detect`: the detector over a video, written as a detections JSON."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import GloProError
from ..options import parse_tiles
from .json_io import write_detections


def open_video(path: Path):
    """An opened ``cv2.VideoCapture`` with (frame count or 0, width, height); unreadable -> GloProError."""
    import cv2

    if not path.is_file():
        raise GloProError("no such video file", path)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise GloProError("cannot open the video (not a video file, or a codec OpenCV lacks)", path)
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    n = max(0, int(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
    if w <= 0 or h <= 0:
        cap.release()
        raise GloProError("the video has no readable frames", path)
    return cap, n, w, h


def detect_video(video: str | Path, out: str | Path, every: int = 1, max_people: int = 8, tiles="auto",
                 model_dir: Path | None = None, start: Callable[[int], None] | None = None,
                 advance: Callable[[int], None] | None = None) -> dict:
    """Run BlazePose on every ``every``-th frame of ``video`` and write the detections JSON to
    ``out`` (atomically; frames skipped by ``every`` are absent). ``start(total)`` and
    ``advance(n)`` report progress. Returns a summary {frames, processed, detections}."""
    from .blazepose import BlazePose

    if every < 1:
        raise GloProError(f"--every must be at least 1, got {every}")
    video = Path(video)
    tiles = parse_tiles(tiles)
    cap, total, w, h = open_video(video)
    try:
        # ROIs tracked across a gap of several frames would lag the person: track only dense runs
        detector = BlazePose(tiles=tiles, max_people=max_people, track_rois=every == 1, model_dir=model_dir)
    except BaseException:
        cap.release()
        raise
    if start:
        start(total)
    frames: dict[int, list] = {}
    k = 0
    try:
        while True:
            ok = cap.grab()
            if not ok:
                break
            if k % every == 0:
                ok, bgr = cap.retrieve()
                if not ok or bgr is None:
                    raise GloProError("cannot decode the frame", video, f"frame {k}")
                frames[k] = detector(np.ascontiguousarray(bgr[..., ::-1]))
            k += 1
            if advance:
                advance(1)
    finally:
        cap.release()
    if k == 0:
        raise GloProError("the video has no readable frames", video)
    write_detections(out, frames, w, h, video=video.name)
    return {"video": str(video), "out": str(out), "frames": k, "processed": len(frames),
            "detections": int(sum(len(v) for v in frames.values()))}  # fmt: skip
