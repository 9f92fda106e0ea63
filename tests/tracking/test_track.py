import json
import os
import signal

import h5py
import numpy as np
import pytest
from helpers import GAP, run_cli, track_clip

from glopro_cli.errors import GloProError
from glopro_cli.io.hdf5_tracks import TRACK_FIELDS, read_tracks
from glopro_cli.io.threedpw import read_3dpw
from glopro_cli.tracking.run import TrackOptions, run_track


def _track(clip, out, **kw):
    opts = TrackOptions(detections=str(clip / "dets.json"), flush_every=20, **kw)
    return run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts)


@pytest.fixture(scope="module")
def tracks_file(clip):
    out = clip / "tracks.h5"
    _track(clip, out)
    return out


def _person_of_track(data, seq):
    """GT person index of each track, by the image distance of the roots."""
    K = seq.K
    out = {}
    for tid, tr in data["tracks"].items():
        fi = tr["frame_index"]
        uv = (tr["camera/root"] @ K.T)[:, :2] / (tr["camera/root"] @ K.T)[:, 2:]
        d = []
        for p in range(seq.n_persons):
            g = seq.poses2d[p, fi, :2, 8:12:3].mean(-1)  # mid-hip of OpenPose (hips 8 and 11)
            d.append(np.nanmean(np.linalg.norm(uv - g, axis=-1)))
        out[tid] = int(np.argmin(d))
    return out


def test_one_track_per_person_and_the_same_id_through_an_occlusion(clip, tracks_file):
    data = read_tracks(tracks_file)
    seq = read_3dpw(clip / "sequenceFiles/test/synth_000.pkl")
    assert len(data["tracks"]) == 2
    owner = _person_of_track(data, seq)
    assert sorted(owner.values()) == [0, 1]
    tr = data["tracks"][next(t for t, p in owner.items() if p == 0)]
    fi = list(tr["frame_index"])
    assert all(k in fi for k in GAP)  # predicted through the gap, same id
    rows = [fi.index(k) for k in GAP]
    assert not tr["observed"][rows].any()
    assert tr["observed"][fi.index(GAP[0] - 1)] and tr["observed"][fi.index(GAP[-1] + 1)]
    # root uncertainty grows while the person is unobserved; sideways (camera x) nothing measures
    # it, while the floor (--ground auto) still holds the feet's height and so part of the depth
    var = tr["camera/transl_var"]
    root_var = var[rows].sum(-1)
    assert np.all(np.diff(root_var) > 0)
    assert var[rows[-1], 0] > 2 * var[fi.index(GAP[0] - 1), 0]
    assert root_var[-1] > 1.3 * var[fi.index(GAP[0] - 1)].sum()


def test_an_unseen_person_keeps_its_last_posture_and_world_orientation(clip, tracks_file):
    """FilterConfig.hold_pose_in_gaps: through the gap the emitted posture and the orientation
    in W are the last observed frame's, while their variances keep growing."""
    data = read_tracks(tracks_file)
    seq = read_3dpw(clip / "sequenceFiles/test/synth_000.pkl")
    owner = _person_of_track(data, seq)
    tr = data["tracks"][next(t for t, p in owner.items() if p == 0)]
    fi = list(tr["frame_index"])
    last, rows = fi.index(GAP[0] - 1), [fi.index(k) for k in GAP]
    same_rotation = lambda q, r: np.abs(np.abs((q * r).sum(-1)) - 1) < 1e-5  # noqa: E731  (q and -q)
    assert same_rotation(tr["camera/body_pose"][rows], tr["camera/body_pose"][last]).all()
    assert same_rotation(tr["world/global_orient"][rows], tr["world/global_orient"][last]).all()
    assert not same_rotation(tr["camera/body_pose"][fi.index(GAP[-1] + 1)], tr["camera/body_pose"][last]).all()
    pose_var = tr["camera/body_pose_var"][rows].sum((1, 2))
    assert np.all(np.diff(pose_var) > 0) and pose_var[0] > tr["camera/body_pose_var"][last].sum()


def test_world_root_is_the_camera_root_moved_by_T_WC(tracks_file):
    data = read_tracks(tracks_file)
    T = data["frames"]["T_WC"]
    for tr in data["tracks"].values():
        Tk = T[tr["frame_index"]]
        world = np.einsum("nab,nb->na", Tk[:, :3, :3], tr["camera/root"]) + Tk[:, :3, 3]
        assert np.allclose(world, tr["world/root"], atol=1e-4)


def test_tracks_file_matches_the_schema(tracks_file):
    with h5py.File(tracks_file) as f:
        assert f.attrs["format"] == "glopro-tracks" and f.attrs["format_version"] == 1 and f.attrs["complete"]
        for k in (
            "glopro_version",
            "created_utc",
            "intrinsics",
            "fps",
            "video_width",
            "video_height",
            "body_model",
            "body_model_sha256",
            "weights",
            "weights_sha256",
            "calibration_ground",
            "config",
        ):
            assert k in f.attrs
        assert f.attrs["calibration_ground"] == "auto"  # the shipped map, fitted with the default ground
        json.loads(f.attrs["config"])
        F = f["frames/timestamp"].shape[0]
        assert F == 72 and f["frames/T_WC"].shape == (F, 4, 4) and f["frames/pose_valid"].dtype == bool
        assert "_resume" not in f
        for tid in f["tracks"]:
            g = f["tracks"][tid]
            T = g["frame_index"].shape[0]
            for field, (shape, dtype) in TRACK_FIELDS.items():
                ds = g[field]
                assert ds.shape == (T, *shape) and ds.dtype == dtype, field
                if ds.dtype.kind == "f":
                    assert np.isfinite(ds[()]).all(), field
            for q in ("camera/body_pose", "camera/global_orient", "world/global_orient"):
                assert np.allclose(np.linalg.norm(g[q][()], axis=-1), 1, atol=1e-4)
            for v in ("camera/betas_var", "camera/body_pose_var", "camera/global_orient_var", "camera/transl_var"):
                assert (g[v][()] > 0).all()
            assert np.all(np.linalg.eigvalsh(g["world/joints_cov"][()].astype(np.float64)) > -1e-9)
            assert np.all(np.diff(g["frame_index"][()]) > 0)


