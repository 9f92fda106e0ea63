"""`glopro detect`: the detector over a video, written as a detections JSON."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..errors import GloProError
from ..io import video as video_io
from ..options import parse_tiles
from .json_io import write_detections


def detect_video(
    video: str | Path,
    out: str | Path,
    every: int = 1,
    max_people: int = 8,
    tiles="auto",
    model_dir: Path | None = None,
    start: Callable[[int], None] | None = None,
    advance: Callable[[int], None] | None = None,
) -> dict:
    """Run BlazePose on every ``every``-th frame of ``video`` and write the detections JSON to
    ``out`` (atomically; frames skipped by ``every`` are absent). ``start(total)`` and
    ``advance(n)`` report progress. Returns a summary {frames, processed, detections}."""
    from .blazepose import BlazePose

    if every < 1:
        raise GloProError(f"--every must be at least 1, got {every}")
    video = Path(video)
    tiles = parse_tiles(tiles)
    info = video_io.probe(video)
    # ROIs tracked across a gap of several frames would lag the person: track only dense runs
    detector = BlazePose(tiles=tiles, max_people=max_people, track_rois=every == 1, model_dir=model_dir)
    if start:
        start(info.frame_count)
    frames: dict[int, list] = {}
    k = -1
    for k, _t, rgb in video_io.frames(video):
        if k % every == 0:
            frames[k] = detector(rgb)
        if advance:
            advance(1)
    if k < 0:
        raise GloProError("the video has no readable frames", video)
    w, h = info.width, info.height
    write_detections(out, frames, w, h, video=video.name)
    return {
        "video": str(video),
        "out": str(out),
        "frames": k + 1,
        "processed": len(frames),
        "detections": int(sum(len(v) for v in frames.values())),
    }
