"""An interrupted run resumed with --resume gives the uninterrupted run's file, dataset by dataset,
wherever it was interrupted (SIGINT or SIGTERM, delivered with os.kill through the run's
GLOPRO_TEST_INTERRUPT_AT hook), with the detector and with a detections JSON; and --resume
refuses a partial file made from other inputs or another configuration."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from helpers import run_cli, track_args

from glopro_cli.errors import GloProError, GloProInterrupted
from glopro_cli.tracking.run import TrackOptions, run_track

FLUSH = 20
# (frame, signal) after which the run interrupts itself: before the first flush, on a flush
# boundary (frame 19 ends at frames_done 20), just after one, in the middle, at the last frame
JSON_CASES = [
    (0, "SIGINT"),
    (7, "SIGTERM"),
    (18, "SIGINT"),
    (19, "SIGTERM"),
    (20, "SIGINT"),
    (21, "SIGTERM"),
    (33, "SIGINT"),
    (45, "SIGTERM"),
    (53, "SIGINT"),
    (59, "SIGTERM"),
    (64, "SIGINT"),
    (71, "SIGTERM"),
]
DETECTOR_FLUSH = 8
DETECTOR_FRAMES = 24
DETECTOR_CASES = [(3, "SIGINT"), (9, "SIGTERM"), (13, "SIGTERM"), (20, "SIGINT")]
IGNORED_ATTRS = {"created_utc"}


def _datasets(path) -> dict[str, np.ndarray]:
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        attrs = {k: v for k, v in f.attrs.items() if k not in IGNORED_ATTRS}
    cfg = json.loads(attrs.pop("config"))
    cfg["track"].pop("resume")
    return out, attrs, cfg


def assert_same_file(a, b):
    """Every dataset: the same names, shapes and dtypes; integers and booleans equal, floats
    within 1e-6 (NaN where the other is NaN); the attributes equal."""
    da, aa, ca = _datasets(a)
    db, ab, cb = _datasets(b)
    assert sorted(da) == sorted(db)
    for name in da:
        x, y = da[name], db[name]
        assert x.shape == y.shape and x.dtype == y.dtype, name
        if x.dtype.kind == "f":
            assert np.allclose(x, y, rtol=0, atol=1e-6, equal_nan=True), (name, float(np.nanmax(np.abs(x - y))))
        else:
            assert np.array_equal(x, y), name
    assert aa.keys() == ab.keys()
    for k in aa:
        assert np.array_equal(aa[k], ab[k]), k
    assert ca == cb


def _interrupted_then_resumed(clip_dir, video, out, opts, frame, sig, monkeypatch):
    args = (video, out, clip_dir / "intrinsics.json", clip_dir / "traj.txt")
    monkeypatch.setenv("GLOPRO_TEST_INTERRUPT_AT", f"{frame}:{sig}")
    with pytest.raises(GloProInterrupted, match=f"interrupted \\({sig}\\) after frame {frame};"):
        run_track(*args, opts)
    monkeypatch.delenv("GLOPRO_TEST_INTERRUPT_AT")
    assert not out.exists()
    with h5py.File(out.with_name(out.name + ".partial")) as f:
        assert f.attrs["frames_done"] == (frame + 1) // opts.flush_every * opts.flush_every
    run_track(*args, TrackOptions(**{**opts.__dict__, "resume": True}))


@pytest.fixture(scope="module")
def json_reference(clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("resume") / "reference.h5"
    run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", _json_opts(clip))
    return out


def _json_opts(clip):
    return TrackOptions(detections=str(clip / "dets.json"), flush_every=FLUSH)


@pytest.mark.parametrize("frame,sig", JSON_CASES)
def test_resume_with_detections_equals_the_uninterrupted_run(clip, json_reference, tmp_path, monkeypatch, frame, sig):
    out = tmp_path / "t.h5"
    _interrupted_then_resumed(clip, clip / "video.mp4", out, _json_opts(clip), frame, sig, monkeypatch)
    assert_same_file(json_reference, out)


@pytest.fixture(scope="module")
def detector_clip(clip, tmp_path_factory):
    """The first DETECTOR_FRAMES frames of the clip, with the BlazePose models in a cache."""
    from glopro_cli.detect.fetch import fetch_models

    d = tmp_path_factory.mktemp("detector-clip")
    cache = os.environ.get("GLOPRO_CACHE")
    models = fetch_models((Path(cache) if cache else d / "cache") / "models")
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    wr = cv2.VideoWriter(str(d / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (w, h))
    for _ in range(DETECTOR_FRAMES):
        ok, bgr = cap.read()
        assert ok
        wr.write(bgr)
    wr.release()
    cap.release()
    for name in ("intrinsics.json", "traj.txt"):
        shutil.copy(clip / name, d / name)
    return d, models.parent


@pytest.fixture(scope="module")
def detector_reference(detector_clip):
    d, cache = detector_clip
    mp = pytest.MonkeyPatch()
    mp.setenv("GLOPRO_CACHE", str(cache))
    try:
        out = d / "reference.h5"
        run_track(d / "video.mp4", out, d / "intrinsics.json", d / "traj.txt", TrackOptions(flush_every=DETECTOR_FLUSH))
    finally:
        mp.undo()
    with h5py.File(out) as f:
        assert len(f["tracks"]) >= 1  # the detector finds the people: the comparison means something
    return out


@pytest.mark.parametrize("frame,sig", DETECTOR_CASES)
def test_resume_with_the_detector_equals_the_uninterrupted_run(
    detector_clip, detector_reference, tmp_path, monkeypatch, frame, sig
):
    d, cache = detector_clip
    monkeypatch.setenv("GLOPRO_CACHE", str(cache))
    out = tmp_path / "t.h5"
    _interrupted_then_resumed(d, d / "video.mp4", out, TrackOptions(flush_every=DETECTOR_FLUSH), frame, sig, monkeypatch)
    assert_same_file(detector_reference, out)


def test_cli_interrupt_is_one_line_exit_130_and_resumes(clip, json_reference, tmp_path):
    out = tmp_path / "t.h5"
    base = track_args(clip, out)
    r = run_cli(*base, env={**os.environ, "GLOPRO_TEST_INTERRUPT_AT": "30:SIGTERM"})
    assert r.returncode == 130, r.stderr
    lines = [x for x in r.stderr.strip().splitlines() if not x.startswith("tracking ")]  # the progress bar
    assert len(lines) == 1 and "interrupted (SIGTERM) after frame 30" in lines[0] and "--resume" in lines[0]
    assert "Traceback" not in r.stderr
    assert not out.exists() and out.with_name("t.h5.partial").is_file()
    r = run_cli(*base, "--resume")
    assert r.returncode == 0, r.stderr
    assert out.is_file() and not out.with_name("t.h5.partial").exists()


def _partial(clip, tmp_path, monkeypatch, **kw):
    out = tmp_path / "t.h5"
    monkeypatch.setenv("GLOPRO_TEST_INTERRUPT_AT", "45:SIGINT")
    opts = TrackOptions(detections=str(clip / "dets.json"), flush_every=FLUSH, **kw)
    with pytest.raises(GloProInterrupted):
        run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts)
    monkeypatch.delenv("GLOPRO_TEST_INTERRUPT_AT")
    return out, opts


def test_resume_refuses_other_poses(clip, tmp_path, monkeypatch):
    out, opts = _partial(clip, tmp_path, monkeypatch)
    traj = tmp_path / "traj.txt"
    lines = (clip / "traj.txt").read_text().splitlines()
    traj.write_text("\n".join(lines[:-1]) + "\n")  # one pose less
    opts.resume = True
    with pytest.raises(GloProError, match="cannot resume: the poses file differs from the one this partial file was made from"):
        run_track(clip / "video.mp4", out, clip / "intrinsics.json", traj, opts)


def test_resume_refuses_another_video_and_detections(clip, tmp_path, monkeypatch):
    out, opts = _partial(clip, tmp_path, monkeypatch)
    video = tmp_path / "v.mp4"
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (w, h))
    for _ in range(72):
        ok, bgr = cap.read()
        wr.write(255 - bgr)
    wr.release()
    dets = tmp_path / "dets.json"
    dets.write_text((clip / "dets.json").read_text() + "\n")
    opts.resume = True
    opts.detections = str(dets)
    with pytest.raises(GloProError, match="cannot resume: the detections JSON and the video differ from the ones"):
        run_track(video, out, clip / "intrinsics.json", clip / "traj.txt", opts)


def test_resume_refuses_another_configuration(clip, tmp_path, monkeypatch):
    out, opts = _partial(clip, tmp_path, monkeypatch)
    opts.resume = True
    opts.max_people = 3
    with pytest.raises(GloProError, match="configuration differs .*max_people: 8 -> 3"):
        run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts)


def test_resume_accepts_a_copy_of_the_same_inputs(clip, json_reference, tmp_path, monkeypatch):
    out, opts = _partial(clip, tmp_path, monkeypatch)
    video = tmp_path / "copy.mp4"
    shutil.copyfile(clip / "video.mp4", video)  # another path and mtime, the same content
    opts.resume = True
    run_track(video, out, clip / "intrinsics.json", clip / "traj.txt", opts)
    with h5py.File(out) as f, h5py.File(json_reference) as g:
        assert np.allclose(f["tracks/0/world/root"][()], g["tracks/0/world/root"][()], atol=1e-6)


_KILLED_RUN = """
import sys
from pathlib import Path
from glopro_cli.tracking.run import TrackOptions, run_track
clip, out, resume = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3] == "1"
run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt",
          TrackOptions(detections=str(clip / "dets.json"), flush_every=20, resume=resume))
"""


@pytest.mark.parametrize("frame", [33, 59])
def test_resume_after_kill_9_equals_the_uninterrupted_run(clip, json_reference, tmp_path, frame):
    import subprocess
    import sys

    out = tmp_path / "t.h5"
    cmd = [sys.executable, "-c", _KILLED_RUN, str(clip), str(out)]
    r = subprocess.run([*cmd, "0"], env={**os.environ, "GLOPRO_TEST_INTERRUPT_AT": f"{frame}:SIGKILL"}, capture_output=True)
    assert r.returncode == -9
    with h5py.File(out.with_name("t.h5.partial")) as f:
        assert f.attrs["frames_done"] == (frame + 1) // FLUSH * FLUSH
    r = subprocess.run([*cmd, "1"], capture_output=True, text=True)  # the stale lock of the killed run is free
    assert r.returncode == 0, r.stderr
    assert_same_file(json_reference, out)
