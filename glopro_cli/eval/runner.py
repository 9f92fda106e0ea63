"""The evaluation runner: wires sequences (3DPW or synthetic, one loader), observations, the
causal model and the GT to the metric functions. No metric is computed here."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..body.joints import FOOT_IDS, N_SMPL_JOINTS
from ..body.lbs import skin
from ..body.model import BodyModel
from ..body.state import ERR_DIM, BodyState, ErrSlices
from ..data.observations import TrackObservations, load_observations
from ..data.sequences import PersonTrack, load_tracks, sequence_files
from ..errors import GloProError
from ..geometry.camera import pixel_rays
from ..models.checkpoint import load_checkpoint
from ..models.filter import FilterConfig
from ..models.gaussian import BodyGaussian
from ..models.glopro import GloPro
from ..models.layers import mean_raw, raw_to_state
from ..options import DEFAULT_GROUND
from . import metrics as M
from . import world_errors as W

J24 = N_SMPL_JOINTS  # the metrics' joints: SMPL's kinematic ones


@dataclass
class PersonPrediction:
    """Camera-frame posteriors (N rows, NaN where none), observed (N,), seconds per frame;
    root_cov (N,3,3): the root position's full covariance in C where the tracker gives one (the
    world root filter; NaN elsewhere), None when it gives none; seen (N,): how many frames the
    filter behind each row had observed the person in (0 where no row; None: not recorded);
    speed (N,): the root speed in W the tracker gave each row's calibration (0 where no row;
    None: not recorded)."""

    g: BodyGaussian
    observed: np.ndarray
    seconds_per_frame: float
    root_cov: np.ndarray | None = None
    seen: np.ndarray | None = None
    speed: np.ndarray | None = None


def predict_sequence(
    model: GloPro,
    body: BodyModel,
    tracks: list[PersonTrack],
    obs: list[TrackObservations],
    crops: dict | None = None,
    ground: str = DEFAULT_GROUND,
    foot_lock: bool = True,
    smooth_orientation: bool = True,
) -> list[PersonPrediction]:
    """GloPro over one sequence with ground-truth association: the tracker of `glopro track`,
    fed each person's observations as detections that name their person (so association is
    given, every person is one track from its first observation), frame by frame.
    ``crops`` ((person, frame) -> RGB crop) feed the hmr image model; a frame without a crop
    counts as unobserved; ``ground``, ``foot_lock`` and ``smooth_orientation`` as `glopro
    track --ground`, ``--foot-lock`` and ``--smooth-orientation``. Returns one prediction per
    person, in the order of ``tracks``."""
    from ..body.footlock import FootLockConfig
    from ..body.smoothing import OrientationSmoothingConfig
    from ..options import parse_ground
    from ..tracking.tracker import Tracker, TrackerConfig, tracking_numerics

    N, P = tracks[0].n_frames, len(tracks)
    cfg = TrackerConfig(
        min_hits=1,
        min_det_score=0.0,
        association="given",
        ground=parse_ground(ground),
        foot_lock=FootLockConfig(enabled=foot_lock),
        orientation=OrientationSmoothingConfig(enabled=smooth_orientation),
    )
    tracker = Tracker(model, body, tracks[0].intrinsics, cfg)
    rows: list[dict[int, BodyGaussian]] = [{} for _ in range(P)]
    observed = np.zeros((P, N), bool)
    seen = np.zeros((P, N), np.int64)
    speed = np.zeros((P, N))
    T_WC = tracks[0].T_WC.numpy()
    t0 = time.perf_counter()
    covs: list[dict[int, np.ndarray]] = [{} for _ in range(P)]
    with tracking_numerics():  # the float results of `glopro track`
        _feed_tracker(tracker, tracks, obs, crops, T_WC, rows, observed, covs, seen, speed)
    dt = (time.perf_counter() - t0) / max(N * P, 1)
    nan = BodyGaussian.nan(1)
    out = []
    for p in range(P):
        root_cov = None
        if covs[p]:
            root_cov = np.full((N, 3, 3), np.nan)
            for k, c in covs[p].items():
                root_cov[k] = c
        out.append(
            PersonPrediction(
                BodyGaussian.cat([rows[p].get(k, nan) for k in range(N)]), observed[p], dt, root_cov, seen[p], speed[p]
            )
        )
    return out


def _feed_tracker(tracker, tracks, obs, crops, T_WC, rows, observed, covs, seen=None, speed=None) -> None:
    """Each frame's observations as detections naming their person, through ``tracker``;
    collects the posteriors into ``rows``, ``observed``, the full root covariances into
    ``covs`` and (where given) the rows' observed-frame counts into ``seen`` and root speeds
    into ``speed`` per person."""
    from ..detect.detection import Detection

    for k in range(tracks[0].n_frames):
        dets = []
        for p, (tr, o) in enumerate(zip(tracks, obs)):
            if not o.found[k] or (crops is not None and (tr.person, k) not in crops):
                continue
            kp = np.concatenate([o.kp[k], o.conf[k][:, None]], 1)  # the confidence as visibility, presence 1
            crop = crops[(tr.person, k)] if crops is not None else None
            world = None if o.world is None else o.world[k]  # a NaN row: none (the model's features flag it)
            dets.append(Detection(o.bbox[k], 1.0, kp, np.ones(33), o.kp_cov[k], person=p, crop=crop, world=world))
        for tid, r in tracker.step(k, dets, T_WC[k]):
            p = tracker.person_of[tid]
            rows[p][r.frame] = r.posterior
            observed[p, r.frame] = r.observed
            if seen is not None:
                seen[p, r.frame] = r.seen
            if speed is not None:
                speed[p, r.frame] = r.speed
            if r.root_cov is not None:
                covs[p][r.frame] = r.root_cov


def predict_baseline(track: PersonTrack, obs: TrackObservations, height: float = 1.7) -> PersonPrediction:
    """The mean body at the detected box: mean shape, rest posture, upright and facing the
    camera, the pelvis on the box centre's ray at the depth where a ``height`` m person fills
    the box height; held while unobserved for as long as the filter predicts a person
    (``FilterConfig.max_age``)."""
    N = track.n_frames
    K = track.K.float()
    life = FilterConfig()
    base = raw_to_state(mean_raw()[None], torch.zeros(1))  # in V: upright, facing the camera
    nan = BodyState.neutral(1).map(lambda a: torch.full_like(a, float("nan")))
    rows, last, misses = [], nan, 0
    for k in range(N):
        if obs.found[k]:
            b = torch.as_tensor(obs.bbox[k], dtype=torch.float32)
            h = float(b[3] - b[1])
            z = float(K[1, 1]) * height / max(h, 1.0)
            ray = pixel_rays(0.5 * (b[:2] + b[2:]), K)
            last, misses = BodyState(base.betas, base.theta, (ray / ray[2] * z)[None], base.q_CH), 0
        else:
            if life.loses(misses):
                last = nan
            misses += 1
        rows.append(last)
    return PersonPrediction(BodyGaussian(BodyState.cat(rows), torch.zeros(N, ERR_DIM)), obs.found.copy(), 0.0)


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
        "G-MPJPE": M.mpjpe(pj[:, :J24], gj[:, :J24]),
        "PA-MPJPE": M.pa_mpjpe(pj[:, :J24], gj[:, :J24]),
        "G-PVE": M.mpjpe(pv, gv),
        "G-Accel": M.accel_error(pj[:, :J24], gj[:, :J24]),
        "W-MPJPE100": M.chunked_world_mpjpe(pj[:, :J24], gj[:, :J24], 100, 2),
        "WA-MPJPE100": M.chunked_world_mpjpe(pj[:, :J24], gj[:, :J24], 100, None),
        "RTE%": M.rte(pj[:, 0], gj[:, 0]),
        "jitter": M.jitter(pj[:, :J24]),
        "foot_sliding_mm": M.foot_sliding(pj[:, list(FOOT_IDS)], gj[:, list(FOOT_IDS)]),
        "G-MPJPE_observed": M.mpjpe(pj[:, :J24], gj[:, :J24], pred.observed[idx]) if pred.observed[idx].any() else float("nan"),
        "G-MPJPE_unobserved": M.mpjpe(pj[:, :J24], gj[:, :J24], ~pred.observed[idx])
        if (~pred.observed[idx]).any()
        else float("nan"),
        "seconds_per_frame": pred.seconds_per_frame,
    }
    out.update(_world_error_columns(g.mean.r_CH, gt.r_CH, pj, gj, pred.observed[idx], idx))
    # for the trajectory plot: world roots and the root covariance rotated into the world
    Rw = T[:, :3, :3].double().numpy()
    var_r = g.var[:, ErrSlices.r_CH].double().numpy()
    out["_traj"] = (gj[:, 0], pj[:, 0], Rw @ (var_r[..., None] * Rw.transpose(0, 2, 1)))
    if calibrated:
        # joints and root, observed and unobserved frames, and the 4,096-sample reference
        from .calibration import calibration_columns

        root_cov = None if pred.root_cov is None else pred.root_cov[idx]
        out.update(calibration_columns(body, g, gt, pred.observed[idx], gt_body, root_cov=root_cov))
        e = gt.map(lambda a: a.double()).boxminus(g.mean.map(lambda a: a.double())).numpy()
        out["state_NLL"] = M.gaussian_nll(e, g.var.double().numpy())
    return out


def _world_error_columns(pred_r_C, gt_r_C, pj: np.ndarray, gj: np.ndarray, observed: np.ndarray, frames: np.ndarray) -> dict:
    """The depth report (observed frames), the feet against the true ground, and the unseen
    frames against the two reference predictors (``eval.world_errors``)."""
    out = W.depth_columns(pred_r_C.double().numpy(), gt_r_C.double().numpy(), observed)
    feet = list(FOOT_IDS)
    out["feet_height_mm"] = W.feet_height(pj[:, feet], gj[:, feet], W.up_axis(gj))
    out.update(W.gap_columns(pj[:, :J24], gj[:, :J24], observed, frames))
    return out


def evaluate_split(
    root: Path,
    split: str,
    body: BodyModel,
    variants: dict[str, Path | None],
    observations: str = "landmarks",
    progress: Callable[[str], None] | None = None,
    gt_bodies: dict[str, BodyModel] | None = None,
    ground: str = DEFAULT_GROUND,
    foot_lock: bool = True,
    smooth_orientation: bool = True,
) -> list[dict]:
    """One row per sequence × person × variant (``None`` weights = the box baseline);
    ``gt_bodies`` maps 3DPW genders ('m', 'f', 'n') to the body models of the GT; ``ground``,
    ``foot_lock`` and ``smooth_orientation`` as `glopro track --ground`, ``--foot-lock`` and
    ``--smooth-orientation``."""
    files = sequence_files(root, split)
    if not files:
        raise GloProError(f"no sequences under {root}/sequenceFiles/{split}")
    models = {}
    for name, w in variants.items():
        if w is not None:
            models[name] = load_checkpoint(w)[0].eval()
    from ..options import parse_ground

    # the --ground each variant's emitted variances' map was fitted with (the report says it)
    cal_ground = {name: m.calibration_ground(parse_ground(ground)) for name, m in models.items() if m.cfg.variant != "no-cov"}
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
        tracks = load_tracks(f, body, gt_bodies)
        obs = [load_observations(root, t, observations) for t in tracks]
        preds = {}
        for name, m in models.items():
            if progress:
                progress(f"{tracks[0].name} {name}")
            crops = crops_by_size[m.cfg.image.crop_size] if m.cfg.image.kind == "hmr" else None
            preds[name] = predict_sequence(m, body, tracks, obs, crops, ground, foot_lock, smooth_orientation)
        for i, track in enumerate(tracks):
            for name in variants:
                if name in models:
                    pred = preds[name][i]
                    calibrated = models[name].cfg.variant != "no-cov"
                else:
                    pred = predict_baseline(track, obs[i])
                    calibrated = False
                r = evaluate_person(body, track, pred, calibrated, (gt_bodies or {}).get(track.gender))
                if r:
                    if name in cal_ground:
                        r["calibration_ground"] = cal_ground[name]
                    rows.append({"sequence": track.name, "person": track.person, "variant": name, **r})
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for r in rows:
        r["peak_rss_MB"] = peak  # of the whole evaluation process
    return rows


def predictions_from_tracks(data: dict, tracks: list[PersonTrack]) -> dict[int, PersonPrediction]:
    """Match the tracks of a tracks file to the GT persons (greedy on the mean image distance of
    the root over shared frames) and turn each matched track into a PersonPrediction."""
    from ..geometry.camera import project
    from ..io.tracks_codec import decode_file

    N = tracks[0].n_frames
    decoded = decode_file(data)
    cand = []
    for tid, tr in decoded.items():
        ok = tr.frame_index < N
        if not ok.any():
            continue
        for p, t in enumerate(tracks):
            uv_p = project(tr.state.r_CH[torch.as_tensor(ok)].double(), t.K)
            uv_g = project(t.gt_C.r_CH[tr.frame_index[ok]], t.K)
            cand.append((float((uv_p - uv_g).norm(dim=-1).mean()), tid, p))
    out: dict[int, PersonPrediction] = {}
    used = set()
    for d, tid, p in sorted(cand):
        if p in out or tid in used or d > 100:
            continue
        used.add(tid)
        tr = decoded[tid].select(decoded[tid].frame_index < N)
        g = BodyGaussian.nan(N, dtype=torch.float64)
        fi = torch.as_tensor(tr.frame_index)
        for a, b in zip(
            (g.mean.betas, g.mean.theta, g.mean.r_CH, g.mean.q_CH), (tr.state.betas, tr.state.theta, tr.state.r_CH, tr.state.q_CH)
        ):
            a[fi] = b.double()
        g.logvar[fi] = torch.log(tr.var.double().clamp_min(1e-12))
        observed = np.zeros(N, bool)
        observed[tr.frame_index] = tr.observed
        out[p] = PersonPrediction(g, observed, 0.0)
    return out


# a GT person is a tracking target at a frame where at least this many of its 18 keypoints are
# visible (a third of the body); in the view with fewer, it is ignored (neither hit nor miss)
TARGET_MIN_VISIBLE = 6


def gt_tracking_boxes(body: BodyModel, tracks: list[PersonTrack]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The GT persons for the tracking metrics: boxes (P,N,4) px around the 45 GT joints (the
    counterparts of BlazePose's 33 landmarks, whose box a detection carries) in front of the
    camera, hidden ones too; targets (P,N) (visible) and ignored (P,N) (in the image, hidden),
    visibility from the sequence's 18 GT keypoints."""
    from ..body.lbs import joints45, pose_chain
    from ..geometry.camera import project

    boxes, target, ignored = [], [], []
    for t in tracks:
        with torch.inference_mode():
            j = joints45(body, pose_chain(body, t.gt_C.map(lambda a: a.float()))).double()
        front = j[..., 2] > 0.1
        uv = project(torch.where(front[..., None], j, torch.ones_like(j)), t.K.double()).numpy()
        big = np.where(front.numpy()[..., None], uv, np.nan)
        has = front.numpy().sum(1) >= 3
        lo = np.nanmin(np.where(has[:, None, None], big, 0.0), 1)  # rows with a box have >= 3 points
        hi = np.nanmax(np.where(has[:, None, None], big, 0.0), 1)
        box = np.concatenate([lo, hi], 1)
        W, H = t.intrinsics.width, t.intrinsics.height
        in_image = has & (box[:, 2] > 0) & (box[:, 3] > 0) & (box[:, 0] < W) & (box[:, 1] < H)
        visible = (np.asarray(t.poses2d)[:, 2] > 0.5).sum(1)
        boxes.append(box)
        target.append(in_image & (visible >= TARGET_MIN_VISIBLE))
        ignored.append(in_image & (visible < TARGET_MIN_VISIBLE))
    return np.stack(boxes), np.stack(target), np.stack(ignored)


