"""Frame timestamps come from the container's presentation times (variable-frame-rate phone
video beside a SLAM trajectory); --fps is a fixed-rate override."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from clips import decoded_times, write_no_detections, write_vfr_clip
from helpers import run_cli

from glopro_cli.io import video as video_io


@pytest.fixture(scope="module")
def vfr(tmp_path_factory):
    d = tmp_path_factory.mktemp("vfr")
    times = write_vfr_clip(d / "vfr.mp4")
    write_no_detections(d / "none.json")
    return d, times


def test_decoder_yields_the_presentation_times(vfr):
    d, times = vfr
    got = [(k, t) for k, t, _ in video_io.frames(d / "vfr.mp4")]
    assert [k for k, _ in got] == list(range(len(times)))
    t = np.array([t for _, t in got])
    np.testing.assert_allclose(t - t[0], times, atol=1e-3)
    info = video_io.probe(d / "vfr.mp4")
    np.testing.assert_allclose(info.times - info.first_time, times, atol=1e-3)


def _track(clip, d, out, *extra):
    return run_cli(
        "track",
        d / "vfr.mp4",
        "--static-camera",
        "--intrinsics",
        clip / "intrinsics.json",
        "--detections",
        d / "none.json",
        "-o",
        out,
        *extra,
    )


def test_variable_frame_rate_timestamps_are_the_presentation_times(clip, vfr, tmp_path):
    d, times = vfr
    r = _track(clip, d, tmp_path / "t.h5", "--start-time", "100.5")
    assert r.returncode == 0, r.stderr
    with h5py.File(tmp_path / "t.h5") as f:
        ts = f["frames/timestamp"][:]
    pts = decoded_times(d / "vfr.mp4")
    assert len(ts) == len(times)
    np.testing.assert_allclose(ts, 100.5 + pts - pts[0], atol=1e-3)
    np.testing.assert_allclose(ts, 100.5 + times, atol=1e-3)


def test_fps_overrides_the_presentation_times(clip, vfr, tmp_path):
    d, times = vfr
    r = _track(clip, d, tmp_path / "t.h5", "--fps", "10", "--start-time", "2")
    assert r.returncode == 0, r.stderr
    with h5py.File(tmp_path / "t.h5") as f:
        np.testing.assert_allclose(f["frames/timestamp"][:], 2 + np.arange(len(times)) / 10, atol=1e-9)
