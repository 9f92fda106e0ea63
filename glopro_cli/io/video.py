"""The package's one video decoder (PyAV): frame times come from the container's presentation
timestamps, so variable-frame-rate phone video keeps its real clock; decoding runs in a
background thread so that it overlaps compute."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GloProError


@dataclass
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float  # the container's average rate (0.0: it states none)
    frame_count: int  # as the container says (may be approximate; 0: unknown)
    times: np.ndarray  # (F,) presentation time of each frame in s, from the packets, in display order
    first_time: float | None  # presentation time of the first decoded frame (None: no timestamps)


def _open(path: Path):
    import av

    try:
        return av.open(str(path), "r")
    except (av.error.FFmpegError, UnicodeDecodeError):
        raise GloProError("cannot open video (not a video container, or corrupt)", path) from None


def probe(path: str | Path) -> VideoInfo:
    """Open a video and check its first frame decodes; one-line GloProError otherwise. The
    packets are read (not decoded) once for their presentation timestamps: ``times``."""
    import av

    path = Path(path)
    if not path.is_file():
        raise GloProError("video not found", path)
    if path.stat().st_size == 0:
        raise GloProError("video file is empty", path)
    with _open(path) as box:
        if not box.streams.video:
            raise GloProError("the file holds no video stream", path)
        st = box.streams.video[0]
        first = None
        try:
            for frame in box.decode(st):
                first = frame
                break
        except av.error.FFmpegError:
            pass
        if first is None:
            raise GloProError("video has no decodable frame", path, "frame 0")
        rate = st.average_rate or st.guessed_rate or 0
        fps = float(rate) if rate else 0.0
        if avi_header_rate(path) == 0.0:
            fps = 0.0  # FFmpeg guesses 25 for an AVI whose header states no rate: its clock is unknown
        first_time = None if first.pts is None else float(first.pts * st.time_base)
        n = int(st.frames or 0)
    return VideoInfo(path, first.width, first.height, fps, n, packet_times(path), first_time)


def packet_times(path: str | Path) -> np.ndarray:
    """(F,) the video packets' presentation times in s, sorted (display order), without
    decoding; packets the container marks as discarded (edit lists) or without a pts are left
    out. Stops quietly at a corrupt tail, like decoding does."""
    import av

    pts: list[int] = []
    with _open(Path(path)) as box:
        st = box.streams.video[0]
        try:
            for pkt in box.demux(st):
                if pkt.pts is not None and pkt.size and not pkt.is_discard:
                    pts.append(int(pkt.pts))
        except av.error.FFmpegError:
            pass
        tb = float(st.time_base) if st.time_base else 0.0
    return np.sort(np.array(pts, np.int64)).astype(np.float64) * tb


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
    """(index, presentation time in s or None, RGB uint8 (H,W,3)) for each frame from
    ``start``, in display order; decoding runs ahead in a thread. A frame that fails mid-video
    ends the stream (the caller compares with the expected count)."""
    import av

    q: queue.Queue = queue.Queue(maxsize=prefetch)
    stop = threading.Event()

    def worker():
        try:
            with av.open(str(path), "r") as box:
                st = box.streams.video[0]
                st.thread_type = "AUTO"
                tb = st.time_base
                for k, frame in enumerate(box.decode(st)):
                    if stop.is_set():
                        break
                    if k < start:
                        continue
                    t = None if frame.pts is None or tb is None else float(frame.pts * tb)
                    q.put((k, t, frame.to_ndarray(format="rgb24")))
        except (av.error.FFmpegError, OSError):
            pass  # the stream ends here; the caller sees fewer frames than expected
        finally:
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


H264_ENCODERS = ("libx264", "libopenh264")  # in order of preference; PyAV's wheels bundle libx264


class H264Writer:
    """An H.264 MP4 (yuv420p, moov atom first) that browsers play: frames at their presentation
    times (s since the first frame), so a variable-frame-rate source keeps its clock. Odd sizes
    are padded by one pixel (4:2:0 chroma needs even ones). Use as a context manager."""

    TIME_BASE = 90000  # ticks per second, the MPEG convention

    def __init__(self, path: str | Path, width: int, height: int, fps: float):
        import av

        encoder = next((c for c in H264_ENCODERS if c in av.codecs_available), None)
        if encoder is None:
            raise GloProError("this PyAV build has no H.264 encoder (libx264 or libopenh264)", path)
        from fractions import Fraction

        self.width, self.height, self.fps = width, height, fps
        self.box = av.open(str(path), "w", format="mp4", options={"movflags": "+faststart"})
        self.stream = self.box.add_stream(encoder, rate=Fraction(fps).limit_denominator(1001) if fps > 0 else 30)
        self.stream.width, self.stream.height = width + width % 2, height + height % 2
        self.stream.pix_fmt = "yuv420p"
        self.stream.codec_context.time_base = Fraction(1, self.TIME_BASE)
        self._last = -1
        self._n = 0

    def write(self, rgb: np.ndarray, t: float | None = None) -> None:
        """Append an RGB uint8 (H,W,3) frame at ``t`` s since the first (None: the next k / fps)."""
        import av

        if rgb.shape[0] != self.stream.height or rgb.shape[1] != self.stream.width:
            rgb = np.pad(
                rgb, ((0, self.stream.height - rgb.shape[0]), (0, self.stream.width - rgb.shape[1]), (0, 0)), mode="edge"
            )
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        pts = round((t if t is not None else self._n / self.fps) * self.TIME_BASE)
        frame.pts = max(pts, self._last + 1)  # strictly increasing, whatever the source says
        frame.time_base = self.stream.codec_context.time_base
        self._last = frame.pts
        for pkt in self.stream.encode(frame):
            self.box.mux(pkt)
        self._n += 1

    def close(self) -> None:
        try:
            for pkt in self.stream.encode():
                self.box.mux(pkt)
        finally:
            self.box.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            self.close()
        else:
            try:
                self.close()
            except Exception:
                pass  # the first error is the one to report
