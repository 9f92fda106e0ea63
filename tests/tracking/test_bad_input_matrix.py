"""The bad-input matrix of issue 16 (stricter inputs, plain one-line messages): every refused
case exits 2 with exactly one line on stderr, no traceback, its inputs byte-for-byte unchanged
and nothing under the output name; every accepted-with-a-warning case says so and writes a
correct file."""

from __future__ import annotations

import hashlib
import json
import struct

import h5py
import numpy as np
import pytest
from helpers import run_cli, run_cli_batch


def _sha(paths) -> dict:
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in paths if p.is_file()}


def _refused(r, *needles):
    """Exit 2, exactly one stderr line (no traceback) that contains every needle."""
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("INFO")]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])


def _nothing_at(out):
    assert not out.exists() and not out.with_name(out.name + ".partial").exists(), out


def _traj_lines(clip) -> list[list[str]]:
    return [ln.split() for ln in (clip / "traj.txt").read_text().splitlines() if ln and not ln.startswith("#")]


def _write_traj(path, rows, time=lambda t: f"{t:.9f}", shift=(0.0, 0.0, 0.0), bom=False):
    text = (
        "\n".join(" ".join([time(float(r[0]))] + [f"{float(x) + s:.6f}" for x, s in zip(r[1:4], shift)] + r[4:]) for r in rows)
        + "\n"
    )
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    return path


def _dets(clip, edit=None, **header):
    doc = json.loads((clip / "dets.json").read_text())
    doc.update(header)
    if edit:
        edit(doc)
    return doc


def _avi_without_rate(clip, path):
    """The clip as MJPEG AVI whose headers state 0 frames/s (FFmpeg then reports 25)."""
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    while True:
        ok, f = cap.read()
        if not ok:
            break
        w.write(f)
    w.release()
    d = bytearray(path.read_bytes())
    struct.pack_into("<I", d, d.find(b"avih") + 8, 0)  # dwMicroSecPerFrame
    struct.pack_into("<I", d, d.find(b"strh") + 8 + 24, 0)  # dwRate
    path.write_bytes(bytes(d))
    return path


def _hostile_checkpoint(path):
    import argparse

    import torch

    torch.save({"format": "glopro-checkpoint", "payload": argparse.Namespace(x=1)}, path)
    return path


# -- glopro track: refused before any work ------------------------------------------------------
# each case: (id, a function (clip, tmp) -> (extra CLI args, replaced track() arguments), needles)
def _opt(*args):
    return lambda clip, tmp: (list(args), {})


def _input(kind, make):
    return lambda clip, tmp: ([], {kind: make(clip, tmp)})


def _detections(make):
    def case(clip, tmp):
        p = tmp / "d.json"
        p.write_text(json.dumps(make(clip)))
        return ["--detections", p], {}

    return case


def _skewed_matrix(clip, tmp):
    p = tmp / "K.txt"
    p.write_text("300 1 160\n0 300 120\n0 0 1\n")
    return p


def _bracket_matrix(clip, tmp):
    p = tmp / "K.txt"
    p.write_text("[fx 0 cx]\n[0 fy cy]\n[0 0 1]\n")
    return p


def _misspelt_key(clip, tmp):
    K = json.loads((clip / "intrinsics.json").read_text())
    K["distorsion"] = [0.1, 0, 0, 0, 0]
    p = tmp / "K.json"
    p.write_text(json.dumps(K))
    return p


def _unit_less_traj(clip, tmp):  # poses 1e11 apart: neither s, µs nor ns
    return _write_traj(tmp / "t.txt", _traj_lines(clip), time=lambda t: f"{round(t * 3e12):d}")


def _missing_bracketed_video(clip, tmp):
    return tmp / "[red]x[/red].mp4"


def _far_frames(doc):
    doc["frames"].append({"frame": 500, "persons": []})


def _outside_box(doc):
    doc["frames"][3]["persons"].append({"bbox": [400, 10, 450, 100], "score": 0.9})


