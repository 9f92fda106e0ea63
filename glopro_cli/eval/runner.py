"""The evaluation runner: wires sequences (3DPW or synthetic, one loader), observations, the
causal model and the GT to the metric functions. No metric is computed here."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..body.lbs import joints45, pose_chain, skin
from ..body.model import BodyModel
from ..body.propagation import joints45_points, propagate_points
from ..body.state import BodyState, ErrSlices
from ..errors import GloProError
from ..geometry.camera import pixel_rays
from ..models.gaussian import BodyGaussian
from ..models.glopro import GloPro, causal_filter, load_checkpoint
from ..models.inputs import lift_input
from ..models.layers import mean_raw, raw_to_state
from ..data.sequences import PersonTrack, load_tracks, sequence_files
from ..data.observations import TrackObservations, load_observations
from . import metrics as M

FOOT_IDS = (29, 30, 31, 32, 33, 34)  # toes and heels among the 45 joints


@dataclass
class PersonPrediction:
    """Camera-frame posteriors (N rows, NaN where none), observed (N,), seconds per frame."""

    g: BodyGaussian
    observed: np.ndarray
    seconds_per_frame: float


def predict_person(model: GloPro, track: PersonTrack, obs: TrackObservations, crops: dict | None = None) -> PersonPrediction:
    """The causal filter over one GT-associated person; ``crops`` (frame -> RGB crop) feed the
    hmr image model, frames without a crop count as unobserved."""
    inputs = []
    for k in range(track.n_frames):
        if not obs.found[k] or (crops is not None and k not in crops):
            inputs.append(None)
            continue
        sl = slice(k, k + 1)
        x = lift_input(obs.kp[sl], obs.kp_cov[sl] + 1e-3 * np.eye(2), obs.conf[sl], obs.bbox[sl], track.intrinsics)
        if crops is not None:
            x.image = torch.as_tensor(crops[k]).permute(2, 0, 1)[None].float() / 255.0
        inputs.append(x)
    t0 = time.perf_counter()
    g, observed = causal_filter(model, inputs, track.T_WC)
    dt = (time.perf_counter() - t0) / max(track.n_frames, 1)
    return PersonPrediction(g, observed.numpy(), dt)


def predict_baseline(track: PersonTrack, obs: TrackObservations, height: float = 1.7, max_age: int = 45) -> PersonPrediction:
    """The mean body at the detected box: mean shape, rest posture, upright and facing the
    camera, the pelvis on the box centre's ray at the depth where a ``height`` m person fills
    the box height; held through up to ``max_age`` frames without a detection (as long as a
    GloPro track would live)."""
    N = track.n_frames
    K = track.K.float()
    base = raw_to_state(mean_raw()[None], torch.zeros(1))  # in V: upright, facing the camera
    rows, last, misses = [], None, 0
    for k in range(N):
        misses = 0 if obs.found[k] else misses + 1
        if misses > max_age:
            last = None
        if obs.found[k]:
            b = torch.as_tensor(obs.bbox[k], dtype=torch.float32)
            h = float(b[3] - b[1])
            z = float(K[1, 1]) * height / max(h, 1.0)
            ray = pixel_rays(0.5 * (b[:2] + b[2:]), K)
            last = BodyState(base.betas, base.theta, (ray / ray[2] * z)[None], base.q_CH)
        rows.append(last)
    nan = BodyState(*(torch.full_like(a, float("nan")) for a in (base.betas, base.theta, base.r_CH, base.q_CH)))
    st = [r if r is not None else nan for r in rows]
    mean = BodyState(*(torch.cat([getattr(s, f) for s in st]) for f in ("betas", "theta", "r_CH", "q_CH")))
    return PersonPrediction(BodyGaussian(mean, torch.zeros(N, 85)), obs.found.copy(), 0.0)


def _world_points(body: BodyModel, state: BodyState, T_WC: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """World-frame joints (N,45,3) and vertices (N,V,3) of camera-frame states."""
    with torch.inference_mode():
        posed = skin(body, state.map(lambda a: a.float()))
    R, t = T_WC[:, :3, :3].float(), T_WC[:, :3, 3].float()
    j = posed.joints @ R.transpose(1, 2) + t[:, None]
    v = posed.vertices @ R.transpose(1, 2) + t[:, None]
    return j.numpy().astype(np.float64), v.numpy().astype(np.float64)


def evaluate_person(
    body: BodyModel, track: PersonTrack, pred: PersonPrediction, calibrated: bool, gt_body: BodyModel | None = None
) -> dict:
    """All metrics for one person of one sequence (frames with an estimate and a valid camera).
    Predictions are skinned with ``body``, the GT with ``gt_body`` (real 3DPW: the person's
    gendered SMPL model; default: ``body``)."""
    gt_body = gt_body or body
    valid = np.isfinite(pred.g.mean.r_CH.numpy()).all(-1) & track.valid.numpy().astype(bool)
    idx = np.nonzero(valid)[0]
    if len(idx) < 3:
        return {}
    sel = lambda a: a[idx]  # noqa: E731
    g = pred.g.map(sel)
    gt = track.gt_C.map(sel)
    T = track.T_WC[idx]
    pj, pv = _world_points(body, g.mean, T)
    gj, gv = _world_points(gt_body, gt, T)
    out = {
        "frames": int(len(idx)),
        "observed_frames": int(pred.observed[idx].sum()),
        "G-MPJPE": M.mpjpe(pj[:, :24], gj[:, :24]),
        "PA-MPJPE": M.pa_mpjpe(pj[:, :24], gj[:, :24]),
        "G-PVE": M.mpjpe(pv, gv),
        "G-Accel": M.accel_error(pj[:, :24], gj[:, :24]),
        "W-MPJPE100": M.chunked_world_mpjpe(pj[:, :24], gj[:, :24], 100, 2),
        "WA-MPJPE100": M.chunked_world_mpjpe(pj[:, :24], gj[:, :24], 100, None),
        "RTE%": M.rte(pj[:, 0], gj[:, 0]),
        "jitter": M.jitter(pj[:, :24]),
        "foot_sliding_mm": M.foot_sliding(pj[:, list(FOOT_IDS)], gj[:, list(FOOT_IDS)]),
        "G-MPJPE_observed": M.mpjpe(pj[:, :24], gj[:, :24], pred.observed[idx]) if pred.observed[idx].any() else float("nan"),
        "G-MPJPE_unobserved": M.mpjpe(pj[:, :24], gj[:, :24], ~pred.observed[idx]) if (~pred.observed[idx]).any() else float("nan"),
        "seconds_per_frame": pred.seconds_per_frame,
    }
    # for the trajectory plot: world roots and the root covariance rotated into the world
    Rw = T[:, :3, :3].double().numpy()
    var_r = g.var[:, ErrSlices.r_CH].double().numpy()
    out["_traj"] = (gj[:, 0], pj[:, 0], Rw @ (var_r[..., None] * Rw.transpose(0, 2, 1)))
    if calibrated:
        # χ² is invariant to the frame: compare in the camera frame
        with torch.inference_mode():
            chain = pose_chain(body, g.mean.map(lambda a: a.float()))
            mean, cov = propagate_points(body, chain, joints45_points(body, chain), g.var.float())
            gt45 = joints45(gt_body, pose_chain(gt_body, gt.map(lambda a: a.float())))
        err = gt45.double().numpy() - mean.double().numpy()
        chi2 = M.chi2_values(err, cov.double().numpy() + 1e-10 * np.eye(3))
        cov_levels = M.chi2_coverage(chi2)
        out["chi2_mean"] = float(np.mean(chi2))
        for lvl, v in cov_levels.items():
            out[f"coverage{int(lvl * 100)}"] = v
        e = gt.map(lambda a: a.double()).boxminus(g.mean.map(lambda a: a.double())).numpy()
        out["state_NLL"] = M.gaussian_nll(e, g.var.double().numpy())
        out["_chi2"] = chi2
    return out


def evaluate_split(
    root: Path,
    split: str,
    body: BodyModel,
    variants: dict[str, Path | None],
    observations: str = "landmarks",
    progress: Callable[[str], None] | None = None,
    gt_bodies: dict[str, BodyModel] | None = None,
) -> list[dict]:
    """One row per sequence × person × variant (``None`` weights = the box baseline);
    ``gt_bodies`` maps 3DPW genders ('m', 'f', 'n') to the body models of the GT."""
    files = sequence_files(root, split)
    if not files:
        raise GloProError(f"no sequences under {root}/sequenceFiles/{split}")
    models = {}
    for name, w in variants.items():
        if w is not None:
            models[name] = load_checkpoint(w)[0].eval()
    rows = []
    hmr_sizes = {m.cfg.image.crop_size for m in models.values() if m.cfg.image.kind == "hmr"}
    for f in files:
        crops_by_size = {}
        for size in hmr_sizes:  # the hmr model reads RGB crops: every observed frame's, cached
            from ..data.observations import build_crops, crops_path

            path = crops_path(root, f.stem, size)
            if not path.is_file():
                build_crops(f, size, every=1, source=observations)
            with np.load(path) as z:  # read each array once (an NpzFile decompresses per access)
                arr, person, frame = z["crops"], z["person"], z["frame"]
            crops_by_size[size] = {(int(p), int(k)): arr[r] for r, (p, k) in enumerate(zip(person, frame))}
        for track in load_tracks(f, body, gt_bodies):
            obs = load_observations(root, track, observations)
            for name in variants:
                if progress:
                    progress(f"{track.name} #{track.person} {name}")
                if name in models:
                    m = models[name]
                    crops = None
                    if m.cfg.image.kind == "hmr":
                        allc = crops_by_size[m.cfg.image.crop_size]
                        crops = {k: c for (p, k), c in allc.items() if p == track.person}
                    pred = predict_person(m, track, obs, crops)
                    calibrated = models[name].cfg.variant != "no-cov"
                else:
                    pred = predict_baseline(track, obs)
                    calibrated = False
                r = evaluate_person(body, track, pred, calibrated, (gt_bodies or {}).get(track.gender))
                if r:
                    rows.append({"sequence": track.name, "person": track.person, "variant": name, **r})
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for r in rows:
        r["peak_rss_MB"] = peak  # of the whole evaluation process
    return rows


def predictions_from_tracks(data: dict, tracks: list[PersonTrack]) -> dict[int, PersonPrediction]:
    """Match the tracks of a tracks file to the GT persons (greedy on the mean image distance of
    the root over shared frames) and turn each matched track into a PersonPrediction."""
    from ..io.exports import track_states
    from ..geometry.camera import project

    N = tracks[0].n_frames
    cand = []
    for tid, tr in data["tracks"].items():
        fi = tr["frame_index"]
        for p, t in enumerate(tracks):
            ok = fi < N
            if not ok.any():
                continue
            K = t.K
            uv_p = project(torch.as_tensor(tr["camera/root"][ok], dtype=torch.float64), K)
            uv_g = project(t.gt_C.r_CH[fi[ok]], K)
            cand.append((float((uv_p - uv_g).norm(dim=-1).mean()), tid, p))
    out: dict[int, PersonPrediction] = {}
    used = set()
    for d, tid, p in sorted(cand):
        if p in out or tid in used or d > 100:
            continue
        used.add(tid)
        tr = data["tracks"][tid]
        rows = np.arange(len(tr["frame_index"]))
        st, var = track_states(tr, rows)
        nanst = BodyState(*(torch.full((N, *a.shape[1:]), float("nan"), dtype=torch.float64) for a in (st.betas, st.theta, st.r_CH, st.q_CH)))
        lv = torch.full((N, 85), float("nan"), dtype=torch.float64)
        fi = tr["frame_index"]
        for f_, a, b in zip(("betas", "theta", "r_CH", "q_CH"), (nanst.betas, nanst.theta, nanst.r_CH, nanst.q_CH),
                            (st.betas, st.theta, st.r_CH, st.q_CH)):  # fmt: skip
            a[fi] = b.double()
        lv[fi] = torch.log(var.double().clamp_min(1e-12))
        observed = np.zeros(N, bool)
        observed[fi] = tr["observed"]
        out[p] = PersonPrediction(BodyGaussian(nanst, lv), observed, 0.0)
    return out


def evaluate_tracks_file(body: BodyModel, tracks_path: Path, gt_path: Path, variant: str = "tracks") -> list[dict]:
    """Evaluate an existing tracks file against a 3DPW(-format) sequence."""
    from ..io.hdf5_tracks import read_tracks

    data = read_tracks(tracks_path)
    tracks = load_tracks(gt_path, body)
    preds = predictions_from_tracks(data, tracks)
    rows = []
    for p, pred in preds.items():
        r = evaluate_person(body, tracks[p], pred, calibrated=True)
        if r:
            rows.append({"sequence": tracks[p].name, "person": p, "variant": variant, **r})
    return rows


def evaluate_with_tracker(
    root: Path, split: str, body: BodyModel, variants: dict[str, Path | None], work: Path, progress=None
) -> list[dict]:
    """``--boxes detector``: the full pipeline (detector + tracker) on each sequence's video, its
    tracks matched to the GT people. Needs video.mp4, traj.txt and intrinsics.json beside the
    sequence (the synthetic layout)."""
    from ..io.threedpw import read_3dpw
    from ..tracking.run import TrackOptions, run_track

    rows = []
    for f in sequence_files(root, split):
        seq = read_3dpw(f)
        video = seq.video_path()
        if video is None:
            raise GloProError("--boxes detector needs the sequence's video.mp4 (real 3DPW: use --boxes gt)", f)
        side = video.parent
        for name, w in variants.items():
            if w is None:
                continue
            if progress:
                progress(f"{seq.name} {name} (tracking)")
            out = work / f"{seq.name}_{name}.h5"
            run_track(video, out, side / "intrinsics.json", side / "traj.txt", TrackOptions(weights=str(w)))
            rows += evaluate_tracks_file(body, out, f, variant=name)
    return rows
