import json

import numpy as np
import pandas as pd
from helpers import run_cli
from tracking.test_track import _person_of_track, tracks_file  # noqa: F401  (fixture)

from glopro_cli.io.hdf5_tracks import read_tracks
from glopro_cli.io.threedpw import read_3dpw


def test_eval_of_a_tracks_file_matches_a_g_mpjpe_recomputed_from_the_files(clip, tracks_file, tmp_path):  # noqa: F811
    gt_path = clip / "sequenceFiles/test/synth_000.pkl"
    r = run_cli("eval", "--tracks", tracks_file, "--gt", gt_path, "-o", tmp_path / "rep")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["rows"] >= 1
    for f in ("report.csv", "summary.md", "chi2.png", "coverage.png", "trajectories.png"):
        assert (tmp_path / "rep" / f).is_file()
    rep = pd.read_csv(tmp_path / "rep/report.csv")
    data = read_tracks(tracks_file)
    seq = read_3dpw(gt_path)
    owner = _person_of_track(data, seq)
    for tid, p in owner.items():
        tr = data["tracks"][tid]
        fi = tr["frame_index"]
        err = np.linalg.norm(tr["world/joints"][:, :24] - seq.joint_positions[p, fi], axis=-1).mean()
        row = rep[rep["person"] == p].iloc[0]
        assert abs(row["G-MPJPE"] - 1000 * err) < 0.5, (row["G-MPJPE"], 1000 * err)
        assert 0 <= row["coverage95"] <= 1
    # the tracking metrics of the sequence (GT detections: every visible person-frame tracked, no switch)
    assert (rep["IDsw"] == 0).all() and (rep["IDF1"] > 0.9).all() and (rep["GT_coverage"] > 0.9).all()
    assert "## Tracking" in (tmp_path / "rep/summary.md").read_text()


def test_eval_needs_a_root_or_tracks(tmp_path):
    r = run_cli("eval", "-o", tmp_path / "rep")
    assert r.returncode == 2 and "--root" in r.stderr
