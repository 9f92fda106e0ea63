"""`glopro render` writes H.264 MP4 (what browsers play) at the source's presentation times."""

from __future__ import annotations

import av
import numpy as np
from clips import decoded_times, write_no_detections, write_vfr_clip
from helpers import run_cli


def test_overlay_is_h264_at_the_source_times(clip, tmp_path):
    times = write_vfr_clip(tmp_path / "vfr.mp4")
    write_no_detections(tmp_path / "none.json")
    r = run_cli(
        "track",
        tmp_path / "vfr.mp4",
        "--static-camera",
        "--intrinsics",
        clip / "intrinsics.json",
        "--detections",
        tmp_path / "none.json",
        "-o",
        tmp_path / "t.h5",
    )
    assert r.returncode == 0, r.stderr
    r = run_cli("render", tmp_path / "t.h5", tmp_path / "vfr.mp4", "-o", tmp_path / "overlay.mp4")
    assert r.returncode == 0, r.stderr
    with av.open(str(tmp_path / "overlay.mp4")) as box:
        st = box.streams.video[0]
        assert st.codec_context.name == "h264"
        assert (st.width, st.height) == (320, 240) and st.codec_context.pix_fmt == "yuv420p"
        assert st.frames == len(times)
    t = decoded_times(tmp_path / "overlay.mp4")
    np.testing.assert_allclose(t - t[0], times, atol=1e-3)