TRACK_REFUSALS = [
    ("fps-inf", _opt("--fps", "inf"), ["--fps", "positive, finite", "inf"]),
    ("fps-nan", _opt("--fps", "nan"), ["--fps", "nan"]),
    ("fps-zero", _opt("--fps", "0"), ["--fps", "got 0"]),
    ("fps-negative", _opt("--fps", "-1"), ["--fps", "got -1"]),
    ("start-time-nan", _opt("--start-time", "nan"), ["--start-time", "finite"]),
    ("start-time-inf", _opt("--start-time", "inf"), ["--start-time", "finite"]),
    ("time-offset-inf", _opt("--time-offset", "-inf"), ["--time-offset", "finite"]),
    ("pose-tolerance-nan", _opt("--pose-tolerance", "nan"), ["--pose-tolerance"]),
    ("pose-tolerance-negative", _opt("--pose-tolerance", "-1"), ["--pose-tolerance", ">= 0"]),
    ("avi-without-frame-rate", _input("video", lambda c, t: _avi_without_rate(c, t / "v.avi")), ["v.avi", "frame rate", "--fps"]),
    ("tum-unknown-unit", _input("poses", _unit_less_traj), ["t.txt", "not seconds, nanoseconds or microseconds"]),
    ("intrinsics-misspelt-key", _input("intrinsics", _misspelt_key), ["K.json", "'distorsion'", "did you mean 'distortion'"]),
    ("intrinsics-skew-keeps-brackets", _input("intrinsics", _skewed_matrix), ["K.txt", "rows [fx 0 cx], [0 fy cy], [0 0 1]"]),
    ("intrinsics-bracketed-text", _input("intrinsics", _bracket_matrix), ["K.txt", "expected a 3x3 matrix"]),
    ("video-name-with-markup", _input("video", _missing_bracketed_video), ["[red]x[/red].mp4: video not found"]),
    ("device-unknown", _opt("--device", "tpu"), ["--device", "expected cpu, cuda"]),
    (
        "hostile-checkpoint",
        lambda c, t: (["--weights", _hostile_checkpoint(t / "evil.pt")], {}),
        ["evil.pt", "checkpoint"],
    ),  # one line, not torch's six advising weights_only=False
    ("detections-for-another-size", _detections(lambda c: _dets(c, width=1920, height=1080)), ["d.json", "1920x1080", "320x240"]),
    ("detections-beyond-the-video", _detections(lambda c: _dets(c, _far_frames)), ["d.json", "frame 500", "72 frames"]),
    (
        "detections-box-outside-the-image",
        _detections(lambda c: _dets(c, _outside_box)),
        ["d.json", "frame 3 person", "wholly outside"],
    ),
]


def _track_args(clip, out, extra, video=None, poses=None, intrinsics=None):
    args = [
        "track",
        video or clip / "video.mp4",
        "--intrinsics",
        intrinsics or clip / "intrinsics.json",
        "--poses",
        poses or clip / "traj.txt",
        "--detections",
        clip / "dets.json",
        "-o",
        out,
        *extra,
    ]
    return args


@pytest.fixture(scope="module")
def track_refusals(clip, tmp_path_factory) -> dict:
    """Every TRACK_REFUSALS case, each in its own folder, run once and all in one process
    (``run_cli_batch``): {id: (result, output path, inputs, their sha256 before)}."""
    cases = {}
    for name, case, _ in TRACK_REFUSALS:
        tmp = tmp_path_factory.mktemp(name)
        extra, replaced = case(clip, tmp)
        inputs = [*clip.iterdir(), *tmp.iterdir()]
        cases[name] = (tmp / "out.h5", inputs, _sha(inputs), _track_args(clip, tmp / "out.h5", extra, **replaced))
    results = run_cli_batch(*(c[3] for c in cases.values()))
    return {name: (r, *c[:3]) for (name, c), r in zip(cases.items(), results)}


