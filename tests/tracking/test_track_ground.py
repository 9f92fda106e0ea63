"""`glopro track --ground PLANE` and `--ground up:AXIS`: the floor is a measurement, recorded in the file's config,
and the variances get the map fitted for that mode."""

import json

import h5py
import numpy as np
import pytest

from glopro_cli.errors import GloProError
from glopro_cli.io.hdf5_tracks import read_tracks
from glopro_cli.options import parse_ground
from glopro_cli.tracking.run import TrackOptions, run_track


def test_track_with_a_given_floor(clip, tmp_path):
    out = tmp_path / "ground.h5"
    opts = TrackOptions(detections=str(clip / "dets.json"), ground="0,1,0,0")
    run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts)
    data = read_tracks(out)
    assert data["tracks"]
    for tr in data["tracks"].values():
        cov = tr["camera/root_cov"]
        np.testing.assert_allclose(np.diagonal(cov, axis1=1, axis2=2), tr["camera/transl_var"], rtol=1e-4, atol=1e-9)
        assert np.allclose(cov, cov.transpose(0, 2, 1), atol=1e-7)
    with h5py.File(out) as f:
        cfg = json.loads(f.attrs["config"])
        calibrated_with = f.attrs["calibration_ground"]
    assert cfg["tracker"]["ground"] == [0.0, 1.0, 0.0, -0.0] and cfg["track"]["ground"] == "0,1,0,0"
    assert calibrated_with == "0,1,0,0"  # the shipped map for a given floor (fitted with the synthetic one)


def test_a_bad_ground_is_one_line():
    with pytest.raises(GloProError, match="four numbers"):
        parse_ground("0,1,0")
    with pytest.raises(GloProError, match="no finite normal"):
        parse_ground("0,0,0,1")


def test_track_with_a_known_up_direction_records_it(clip, tmp_path):
    out = tmp_path / "up.h5"
    opts = TrackOptions(detections=str(clip / "dets.json"), ground="up:y")
    run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts)
    assert read_tracks(out)["tracks"]
    with h5py.File(out) as f:
        cfg = json.loads(f.attrs["config"])
        calibrated_with = f.attrs["calibration_ground"]
    assert cfg["tracker"]["ground"] == "up:0,1,0" and cfg["track"]["ground"] == "up:y"
    assert calibrated_with == "up:y"  # the shipped weights' map for a known up direction
