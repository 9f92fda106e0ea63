"""A full disk or an unwritable folder: one error line, exit 2, no traceback, nothing under the
output's name (no partial, no temporary, no lock). On a size-limited tmpfs where the test may
mount one (root), and under RLIMIT_FSIZE, which needs no privileges, everywhere."""

from __future__ import annotations

import resource
import subprocess

import pytest
from helpers import run_cli, run_cli_batch, track_clip

from glopro_cli.errors import GloProError
from glopro_cli.tracking.run import TrackOptions, run_track


def _mount(path, *options) -> bool:
    path.mkdir(exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


@pytest.fixture
def small_fs(tmp_path):
    """make(size) -> a folder on a tmpfs of that size (skipped where mounting is not allowed)."""
    mounted = []

    def make(size: str, *extra: str):
        d = tmp_path / f"fs{len(mounted)}"
        if not _mount(d, f"size={size}", *extra):
            pytest.skip("cannot mount a tmpfs here (not root?); the RLIMIT_FSIZE test covers a full disk")
        mounted.append(d)
        return d

    yield make
    for d in mounted:
        subprocess.run(["umount", str(d)], capture_output=True)


def _error_line(r) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "RuntimeError" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    others = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith(("error:", "tracking ", "rendering "))]
    assert len(errors) == 1 and not others, r.stderr
    return errors[0]


def _track(clip, out, *extra, **kw):
    return track_clip(clip, out, *extra, **kw)


@pytest.mark.parametrize("size", ["12k", "200k"])  # full at the first write, at the last flush
def test_track_on_a_full_disk_is_one_line_and_leaves_nothing(clip, small_fs, size):
    d = small_fs(size)
    line = _error_line(_track(clip, d / "t.h5"))
    assert "No space left on device" in line
    assert list(d.iterdir()) == []


def test_track_filling_the_disk_between_flushes_leaves_nothing(clip, small_fs):
    d = small_fs("160k")
    with pytest.raises(GloProError, match="No space left on device"):
        run_track(
            clip / "video.mp4",
            d / "t.h5",
            clip / "intrinsics.json",
            clip / "traj.txt",
            TrackOptions(detections=str(clip / "dets.json"), flush_every=10),
        )
    assert list(d.iterdir()) == []


def test_track_under_a_file_size_limit_is_one_line_and_leaves_nothing(clip, tmp_path):
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 << 10, 64 << 10))

    line = _error_line(_track(clip, tmp_path / "t.h5", preexec_fn=limit))
    assert "File too large" in line
    assert list(tmp_path.iterdir()) == []


def test_exports_and_render_on_a_full_disk_leave_nothing(clip, small_fs, tmp_path):
    tracks = tmp_path / "t.h5"
    run_track(
        clip / "video.mp4", tracks, clip / "intrinsics.json", clip / "traj.txt", TrackOptions(detections=str(clip / "dets.json"))
    )
    d = small_fs("40k")
    npz, render, ply = run_cli_batch(
        ("export", "npz", tracks, "--out", d / "p.npz"),
        ("render", tracks, clip / "video.mp4", "-o", d / "o.mp4"),
        ("export", "ply", tracks, "--out", d / "ply", "--frames", "0:2"),
    )
    assert "No space left on device" in _error_line(npz)
    assert "disk is full" in _error_line(render)
    assert "No space left on device" in _error_line(ply)
    assert list(d.iterdir()) == []


def test_an_unwritable_output_folder_is_one_line(clip, small_fs):
    d = small_fs("1m", "ro")
    line = _error_line(_track(clip, d / "t.h5"))
    assert "not writable (read-only file system)" in line
    line = _error_line(run_cli("synth", "--out", d / "s", "--frames", "2", "--no-images"))
    assert "not writable" in line
