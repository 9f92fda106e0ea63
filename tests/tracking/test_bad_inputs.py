"""The bad-input matrix: each case gives one line on stderr naming the file (and line/frame),
exit code 2, and nothing under the output name — or, where the run can go on, a warning and a
flagged, valid output."""

import json

import h5py
import numpy as np
import pytest
from helpers import run_cli, run_cli_batch


def _track_args(clip, tmp_path, *extra, video=None, poses="default", intrinsics=None, out=None):
    out = out or tmp_path / "out.h5"
    args = [
        "track",
        video or clip / "video.mp4",
        "--intrinsics",
        intrinsics or clip / "intrinsics.json",
        "--detections",
        clip / "dets.json",
        "-o",
        out,
        *extra,
    ]
    if poses == "default":
        args += ["--poses", clip / "traj.txt"]
    elif poses is not None:
        args += ["--poses", poses]
    return args, out


def _track(clip, tmp_path, *extra, **inputs):
    args, out = _track_args(clip, tmp_path, *extra, **inputs)
    return run_cli(*args), out


def _one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("INFO")]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])


BAD_VIDEOS = ["missing", "empty", "truncated", "garbage"]
BAD_TRAJECTORIES = {  # the lines after a comment line, and what the error says
    "short-line": (["0.0 0 0 0 0 0 0 1", "0.1 0 0 0 0 0 1"], "line 3"),  # line 1 is the comment
    "nan": (["0.0 0 0 0 0 0 0 1", "0.1 0 nan 0 0 0 0 1"], "NaN"),
    "not-unit": (["0.0 0 0 0 0 0 0 2"], "not unit"),
    "duplicate": (["0.0 0 0 0 0 0 0 1", "0.0 0 0 0 0 0 0 1"], "duplicate"),
    "decreasing": (["0.5 0 0 0 0 0 0 1", "0.1 0 0 0 0 0 0 1"], "decreasing"),
    "not-a-number": (["0.0 0 0 0 0 0 0 1", "0.1 a 0 0 0 0 0 1"], "not a number"),
    "empty": ([], "no poses"),
}
BAD_INTRINSICS = {  # the file's content (None: no file), and what the error says
    "missing": (None, "not found"),
    "missing-keys": ('{"fx": 500, "fy": 500, "cx": 160}', "missing keys"),
    "negative-fx": ('{"fx": -5, "fy": 500, "cx": 160, "cy": 120, "width": 320, "height": 240}', "positive"),
    "cx-outside": ('{"fx": 500, "fy": 500, "cx": 900, "cy": 120, "width": 320, "height": 240}', "outside"),
    "other-size": (
        '{"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}',
        "640x480 but the video is 320x240",
    ),
    "not-json": ("{not json", "not valid JSON"),
}


def _bad_video(kind, clip, tmp):
    bad = tmp / "bad.mp4"
    if kind == "empty":
        bad.write_bytes(b"")
    elif kind == "truncated":
        bad.write_bytes((clip / "video.mp4").read_bytes()[:2000])
    elif kind == "garbage":
        bad.write_bytes(b"\x00\x01not a video" * 100)
    return {"video": bad}


def _bad_trajectory(kind, clip, tmp):
    traj = tmp / "traj.txt"
    traj.write_text("# a comment\n" + "\n".join(BAD_TRAJECTORIES[kind][0]) + "\n")
    return {"poses": traj}


def _bad_intrinsics(kind, clip, tmp):
    path = tmp / "K.json"
    if BAD_INTRINSICS[kind][0] is not None:
        path.write_text(BAD_INTRINSICS[kind][0])
    return {"intrinsics": path}


@pytest.fixture(scope="module")
def refusals(clip, tmp_path_factory) -> dict:
    """Every bad video, trajectory and intrinsics case, each in its own folder, run once and all
    in one process (``run_cli_batch``): {(input, kind): (result, the bad file, the output)}."""
    cases = {}
    for what, make, kinds in [
        ("video", _bad_video, BAD_VIDEOS),
        ("poses", _bad_trajectory, BAD_TRAJECTORIES),
        ("intrinsics", _bad_intrinsics, BAD_INTRINSICS),
    ]:
        for kind in kinds:
            tmp = tmp_path_factory.mktemp(f"{what}-{kind}")
            inputs = make(kind, clip, tmp)
            args, out = _track_args(clip, tmp, **inputs)
            cases[what, kind] = (inputs[what], out, args)
    results = run_cli_batch(*(c[2] for c in cases.values()))
    return {key: (r, *c[:2]) for (key, c), r in zip(cases.items(), results)}


@pytest.mark.parametrize("kind", BAD_VIDEOS)
def test_bad_video_is_a_one_line_error(kind, refusals):
    r, bad, out = refusals["video", kind]
    _one_line_error(r, bad)
    assert not out.exists() and not out.with_name(out.name + ".partial").exists()