def tracking_boxes(body: BodyModel, data: dict, tracks: list[PersonTrack]):
    """A tracks file's boxes (observed and predicted rows) against the GT persons of its
    sequence, ready for ``tracking_metrics.tracking_metrics``."""
    from .tracking_metrics import sequence_boxes

    gt_box, target, ignored = gt_tracking_boxes(body, tracks)
    boxes = {tid: (tr["frame_index"], tr["bbox"]) for tid, tr in data["tracks"].items()}
    K = tracks[0].intrinsics
    return sequence_boxes(gt_box, target, ignored, boxes, (K.width, K.height))


def _tracking_rows(rows: list[dict], per_sequence: dict[str, object], variant: str) -> list[dict]:
    """Each row gets its sequence's tracking metrics as columns, and ``_tracking``: the metrics
    over all the variant's sequences (the libraries' combination, for summary.md)."""
    from .tracking_metrics import tracking_metrics

    if not per_sequence:
        return rows
    m = tracking_metrics(per_sequence)
    for r in rows:
        if r["variant"] == variant:
            r.update(m[r["sequence"]])
            r["_tracking"] = m["OVERALL"]
    return rows


def _evaluate_tracks(body: BodyModel, tracks_path: Path, gt_path: Path, variant: str) -> tuple[list[dict], str, object]:
    """The pose rows of a tracks file's matched persons, the sequence's name and its boxes for
    the tracking metrics."""
    from ..io.hdf5_tracks import read_tracks

    data = read_tracks(tracks_path)
    tracks = load_tracks(gt_path, body)
    preds = predictions_from_tracks(data, tracks)
    rows = []
    for p, pred in preds.items():
        r = evaluate_person(body, tracks[p], pred, calibrated=True)
        if r:
            rows.append({"sequence": tracks[p].name, "person": p, "variant": variant, **r})
    return rows, tracks[0].name, tracking_boxes(body, data, tracks)