def test_an_interrupted_run_resumed_equals_an_uninterrupted_one(clip, tracks_file, monkeypatch):
    out = clip / "interrupted.h5"
    opts = TrackOptions(detections=str(clip / "dets.json"), flush_every=20)

    def interrupt_at_45(k, n):
        if k == 45:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(GloProError, match="--resume"):
        run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts, progress=interrupt_at_45)
    assert not out.exists()
    partial = out.with_name(out.name + ".partial")
    with h5py.File(partial) as f:  # a valid, readable partial file
        assert f.attrs["frames_done"] == 40 and not f.attrs["complete"]  # the last flush boundary
    opts.resume = True
    run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts)
    a, b = read_tracks(tracks_file), read_tracks(out)
    assert a["tracks"].keys() == b["tracks"].keys()
    for tid in a["tracks"]:
        for field in TRACK_FIELDS:
            assert np.allclose(a["tracks"][tid][field], b["tracks"][tid][field], atol=1e-6, equal_nan=True), field
    assert np.array_equal(a["frames"]["timestamp"], b["frames"]["timestamp"])


def test_track_cli_prints_a_json_summary(clip, tmp_path):
    out = tmp_path / "t.h5"
    r = track_clip(clip, out, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["frames"] == 72 and s["tracks"] == 2 and s["observed"] > 0 and s["predicted"] >= len(GAP)
    assert out.is_file()


def test_track_without_poses_needs_static_camera(clip, tmp_path):
    r = run_cli(
        "track",
        clip / "video.mp4",
        "--intrinsics",
        clip / "intrinsics.json",
        "--detections",
        clip / "dets.json",
        "-o",
        tmp_path / "t.h5",
    )
    assert r.returncode == 2 and "--static-camera" in r.stderr
    assert not (tmp_path / "t.h5").exists()


def test_exports_write_coloured_ply_meshes_and_smplx_npz(tracks_file, tmp_path):
    import trimesh

    r = run_cli("export", "ply", tracks_file, "--out", tmp_path / "ply", "--frames", "0:10", "--frame", "world")
    assert r.returncode == 0, r.stderr
    plys = sorted((tmp_path / "ply").glob("*.ply"))
    assert len(plys) >= 10 and (tmp_path / "ply/legend.png").is_file()
    m = trimesh.load(plys[0], process=False)
    assert len(m.vertices) == 6890 and m.visual.vertex_colors.shape == (6890, 4)
    assert b"vertex colour: positional std" in plys[0].read_bytes()[:2000]
    # one colour scale for the whole export, the legend's
    scales = {next(ln for ln in p.read_bytes()[:2000].split(b"\n") if b"vertex colour" in ln) for p in plys}
    assert len(scales) == 1 and b"one scale for every mesh" in scales.pop()
    r = run_cli("export", "npz", tracks_file, "--out", tmp_path / "p.npz")
    assert r.returncode == 0, r.stderr
    z = np.load(tmp_path / "p.npz")
    assert z["track000_world_body_pose"].shape[1] == 69 and z["track000_camera_global_orient"].shape[1] == 3


def test_the_default_colour_scale_is_the_99th_percentile_of_the_file_s_vertex_stds(
    clip, tracks_file, open_model, tmp_path, monkeypatch
):
    """render, export rrd and export ply share one rule: a fixed 10 cm top left a calibrated
    file's meshes (root σ of decimetres) one saturated red."""
    import torch

    from glopro_cli.body.propagation import propagate_vertices
    from glopro_cli.io import overlay
    from glopro_cli.io.exports import std_scale, track_std_scale, vertex_std
    from glopro_cli.io.tracks_codec import decode_file

    data = read_tracks(tracks_file)
    tracks = decode_file(data)
    stds = []
    for tr in tracks.values():
        with torch.inference_mode():
            _, cov = propagate_vertices(open_model, tr.state.map(lambda a: a.float()), tr.var.float())
        stds.append(vertex_std(cov).numpy().ravel())
    exact = float(np.percentile(np.concatenate(stds), 99))
    estimate = track_std_scale(tracks, open_model)  # rows and vertices subsampled
    assert abs(estimate - exact) < 0.05 * exact
    assert std_scale([]) == 0.1 and std_scale([np.zeros(5)]) == 0.1  # nothing to scale: 10 cm
    # render draws its legend (and its colours) on that scale unless --vmax is given
    seen = []
    legend = overlay._frame_legend
    monkeypatch.setattr(overlay, "_frame_legend", lambda vmax, h: seen.append(vmax) or legend(vmax, h))
    overlay.render_overlay(data, open_model, clip / "video.mp4", tmp_path / "a.mp4")
    overlay.render_overlay(data, open_model, clip / "video.mp4", tmp_path / "b.mp4", vmax=0.25)
    assert seen == [estimate, 0.25]
