"""Tiny test videos made with PyAV: a variable-frame-rate H.264 clip and its decoded times."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

# Irregular frame steps in ms, as a phone gives when it drops to a lower rate in the dark.
STEPS_MS = [33, 33, 34, 50, 67, 33, 100, 33, 40, 25, 33, 80, 33, 33, 45]


def write_vfr_clip(path, steps_ms=STEPS_MS, size=(320, 240)) -> np.ndarray:
    """An H.264 MP4 whose frames lie at the cumulative ``steps_ms``; returns their times (s)."""
    import av

    pts = np.concatenate([[0], np.cumsum(steps_ms)]).astype(int)
    with av.open(str(path), "w") as box:
        st = box.add_stream("libx264", rate=30)
        st.width, st.height, st.pix_fmt = size[0], size[1], "yuv420p"
        st.codec_context.time_base = Fraction(1, 1000)
        for k, p in enumerate(pts):
            img = np.full((size[1], size[0], 3), (k * 15) % 255, np.uint8)
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts, frame.time_base = int(p), Fraction(1, 1000)
            for pkt in st.encode(frame):
                box.mux(pkt)
        for pkt in st.encode():
            box.mux(pkt)
    return pts / 1000.0


def decoded_times(path) -> np.ndarray:
    """The presentation times PyAV reports for the decoded frames, read independently."""
    import av

    with av.open(str(path)) as box:
        return np.array([float(f.pts * f.time_base) for f in box.decode(video=0)])


def write_no_detections(path, size=(320, 240)) -> None:
    """A detections JSON with no one in it: tracking the clip then costs only decoding."""
    import json

    path.write_text(json.dumps({"format": "glopro-detections", "version": 1, "width": size[0], "height": size[1], "frames": []}))