@pytest.mark.parametrize("name,needles", [(c[0], c[2]) for c in TRACK_REFUSALS], ids=[c[0] for c in TRACK_REFUSALS])
def test_track_refuses_bad_input_with_one_line(name, needles, track_refusals):
    r, out, inputs, before = track_refusals[name]
    _refused(r, *needles)
    _nothing_at(out)
    assert _sha(inputs) == before


def test_cuda_without_a_gpu_names_the_missing_device(clip, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    out = tmp_path / "out.h5"
    r = run_cli(*_track_args(clip, out, ["--device", "cuda"]))
    _refused(r, "--device cuda", "no CUDA device")
    _nothing_at(out)


# -- glopro track: accepted, converted or trimmed, with a word -----------------------------------
@pytest.fixture(scope="module")
def baseline(clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("matrix") / "base.h5"
    r = run_cli(*_track_args(clip, out, []))
    assert r.returncode == 0, r.stderr
    return out


def _roots(path) -> dict:
    with h5py.File(path) as f:
        return {t: f[f"tracks/{t}/world/root"][()] for t in f["tracks"]}


@pytest.mark.parametrize("unit,per_second", [("nanoseconds", 10**9), ("microseconds", 10**6)])
def test_tum_timestamps_in_ns_or_us_are_converted_with_a_warning(unit, per_second, clip, tmp_path, baseline):
    traj = _write_traj(tmp_path / "t.txt", _traj_lines(clip), time=lambda t: f"{round(t * per_second):d}")
    out = tmp_path / "o.h5"
    r = run_cli(*_track_args(clip, out, [], poses=traj))
    assert r.returncode == 0, r.stderr
    assert f"in {unit}, not seconds" in r.stderr
    with h5py.File(out) as f, h5py.File(baseline) as b:
        assert np.allclose(f["frames/timestamp"][()], b["frames/timestamp"][()], atol=1e-6)
        assert np.allclose(f["frames/T_WC"][()], b["frames/T_WC"][()], atol=1e-5)  # the camera moves
    base = _roots(baseline)
    assert _roots(out).keys() == base.keys()


@pytest.mark.parametrize("shift", [(5e5, 5e6, 0.0), (1e9, 1e9, 1e9)], ids=["utm", "1e9"])
def test_far_world_origin_keeps_millimetres(shift, clip, tmp_path, baseline):
    traj = _write_traj(tmp_path / "t.txt", _traj_lines(clip), shift=shift)
    out = tmp_path / "o.h5"
    r = run_cli(*_track_args(clip, out, [], poses=traj))
    assert r.returncode == 0, r.stderr
    base, far = _roots(baseline), _roots(out)
    assert far.keys() == base.keys() and len(base) > 0
    for t in base:
        assert far[t].dtype == np.float64
        assert np.nanmax(np.abs(far[t] - np.array(shift) - base[t])) < 1e-3
    with h5py.File(out) as f, h5py.File(baseline) as b:
        first = b["frames/T_WC"][0, :3, 3]
        assert np.allclose(json.loads(f.attrs["world_origin"]), first + np.array(shift), atol=1e-3)


def test_max_people_applies_to_a_detections_file(clip, tmp_path, baseline):
    rng = np.random.default_rng(0)

    def crowd(doc):
        for fr in doc["frames"]:
            for _ in range(60):
                x, y = rng.uniform(0, 280), rng.uniform(0, 180)
                fr["persons"].append({"bbox": [x, y, x + 40, y + 60], "score": 0.55})

    dets = tmp_path / "crowd.json"
    dets.write_text(json.dumps(_dets(clip, crowd)))
    out = tmp_path / "o.h5"
    r = run_cli(*_track_args(clip, out, ["--detections", dets, "--max-people", "2"]))
    assert r.returncode == 0, r.stderr
    with h5py.File(out) as f:  # at most 2 boxes per frame were used, so at most 2 observed rows
        frames = np.concatenate([g["frame_index"][()][g["observed"][()]] for g in f["tracks"].values()])
    assert np.bincount(frames).max() <= 2


def test_utf8_bom_is_accepted_in_tum_json_and_manifest(clip, tmp_path):
    bom = b"\xef\xbb\xbf"
    traj = _write_traj(tmp_path / "t.txt", _traj_lines(clip), bom=True)
    K = tmp_path / "K.json"
    K.write_bytes(bom + (clip / "intrinsics.json").read_bytes())
    dets = tmp_path / "d.json"
    dets.write_bytes(bom + (clip / "dets.json").read_bytes())
    man = tmp_path / "jobs.csv"
    man.write_bytes(bom + f"video,poses,intrinsics,output\n{clip / 'video.mp4'},{traj},{K},o.h5\n".encode())
    r = run_cli("track", "--manifest", man, "--out-dir", tmp_path, "--detections", dets)
    assert r.returncode == 0, r.stderr
    with h5py.File(tmp_path / "o.h5") as f:
        assert f.attrs["complete"] and len(f["tracks"]) > 0


# -- readers: render, export ply / npz, eval --tracks ----------------------------------------------
def _broken(kind):
    def make(good, path):
        path.write_bytes(good.read_bytes())
        with h5py.File(path, "r+") as f:
            if kind == "no-tracks":
                del f["tracks"]
            elif kind == "no-dataset":
                del f[f"tracks/{next(iter(f['tracks']))}/world/root"]
            elif kind == "version-99":
                f.attrs["format_version"] = 99
            elif kind == "incomplete":
                f.attrs["complete"] = False
        return path

    return make


BROKEN = {
    "no-tracks": "lacks /tracks",
    "no-dataset": "lacks /tracks/",
    "version-99": "format_version 99",
    "incomplete": "complete = False",
}
READERS = {
    "render": lambda t, clip, out: ["render", t, clip / "video.mp4", "-o", out / "v.mp4"],
    "export-ply": lambda t, clip, out: ["export", "ply", t, "-o", out / "ply"],
    "export-npz": lambda t, clip, out: ["export", "npz", t, "-o", out / "p.npz"],
    "eval": lambda t, clip, out: ["eval", "--tracks", t, "--gt", clip / "sequenceFiles/test/synth_000.pkl", "-o", out / "rep"],
}


@pytest.fixture(scope="module")
def broken_reads(clip, baseline, tmp_path_factory) -> dict:
    """Every reader on every broken tracks file, each in its own folder, run once and all in one
    process: {(command, kind): (result, the broken file, the outputs' folder, sha256 before)}."""
    cases = {}
    for command, args in READERS.items():
        for kind in BROKEN:
            tmp = tmp_path_factory.mktemp(f"{command}-{kind}")
            bad = _broken(kind)(baseline, tmp / "t.h5")
            outs = tmp / "outs"
            outs.mkdir()
            cases[command, kind] = (bad, outs, _sha([bad, clip / "video.mp4"]), args(bad, clip, outs))
    results = run_cli_batch(*(c[3] for c in cases.values()))
    return {key: (r, *c[:3]) for (key, c), r in zip(cases.items(), results)}


@pytest.mark.parametrize("kind", BROKEN)
@pytest.mark.parametrize("command", READERS)
def test_readers_refuse_broken_tracks_files(command, kind, clip, broken_reads):
    r, bad, outs, before = broken_reads[command, kind]
    _refused(r, "t.h5", BROKEN[kind])
    assert list(outs.iterdir()) == []  # export ply made no folder, nothing else was written
    assert _sha([bad, clip / "video.mp4"]) == before


def test_export_ply_with_nothing_to_export_leaves_no_folder(baseline, tmp_path):
    r = run_cli("export", "ply", baseline, "-o", tmp_path / "ply", "--frames", "1000:2000")
    _refused(r, "nothing to export")
    assert not (tmp_path / "ply").exists()


# -- manifests -------------------------------------------------------------------------------------
def _manifest(tmp_path, header, rows, bom=False):
    p = tmp_path / "jobs.csv"
    p.write_text(("\ufeff" if bom else "") + "\n".join([header, *rows]) + "\n")
    return p


def _row(clip, output, poses=None):
    return f"{clip / 'video.mp4'},{clip / 'traj.txt' if poses is None else poses},{clip / 'intrinsics.json'},{output}"


@pytest.mark.parametrize(
    "header,rows,needles",
    [
        ("video,intrinsics,output", ["{v},{k},o.h5"], ["line 1", "lacks the columns poses"]),
        ("vidoe,poses,intrinsics,output", ["{v},{p},{k},o.h5"], ["line 1", "'vidoe'", "did you mean 'video'"]),
        ("video,poses,intrinsics,output", ["{v},{p},{k},o.h5", "{v},{p},{k},./o.h5"], ["lines 2 and 3", "both write"]),
    ],
    ids=["no-poses-column", "misspelt-column", "two-rows-one-output"],
)
def test_manifest_refused_up_front(header, rows, needles, clip, tmp_path):
    fill = dict(v=clip / "video.mp4", p=clip / "traj.txt", k=clip / "intrinsics.json")
    man = _manifest(tmp_path, header, [r.format(**fill) for r in rows])
    before = _sha([man])
    r = run_cli("track", "--manifest", man, "--out-dir", tmp_path, "--detections", clip / "dets.json")
    _refused(r, "jobs.csv", *needles)
    _nothing_at(tmp_path / "o.h5")
    assert _sha([man]) == before


def test_bad_manifest_rows_are_reported_by_line_and_the_others_run(clip, tmp_path):
    (tmp_path / "garbage.h5").write_text("garbage")
    rows = [
        _row(clip, "empty_poses.h5", poses=""),  # line 2: a static camera must be asked for
        _row(clip, "static.h5", poses="static"),  # line 3
        f"{tmp_path / 'missing.mp4'},{clip / 'traj.txt'},{clip / 'intrinsics.json'},missing.h5",  # line 4
        _row(clip, "garbage.h5"),  # line 5: not a tracks file, so not "done": run (and replaced)
        _row(clip, "good.h5"),  # line 6
    ]
    man = _manifest(tmp_path, "video,poses,intrinsics,output", rows)
    before = _sha([man])
    r = run_cli("track", "--manifest", man, "--out-dir", tmp_path, "--detections", clip / "dets.json", "--json")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 3, r.stderr
    assert "jobs.csv:line 2: empty poses" in errors[0] and "'static'" in errors[0]
    assert "jobs.csv:line 4:" in errors[1] and "video not found" in errors[1]
    assert "2 of 5 rows failed (line 2, 4)" in errors[2]
    for name in ("static.h5", "good.h5", "garbage.h5"):
        with h5py.File(tmp_path / name) as f:
            assert f.attrs["complete"]
    with h5py.File(tmp_path / "static.h5") as f:
        assert np.allclose(f["frames/T_WC"][()], np.eye(4))
    _nothing_at(tmp_path / "empty_poses.h5")
    _nothing_at(tmp_path / "missing.h5")
    assert _sha([man]) == before
    results = json.loads(r.stdout)
    assert [x["line"] for x in results] == [2, 3, 4, 5, 6]


def test_manifest_no_overwrite_reports_an_output_that_is_not_a_tracks_file(clip, tmp_path):
    (tmp_path / "garbage.h5").write_text("garbage")
    man = _manifest(tmp_path, "video,poses,intrinsics,output", [_row(clip, "garbage.h5")])
    before = _sha([man, tmp_path / "garbage.h5"])
    r = run_cli("track", "--manifest", man, "--out-dir", tmp_path, "--detections", clip / "dets.json", "--no-overwrite")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert "jobs.csv:line 2:" in errors[0] and "not a complete glopro tracks file" in errors[0], r.stderr
    assert "1 of 1 rows failed (line 2)" in errors[-1]
    assert _sha([man, tmp_path / "garbage.h5"]) == before