def evaluate_tracks_file(body: BodyModel, tracks_path: Path, gt_path: Path, variant: str = "tracks") -> list[dict]:
    """Evaluate an existing tracks file against a 3DPW(-format) sequence: pose metrics per
    matched person, tracking metrics (MOTA, IDF1, HOTA, ID switches, GT coverage) per sequence."""
    rows, name, boxes = _evaluate_tracks(body, tracks_path, gt_path, variant)
    return _tracking_rows(rows, {name: boxes}, variant)


def evaluate_with_tracker(
    root: Path, split: str, body: BodyModel, variants: dict[str, Path | None], work: Path, progress=None
) -> list[dict]:
    """``--boxes detector``: the full pipeline (detector + tracker) on each sequence's video, its
    tracks matched to the GT people. Needs video.mp4, traj.txt and intrinsics.json beside the
    sequence (the synthetic layout)."""
    from ..io.threedpw import read_3dpw
    from ..tracking.run import TrackOptions, run_track

    rows: list[dict] = []
    boxes: dict[str, dict[str, object]] = {name: {} for name, w in variants.items() if w is not None}
    for f in sequence_files(root, split):
        seq = read_3dpw(f)
        video = seq.video_path()
        if video is None:
            raise GloProError("--boxes detector needs the sequence's video.mp4 (real 3DPW: use --boxes gt)", f)
        side = video.parent
        for name in boxes:
            if progress:
                progress(f"{seq.name} {name} (tracking)")
            out = work / f"{seq.name}_{name}.h5"
            run_track(video, out, side / "intrinsics.json", side / "traj.txt", TrackOptions(weights=str(variants[name])))
            r, seq_name, boxes[name][seq_name] = _evaluate_tracks(body, out, f, name)
            rows += r
    for name, per_sequence in boxes.items():
        _tracking_rows(rows, per_sequence, name)
    return rows