def test_video_that_fails_part_way_gives_a_warning_and_a_valid_output(clip, tmp_path):
    """An AVI (MJPEG) cut in the middle decodes up to the cut: the run warns and writes the
    frames it could decode."""
    import cv2

    avi = tmp_path / "cut.avi"
    w = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    while True:
        ok, f = cap.read()
        if not ok:
            break
        w.write(f)
    w.release()
    data = avi.read_bytes()
    avi.write_bytes(data[: int(len(data) * 0.6)])
    r, out = _track(clip, tmp_path, video=avi)
    assert r.returncode == 0, r.stderr
    assert "ended at frame" in r.stderr
    with h5py.File(out) as f:
        n = f["frames/timestamp"].shape[0]
        assert f.attrs["complete"] and 10 < n < 72


def test_zero_people_gives_an_empty_but_valid_file(clip, tmp_path):
    empty = tmp_path / "none.json"
    empty.write_text(json.dumps({"format": "glopro-detections", "version": 1, "width": 320, "height": 240, "frames": []}))
    r = run_cli(
        "track",
        clip / "video.mp4",
        "--poses",
        clip / "traj.txt",
        "--intrinsics",
        clip / "intrinsics.json",
        "--detections",
        empty,
        "-o",
        tmp_path / "o.h5",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["tracks"] == 0
    with h5py.File(tmp_path / "o.h5") as f:
        assert len(f["tracks"]) == 0 and f.attrs["complete"]


@pytest.mark.parametrize("kind", BAD_TRAJECTORIES)
def test_bad_trajectory_names_the_line(kind, refusals):
    r, traj, out = refusals["poses", kind]
    _one_line_error(r, traj, BAD_TRAJECTORIES[kind][1])
    assert not out.exists()


def test_trajectory_covering_part_of_the_video_flags_the_rest(clip, tmp_path):
    lines = [ln for ln in (clip / "traj.txt").read_text().splitlines() if not ln.startswith("#")]
    traj = tmp_path / "half.txt"
    traj.write_text("\n".join(lines[:36]) + "\n")
    r, out = _track(clip, tmp_path, poses=traj)
    assert r.returncode == 0, r.stderr
    assert "outside the trajectory" in r.stderr
    with h5py.File(out) as f:
        valid = f["frames/pose_valid"][()]
        assert valid[:36].all() and not valid[40:].any()
        assert np.isnan(f["frames/T_WC"][()][40:]).all()


@pytest.mark.parametrize("kind", BAD_INTRINSICS)
def test_bad_intrinsics_are_one_line_errors(kind, refusals):
    r, path, out = refusals["intrinsics", kind]
    if BAD_INTRINSICS[kind][0] is None:
        assert r.returncode == 2 and "K.json" in r.stderr
        return
    _one_line_error(r, path, BAD_INTRINSICS[kind][1])
    assert not out.exists()


def test_unwritable_output_location(clip, tmp_path):
    r, _ = _track(clip, tmp_path, out=tmp_path / "no" / "such" / "dir" / "o.h5")
    _one_line_error(r, "output folder does not exist")


def test_corrupted_checkpoint_is_a_one_line_error(clip, tmp_path):
    from glopro_cli.paths import weights_dir

    bad = tmp_path / "bad.pt"
    bad.write_bytes((weights_dir() / "glopro_lift.pt").read_bytes()[:5000])
    r, out = _track(clip, tmp_path, "--weights", bad)
    _one_line_error(r, bad, "checkpoint")
    assert not out.exists()


def test_manifest_runs_its_shard_and_skips_finished_outputs(clip, tmp_path):
    rows = ["video,poses,intrinsics,output"]
    for i in range(3):
        rows.append(f"{clip / 'video.mp4'},{clip / 'traj.txt'},{clip / 'intrinsics.json'},out{i}.h5")
    man = tmp_path / "jobs.csv"
    man.write_text("\n".join(rows) + "\n")
    base = ["track", "--manifest", man, "--out-dir", tmp_path, "--detections", clip / "dets.json", "--json"]
    r = run_cli(*base, "--shard", "1/2")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out1.h5").is_file() and not (tmp_path / "out0.h5").exists()
    first, again, bad = run_cli_batch((*base, "--shard", "0/2"), (*base, "--shard", "0/2"), (*base, "--shard", "3/2"))
    assert first.returncode == 0 and (tmp_path / "out0.h5").is_file() and (tmp_path / "out2.h5").is_file()
    assert not any(x.get("skipped") for x in json.loads(first.stdout))
    assert again.returncode == 0 and all(x.get("skipped") for x in json.loads(again.stdout))
    assert bad.returncode == 2
