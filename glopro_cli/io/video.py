"""Video decoding with OpenCV, in a background thread so decoding overlaps compute."""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..errors import GloProError


@dataclass
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float
    frame_count: int  # as the container says (may be approximate)


def probe(path: str | Path) -> VideoInfo:
    """Open a video and check it decodes; one-line GloProError otherwise."""
    path = Path(path)
    if not path.is_file():
        raise GloProError("video not found", path)
    if path.stat().st_size == 0:
        raise GloProError("video file is empty", path)
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise GloProError("cannot open video (not a format OpenCV reads, or corrupt)", path)
        ok, frame = cap.read()
        if not ok or frame is None:
            raise GloProError("video has no decodable frame", path, "frame 0")
        h, w = frame.shape[:2]
        fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
        if avi_header_rate(path) == 0.0:
            fps = 0.0  # FFmpeg reports its default 25 for an AVI whose header states no rate
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    finally:
        cap.release()
    return VideoInfo(path, w, h, float(fps), n)


def avi_header_rate(path: str | Path) -> float | None:
    """The frame rate an AVI's headers state (the first video stream's dwRate/dwScale, else
    the main header's dwMicroSecPerFrame): 0.0 when they state none, None for other formats."""
    import struct

    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"AVI ":
        return None
    i = head.find(b"strh")
    while 0 <= i <= len(head) - 36:
        if head[i + 8 : i + 12] == b"vids":
            scale, rate = struct.unpack_from("<II", head, i + 28)
            if scale and rate:
                return rate / scale
            break
        i = head.find(b"strh", i + 4)
    j = head.find(b"avih")
    if 0 <= j <= len(head) - 12:
        (usec,) = struct.unpack_from("<I", head, j + 8)
        if usec:
            return 1e6 / usec
    return 0.0


def frames(path: str | Path, start: int = 0, prefetch: int = 8) -> Iterator[tuple[int, float | None, np.ndarray]]:
    """(index, container timestamp in s or None, RGB uint8) for each frame from ``start``;
    decoding runs ahead in a thread. A frame that fails mid-video ends the stream (the caller
    compares with the expected count)."""
    q: queue.Queue = queue.Queue(maxsize=prefetch)
    stop = threading.Event()

    def worker():
        cap = cv2.VideoCapture(str(path))
        try:
            k = 0
            while not stop.is_set():
                if k < start:
                    if not cap.grab():
                        break
                    k += 1
                    continue
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    break
                msec = cap.get(cv2.CAP_PROP_POS_MSEC)
                t = msec / 1000.0 if msec and msec > 0 else None
                q.put((k, t, np.ascontiguousarray(bgr[..., ::-1])))
                k += 1
        finally:
            cap.release()
            q.put(None)

    th = threading.Thread(target=worker, daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is None:
                return
            yield item
    finally:
        stop.set()
        while th.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                pass
            th.join(timeout=0.05)
