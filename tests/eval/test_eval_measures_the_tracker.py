"""`glopro eval` (GT-associated observations) and `glopro track --detections` run one filter step
(``models.filter``): on the same observations they give the same posteriors, frame by frame."""

import numpy as np
import torch
from helpers import GAP, track_clip

from glopro_cli.body.model import load_body_model
from glopro_cli.data.observations import TrackObservations
from glopro_cli.data.sequences import load_tracks
from glopro_cli.detect.json_io import read_detections
from glopro_cli.detect.sources import ThreeDPWSource
from glopro_cli.eval.runner import predict_sequence
from glopro_cli.io.hdf5_tracks import read_tracks
from glopro_cli.io.threedpw import read_3dpw
from glopro_cli.models.checkpoint import load_checkpoint
from glopro_cli.paths import weights_dir


def _observations_from_json(clip, seq):
    """Each GT person's observations, exactly as the tracker reads them from dets.json (the JSON
    rounds coordinates, so they are taken from the file, labelled by the source that wrote it)."""
    _, frames = read_detections(clip / "dets.json")
    src = ThreeDPWSource(seq)
    P, N = seq.n_persons, seq.n_frames
    obs = [
        TrackObservations(
            np.zeros((N, 33, 2)), np.tile(np.eye(2), (N, 33, 1, 1)), np.zeros((N, 33)), np.zeros((N, 4)), np.zeros(N, bool)
        )
        for _ in range(P)
    ]
    for k in range(N):
        truth = [d for d in src(k) if not (d.person == 0 and k in GAP)]  # as the fixture wrote them
        read = frames.get(k, [])
        assert len(truth) == len(read)
        for t, d in zip(truth, read):
            o = obs[t.person]
            o.kp[k], o.kp_cov[k], o.bbox[k], o.found[k] = d.keypoints[:, :2], d.kp_cov, d.bbox, True
            o.conf[k] = d.keypoints[:, 2] * d.presence
    return obs


def test_eval_and_track_give_the_same_posteriors_frame_by_frame(clip, tmp_path):
    out = tmp_path / "t.h5"
    # the floor off: with `--ground auto` a tentative track's feet do not vote in `track` (it may
    # be on an object), while eval's given association confirms every track at its first hit
    r = track_clip(clip, out, "--ground", "off")
    assert r.returncode == 0, r.stderr
    data = read_tracks(out)
    seq_path = clip / "sequenceFiles/test/synth_000.pkl"
    seq = read_3dpw(seq_path)
    body = load_body_model()
    model = load_checkpoint(weights_dir() / "glopro_lift.pt")[0].eval()
    obs = _observations_from_json(clip, seq)
    compared = 0
    tracks = load_tracks(seq_path, body)
    gt_poses = [predict_sequence(model, body, tracks, obs, ground="off")]
    # the camera poses as `glopro track` read them from traj.txt (9 decimals): the 3DPW file's own
    # differ by ~1e-9, which the 12 predicted frames of the gap amplify to ~1e-5 m
    T_track = torch.as_tensor(data["frames"]["T_WC"])
    for t in tracks:
        t.T_WC = T_track
    for track, pred, pred_gt in zip(tracks, predict_sequence(model, body, tracks, obs, ground="off"), *gt_poses):
        np.testing.assert_allclose(pred_gt.g.mean.r_CH.numpy(), pred.g.mean.r_CH.numpy(), atol=1e-4)
        ok = np.isfinite(pred.g.mean.r_CH.numpy()).all(-1)
        # the track of this person: the one whose observed boxes are this person's
        tid = next(
            t
            for t, tr in data["tracks"].items()
            if np.allclose(tr["bbox"][tr["observed"]][0], obs[track.person].bbox[tr["frame_index"][tr["observed"]][0]], atol=1e-3)
        )
        tr = data["tracks"][tid]
        fi = tr["frame_index"]
        assert set(fi) == set(np.nonzero(ok)[0])  # the same frames have an estimate
        assert (tr["observed"] == pred.observed[fi]).all()
        m, var = pred.g.mean, pred.g.var
        pairs = {
            "camera/root": m.r_CH,
            "camera/betas": m.betas,
            "camera/body_pose": m.theta,
            "camera/global_orient": m.q_CH,
            "camera/betas_var": var[:, :10],
            "camera/transl_var": var[:, 79:82],
            "camera/global_orient_var": var[:, 82:85],
        }
        for key, ref in pairs.items():
            np.testing.assert_allclose(tr[key], ref.numpy()[fi], atol=1e-6, rtol=0, err_msg=key)
        assert (~tr["observed"]).sum() >= (len(GAP) if track.person == 0 else 0)
        compared += len(fi)
    assert compared > 100


def test_hmr_evaluation_feeds_the_cached_crops_through_the_tracker(clip):
    """The hmr image model reads each person's cached crop (Detection.crop); a frame without a
    crop is unobserved."""
    from glopro_cli.models.glopro import GloPro, GloProConfig
    from glopro_cli.models.image import ImageModelConfig

    seq_path = clip / "sequenceFiles/test/synth_000.pkl"
    seq = read_3dpw(seq_path)
    body = load_body_model()
    torch.manual_seed(0)
    model = GloPro(GloProConfig(image=ImageModelConfig(kind="hmr", crop_size=32))).eval()
    obs = _observations_from_json(clip, seq)
    tracks = load_tracks(seq_path, body)
    rng = np.random.default_rng(0)
    crops = {
        (t.person, k): rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)
        for t in tracks
        for k in range(seq.n_frames)
        if obs[t.person].found[k] and k % 3
    }
    preds = predict_sequence(model, body, tracks, obs, crops)
    for t, pred in zip(tracks, preds):
        has_crop = np.array([(t.person, k) in crops for k in range(seq.n_frames)])
        assert (pred.observed == has_crop).all()
        assert np.isfinite(pred.g.mean.r_CH.numpy()[has_crop]).all()