def variant_weights(image_model: str, variant: str, folder: Path | None = None) -> dict[str, Path | None]:
    """The checkpoints ``--variant`` asks for (``all``: the three variants and the box baseline,
    whose weights are None; the hmr model is shipped for the full variant only)."""
    from ..paths import weights_file

    names = ["full", "no-world", "no-cov"] if variant == "all" else [variant]
    if image_model == "hmr" and variant == "all":
        names = ["full"]
    out: dict[str, Path | None] = {}
    for v in names:
        p = weights_file(image_model, v, folder)
        if not p.is_file():
            raise GloProError(f"no weights for variant {v}", p)
        out[v] = p
    if variant == "all":
        out["box-baseline"] = None
    return out


def run_evaluation(
    out: Path,
    root: Path | None = None,
    split: str = "test",
    boxes: str = "gt",
    image_model: str = "lift",
    variant: str = "all",
    weights_dir: Path | None = None,
    smpl_dir: Path | None = None,
    tracks: Path | None = None,
    gt: Path | None = None,
    step: Callable[[str], None] | None = None,
    cache_progress=None,
    ground: str = DEFAULT_GROUND,
    foot_lock: bool = True,
    smooth_orientation: bool = True,
) -> list[dict]:
    """`glopro eval`: a tracks file against its GT sequence (``tracks`` and ``gt``), or the
    split of a 3DPW-layout dataset with GT boxes (the tracker with given association) or with
    the detector (the whole `glopro track` pipeline). Returns the metric rows."""
    from ..body.model import load_body_model, load_gendered_models

    body = load_body_model()  # predictions: the body model the networks were trained with
    if tracks is not None:
        if gt is None:
            raise GloProError("--tracks needs --gt sequence.pkl")
        return evaluate_tracks_file(body, tracks, gt)
    if root is None:
        raise GloProError("--root is required (or --tracks with --gt)")
    gt_bodies = load_gendered_models(smpl_dir) if smpl_dir else None
    variants = variant_weights(image_model, variant, weights_dir)
    if boxes == "detector":
        out.mkdir(parents=True, exist_ok=True)
        return evaluate_with_tracker(root, split, body, variants, out, progress=step)
    from ..data.caches import ensure_observations

    ensure_observations(root, [split], "landmarks", progress=cache_progress)
    return evaluate_split(
        root,
        split,
        body,
        variants,
        "landmarks",
        progress=step,
        gt_bodies=gt_bodies,
        ground=ground,
        foot_lock=foot_lock,
        smooth_orientation=smooth_orientation,
    )
