"""The output guard: no command writes over one of its inputs (same path, symlink, hard link),
an existing output is kept unless replaced by a successful run, a folder output is refused
when it is a file or (synth) not empty, and an output has one writer at a time."""

from __future__ import annotations

import hashlib
import os

import pytest
from helpers import run_cli, run_cli_batch, track_args

from glopro_cli.errors import GloProError
from glopro_cli.io.outputs import OutputLock, claim_output, lock_path
from glopro_cli.tracking.run import TrackOptions, run_track


def _sha(p) -> str:
    return hashlib.sha256(open(p, "rb").read()).hexdigest()


def _one_line_exit_2(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def work(clip, tmp_path_factory):
    """A copy-free workspace: the clip's inputs and a tracks file made from them."""
    d = tmp_path_factory.mktemp("guard")
    tracks = d / "t.h5"
    run_track(
        clip / "video.mp4", tracks, clip / "intrinsics.json", clip / "traj.txt", TrackOptions(detections=str(clip / "dets.json"))
    )
    return d, tracks


def test_track_refuses_an_output_that_is_an_input(clip):
    names = ["video.mp4", "traj.txt", "dets.json"]  # intrinsics: the hard link below
    before = [_sha(clip / n) for n in names]
    for r, which in zip(run_cli_batch(*(track_args(clip, clip / n) for n in names)), names):
        _one_line_exit_2(r, "is an input of this command: writing it would destroy it", which)
    assert [_sha(clip / n) for n in names] == before


def test_track_refuses_a_symlink_and_a_hard_link_to_an_input(clip, tmp_path):
    before = _sha(clip / "traj.txt")
    (tmp_path / "sym.h5").symlink_to(clip / "traj.txt")
    os.link(clip / "intrinsics.json", tmp_path / "hard.h5")
    sym, hard = run_cli_batch(track_args(clip, tmp_path / "sym.h5"), track_args(clip, tmp_path / "hard.h5"))
    _one_line_exit_2(sym, "is the input", "traj.txt", "(a link)")
    _one_line_exit_2(hard, "is the input", "intrinsics.json", "(a link)")
    assert _sha(clip / "traj.txt") == before and (tmp_path / "sym.h5").is_symlink()


def test_render_export_detect_and_body_pose_refuse_their_inputs(clip, work, tmp_path):
    d, tracks = work
    video, t0, v0 = clip / "video.mp4", _sha(tracks), _sha(clip / "video.mp4")
    state = tmp_path / "S.json"
    state.write_text("{}")
    runs = {
        ("render", tracks, video, "-o", video): "would destroy it",
        ("render", tracks, video, "-o", tracks): "would destroy it",
        ("export", "npz", tracks, "--out", tracks): "would destroy it",
        ("export", "ply", tracks, "--out", tracks): "would destroy it",
        ("export", "ply", tracks, "--out", clip / "traj.txt"): "is not a folder",
        ("detect", video, "-o", video): "would destroy it",
        ("body", "pose", state, "-o", state): "would destroy it",
    }
    for r, needle in zip(run_cli_batch(*runs), runs.values()):
        _one_line_exit_2(r, needle)
    assert _sha(tracks) == t0 and _sha(video) == v0 and state.read_text() == "{}"


def test_an_existing_folder_as_a_file_output_is_refused_before_any_work(clip, tmp_path):
    (tmp_path / "odir").mkdir()
    _one_line_exit_2(run_cli(*track_args(clip, tmp_path / "odir")), "is a folder")
    assert list(tmp_path.iterdir()) == [tmp_path / "odir"] and not any((tmp_path / "odir").iterdir())


def test_no_overwrite_keeps_an_existing_output_and_overwrite_replaces_it(clip, work, tmp_path):
    d, tracks = work
    out = tmp_path / "p.npz"
    out.write_bytes(b"old")
    _one_line_exit_2(run_cli("export", "npz", tracks, "--out", out, "--no-overwrite"), "exists", "--overwrite")
    assert out.read_bytes() == b"old"
    r = run_cli("export", "npz", tracks, "--out", out)  # the default replaces
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:2] == b"PK"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.npz"]  # no temporary, no lock left


def test_a_failed_run_leaves_the_existing_output_untouched(clip, tmp_path):
    out = tmp_path / "t.h5"
    out.write_bytes(b"previous result")
    r = run_cli(
        "track", clip / "video.mp4", "--intrinsics", clip / "intrinsics.json", "--detections", clip / "dets.json", "-o", out
    )  # fmt: skip  (no --poses nor --static-camera: refused)
    assert r.returncode == 2
    assert out.read_bytes() == b"previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.h5"]


def test_synth_refuses_a_non_empty_folder_and_a_file(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "video.mp4").write_bytes(b"mine")
    small = ["--frames", "2", "--persons", "1", "--no-images", "--resolution", "64x64", "--occluders", "0"]
    (tmp_path / "f").write_text("x")
    not_empty, a_file = run_cli_batch(("synth", "--out", tmp_path / "d", *small), ("synth", "--out", tmp_path / "f", *small))
    _one_line_exit_2(not_empty, "not empty", "--overwrite")
    assert (tmp_path / "d" / "video.mp4").read_bytes() == b"mine"
    _one_line_exit_2(a_file, "is not a folder")
    r = run_cli("synth", "--out", tmp_path / "d", *small, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "d" / "video.mp4").read_bytes() != b"mine"


def test_a_second_writer_is_refused_naming_the_first_ones_pid(clip, tmp_path):
    out = tmp_path / "t.h5"
    lock = OutputLock(out)
    lock.acquire()  # this test process is the first writer
    try:
        r = run_cli(*track_args(clip, out))
        _one_line_exit_2(r, "is being written by another glopro process", f"(pid {os.getpid()})")
        with pytest.raises(GloProError, match="being written by another glopro process"):
            with claim_output(out):
                pass
    finally:
        lock.release()
    assert not lock_path(out).exists() and not out.exists()
    with claim_output(out):  # free again
        assert lock_path(out).exists()
    assert not lock_path(out).exists()


def test_claim_refuses_missing_and_unwritable_folders(tmp_path):
    with pytest.raises(GloProError, match="output folder does not exist"):
        with claim_output(tmp_path / "nope" / "t.h5"):
            pass
    with pytest.raises(GloProError, match="exists and is not a regular file"):
        with claim_output("/dev/null"):
            pass


def test_a_folder_made_for_a_failed_command_is_removed(tmp_path):
    with pytest.raises(GloProError):
        with claim_output(tmp_path / "ply", folder=True):
            raise GloProError("nothing to export")
    assert not (tmp_path / "ply").exists()
