"""`glopro track --manifest --workers N` runs the jobs on a local Dask cluster (worker
processes, loopback only) and writes the same files as the sequential run; a broken job fails
alone, reported by its line, and finished outputs are skipped on a second run."""

from __future__ import annotations

import json

import av
import h5py
import numpy as np
import pytest
from helpers import run_cli

from glopro_cli.detect.json_io import read_detections, write_detections
from glopro_cli.errors import GloProError
from glopro_cli.tracking.cluster import run_on_dask
from glopro_cli.tracking.run import TrackOptions

FRAMES = 10  # a short cut of the test clip: four jobs stay a few seconds each


@pytest.fixture(scope="module")
def short(clip, tmp_path_factory):
    """The test clip's first FRAMES frames (H.264) with their detections."""
    d = tmp_path_factory.mktemp("short")
    with av.open(str(clip / "video.mp4")) as src, av.open(str(d / "short.mp4"), "w") as dst:
        st = dst.add_stream("libx264", rate=30)
        st.width, st.height, st.pix_fmt = 320, 240, "yuv420p"
        for k, frame in enumerate(src.decode(video=0)):
            if k == FRAMES:
                break
            frame.pts = None
            for pkt in st.encode(av.VideoFrame.from_ndarray(frame.to_ndarray(format="rgb24"), format="rgb24")):
                dst.mux(pkt)
        for pkt in st.encode():
            dst.mux(pkt)
    _, frames = read_detections(clip / "dets.json")
    write_detections(d / "dets.json", {k: v for k, v in frames.items() if k < FRAMES}, 320, 240)
    return d


def _manifest(clip, short, path):
    v, k, p = short / "short.mp4", clip / "intrinsics.json", clip / "traj.txt"
    rows = [
        "video,poses,intrinsics,output",
        f"{v},{p},{k},a.h5",
        f"{v},static,{k},b.h5",
        f"{short / 'missing.mp4'},{p},{k},broken.h5",
        f"{v},{p},{k},d.h5",
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def _datasets(path) -> dict:
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def _same_files(a, b):
    da, db = _datasets(a), _datasets(b)
    assert sorted(da) == sorted(db)
    for name, x in da.items():
        y = db[name]
        if np.issubdtype(np.asarray(x).dtype, np.floating):
            np.testing.assert_allclose(y, x, atol=1e-6, rtol=0, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(y, x, err_msg=name)


def test_manifest_on_a_local_dask_cluster_matches_the_sequential_run(clip, short, tmp_path):
    man = _manifest(clip, short, tmp_path / "jobs.csv")
    common = ["track", "--manifest", man, "--detections", short / "dets.json", "--json"]
    seq = run_cli(*common, "--out-dir", tmp_path / "seq")
    par = run_cli(*common, "--out-dir", tmp_path / "dask", "--workers", "2")
    for r in (seq, par):
        assert r.returncode == 2, r.stderr  # the broken job, and only it
        errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
        assert len(errors) == 2, r.stderr
        assert "jobs.csv:line 4:" in errors[0] and "missing.mp4" in errors[0] and "video not found" in errors[0]
        assert "1 of 4 rows failed (line 4)" in errors[1]
        assert "Traceback" not in r.stderr
    results = json.loads(par.stdout)
    assert [r["line"] for r in results] == [2, 3, 4, 5]
    assert [("error" in r) for r in results] == [False, False, True, False]
    assert not (tmp_path / "dask" / "broken.h5").exists()
    for name in ("a.h5", "b.h5", "d.h5"):
        with h5py.File(tmp_path / "dask" / name) as f:
            assert f.attrs["complete"] and len(f["tracks"]) > 0
        _same_files(tmp_path / "seq" / name, tmp_path / "dask" / name)
    again = run_cli(*common, "--out-dir", tmp_path / "dask", "--workers", "2")
    assert again.returncode == 2
    assert [r.get("skipped", False) for r in json.loads(again.stdout)] == [True, True, False, True]


def test_scheduler_or_workers_need_a_manifest_and_not_both(clip, short, tmp_path):
    r = run_cli("track", short / "short.mp4", "--intrinsics", clip / "intrinsics.json", "--static-camera", "--workers", "2")
    assert r.returncode == 2 and "--manifest" in r.stderr
    with pytest.raises(GloProError, match="not both"):
        run_on_dask([], TrackOptions(), lambda r: r, scheduler="tcp://127.0.0.1:1", workers=2)


def test_jobs_run_on_an_existing_scheduler_by_its_address(tmp_path):
    """--scheduler tcp://HOST:PORT: here a loopback cluster started by the test; a missing video
    comes back as that job's error, through the same run_job as the sequential mode."""
    from distributed import LocalCluster

    jobs = [
        {
            "video": tmp_path / "missing.mp4",
            "poses": None,
            "intrinsics": tmp_path / "k.json",
            "output": tmp_path / "o.h5",
            "line": 7,
        }
    ]
    seen = []

    def report(r):
        seen.append(r)
        return r

    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1", dashboard_address=None
    ) as cl:
        results = run_on_dask(jobs, TrackOptions(static_camera=True), report, scheduler=cl.scheduler_address)
    assert len(results) == 1 and results[0]["line"] == 7 and "video not found" in results[0]["error"]
    assert seen == results
