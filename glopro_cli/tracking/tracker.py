"""The causal tracker: frame k sees frames ≤ k only.

Per frame: every live track's motion prior ξ_M (from its last M posteriors and the camera
poses), the image prior ξ_I of every detection, an assignment minimising a cost of box overlap,
keypoint similarity (OKS) and the Mahalanobis distance between the priors' roots, then the
fusion for matched tracks, the motion prior alone for unmatched ones (their variance grows),
and a new tentative track for each unmatched detection. A track is confirmed after ``min_hits``
observed frames (its earlier frames are then emitted too: they were computed causally) and
ends after ``max_age`` frames without a detection.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..body.lbs import joints45, pose_chain
from ..body.model import BodyModel
from ..body.state import ErrSlices
from ..detect.nms import iou as box_iou
from ..geometry.camera import Intrinsics, project
from ..keypoints import JOINT_IDS, LANDMARK_IDS
from ..models.filter import FilterConfig, FilterState, motion_prior
from ..models.filter import step as filter_step
from ..models.gaussian import BodyGaussian
from ..models.glopro import GloPro
from ..models.inputs import lift_input

# torch intra-op threads while tracking: the per-frame ops are small and a second thread mostly
# waits (measured: 28 vs 4 frames/s on 2 busy cores); the other core decodes and detects. The
# thread count also fixes the order of float reductions, so the GT-box evaluation, which runs
# this tracker too, uses the same count and gets the same numbers as `glopro track`.
TRACK_THREADS = 1


@contextlib.contextmanager
def tracking_numerics():
    """The float settings of `glopro track` for code that runs the tracker in-process (the
    evaluation): TRACK_THREADS threads and denormals flushed to zero (every glopro command
    flushes them: they slow CPU kernels by an order of magnitude); restored afterwards."""
    threads = torch.get_num_threads()
    flushing = float((torch.tensor([1e-39]) * 1.0).item()) == 0.0  # a denormal survives unless flushed
    torch.set_num_threads(TRACK_THREADS)
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(flushing)


# OKS falloff per landmark (COCO-like, as a fraction of the box scale)
OKS_KAPPA = 0.08
INFEASIBLE = 1e6


@dataclass
class TrackerConfig:
    min_hits: int = 3
    filter: FilterConfig = field(default_factory=FilterConfig)  # max_age, re-acquisition, prediction growth
    w_iou: float = 1.0
    w_oks: float = 1.0
    w_maha: float = 0.5
    max_cost: float = 2.45  # a lost track (no box overlap, no keypoint match) can still match on its root alone
    gate_chi2: float = 30.0  # root Mahalanobis² gate (3 dof)
    min_det_score: float = 0.5
    # "cost": associate by the cost above (glopro track); "given": detections carry their person
    # (``Detection.person``, the GT-box evaluation), each person is one track
    association: str = "cost"


@dataclass
class FrameResult:
    """One track at one frame (batch-1 Gaussians in the camera frame of that frame)."""

    frame: int
    observed: bool
    bbox: np.ndarray  # (4,)
    keypoints2d: np.ndarray  # (33,3)
    posterior: BodyGaussian
    T_WC: np.ndarray  # (4,4), NaN when the frame has no pose


@dataclass
class Track:
    key: int  # internal, also for tentative tracks
    filt: FilterState  # the person's filter memory (batch 1)
    id: int = -1  # public id, given at confirmation: confirmed tracks are numbered 0, 1, 2, ...
    hits: int = 0
    confirmed: bool = False
    pending: list[FrameResult] = field(default_factory=list)  # frames before confirmation
    person: int | None = None  # with the "given" association: the person it follows


class Tracker:
    def __init__(
        self, model: GloPro, body: BodyModel, K: Intrinsics, cfg: TrackerConfig | None = None, origin: np.ndarray | None = None
    ):
        """``origin`` (3,): a world point near the camera path (default: the first camera
        position seen). The networks run in float32 on camera poses relative to it, so a
        UTM-like or 1e9 m trajectory keeps millimetre precision; results carry the true poses."""
        self.model = model.eval()
        self.body = body
        self.K = K
        self.K_t = torch.as_tensor(K.K, dtype=torch.float32)
        self.cfg = cfg or TrackerConfig()
        self.tracks: list[Track] = []
        self.next_key = 0
        self.next_id = 0
        self.dropped_nonfinite = 0
        self.last_T = torch.eye(4)  # the last known camera pose T_WC, relative to the origin
        self.origin = None if origin is None else np.asarray(origin, np.float64).copy()
        self.person_of: dict[int, int | None] = {}  # track id -> person (the "given" association)

    # -- helpers ---------------------------------------------------------------------------------
    def _predicted_2d(self, g: BodyGaussian) -> tuple[np.ndarray, np.ndarray]:
        """Projected joints (B,27,2) at the landmarks' counterparts and boxes (B,4)."""
        j = joints45(self.body, pose_chain(self.body, g.mean))
        z = j[..., 2:3].clamp_min(0.05)
        uv = project(torch.cat([j[..., :2], z], -1), self.K_t).numpy()
        sel = uv[:, list(JOINT_IDS)]
        box = np.concatenate([uv.min(1), uv.max(1)], 1)
        h = box[:, 3] - box[:, 1]
        box += np.stack([-0.05 * h, -0.12 * h, 0.05 * h, 0.03 * h], 1)  # joints -> silhouette
        return sel, box

    def _cost(self, tracks, xi_M: BodyGaussian, dets, xi_I: BodyGaussian) -> np.ndarray:
        T, D = len(tracks), len(dets)
        C = np.full((T, D), INFEASIBLE)
        if T == 0 or D == 0:
            return C
        pred_uv, pred_box = self._predicted_2d(xi_M)
        det_box = np.stack([d.bbox for d in dets])
        iou = box_iou(pred_box, det_box)
        det_kp = np.stack([d.keypoints[list(LANDMARK_IDS)] for d in dets])  # (D,27,3)
        scale = np.maximum(det_box[:, 3] - det_box[:, 1], 1.0)
        d2 = ((pred_uv[:, None] - det_kp[None, :, :, :2]) ** 2).sum(-1)  # (T,D,27)
        vis = det_kp[None, :, :, 2]
        oks = (np.exp(-d2 / (2 * (OKS_KAPPA * scale[None, :, None]) ** 2)) * vis).sum(-1) / np.maximum(vis.sum(-1), 1e-6)
        S = ErrSlices.r_CH
        rM, vM = xi_M.mean.r_CH.numpy(), xi_M.var[:, S].numpy()
        rI, vI = xi_I.mean.r_CH.numpy(), xi_I.var[:, S].numpy()
        maha = ((rM[:, None] - rI[None]) ** 2 / (vM[:, None] + vI[None])).sum(-1)
        c = self.cfg
        C = c.w_iou * (1 - iou) + c.w_oks * (1 - oks) + c.w_maha * np.minimum(maha / c.gate_chi2, 1.0)
        feasible = (iou > 0.05) | (oks > 0.2) | (maha < c.gate_chi2)
        return np.where(feasible & (C < c.max_cost), C, INFEASIBLE)

    def _image_priors(self, dets, image: np.ndarray | None) -> tuple[BodyGaussian | None, np.ndarray]:
        if not dets:
            return None, np.zeros(0, bool)
        kp = np.stack([d.keypoints[:, :2] for d in dets])
        cov = np.stack([d.kp_cov for d in dets]) + 1e-3 * np.eye(2)
        conf = np.stack([d.keypoints[:, 2] * d.presence for d in dets])
        box = np.stack([d.bbox for d in dets])
        obs = lift_input(kp, cov, conf, box, self.K)
        if self.model.cfg.image.kind == "hmr":  # the RGB crops in each person's virtual camera
            from ..detect.crops import make_crop

            size = self.model.cfg.image.crop_size
            if image is None and any(d.crop is None for d in dets):
                raise ValueError("the hmr image model needs the frame (or crops with the detections)")
            crops = [d.crop if d.crop is not None else make_crop(image, self.K, d, size).image for d in dets]
            obs.image = torch.as_tensor(np.stack(crops)).permute(0, 3, 1, 2).float() / 255.0
        xi_I = self.model.image_model(obs)
        ok = torch.isfinite(xi_I.logvar).all(-1) & torch.isfinite(xi_I.mean.pack()).all(-1)
        return xi_I, ok.numpy()

    # -- the step ------------------------------------------------------------------------------
    @torch.inference_mode()
    def step(
        self, frame: int, detections: list, T_WC: np.ndarray | None, image: np.ndarray | None = None
    ) -> list[tuple[int, FrameResult]]:
        """Advance to ``frame`` (``image``: the RGB frame, needed by the hmr image model);
        returns the (track id, result) rows that became final."""
        dets = [d for d in detections if d.score >= self.cfg.min_det_score]
        pose_ok = T_WC is not None and np.isfinite(T_WC).all()
        if pose_ok:
            if self.origin is None:
                self.origin = np.array(T_WC[:3, 3], np.float64)
            T_rel = np.array(T_WC, np.float64)
            T_rel[:3, 3] -= self.origin  # float64 before the cast: see __init__
            self.last_T = torch.as_tensor(T_rel, dtype=torch.float32)
        # without a camera pose the person is tracked in the camera frame, as if the camera had
        # not moved since the last pose
        T_k = self.last_T
        T_np = np.array(T_WC, np.float64) if pose_ok else np.full((4, 4), np.nan)
        live = self.tracks
        L = len(live)
        state = FilterState.cat([t.filt for t in live]) if live else None
        xi_M = motion_prior(self.model, state, T_k.expand(L, 4, 4)) if live else None
        xi_I, finite = self._image_priors(dets, image)
        self.dropped_nonfinite += int((~finite).sum())
        usable = [i for i in range(len(dets)) if finite[i]]
        sub_I = xi_I.map(lambda a: a[usable]) if usable else None
        if self.cfg.association == "given":
            track_of = {t.person: r for r, t in enumerate(live)}
            det_of = {track_of[dets[i].person]: i for i in usable if dets[i].person in track_of}
        else:
            C = self._cost(live, xi_M, [dets[i] for i in usable], sub_I) if (live and usable) else np.zeros((L, 0))
            rows, cols = linear_sum_assignment(np.minimum(C, INFEASIBLE)) if C.size else (np.zeros(0, int), np.zeros(0, int))
            det_of = {int(r): usable[c] for r, c in zip(rows, cols) if C[r, c] < INFEASIBLE}

        out: list[tuple[int, FrameResult]] = []
        survivors: list[Track] = []
        if live:
            observed = torch.tensor([r in det_of for r in range(L)])
            rows_I = [det_of.get(r, usable[0] if usable else 0) for r in range(L)]  # unobserved rows: ignored
            g_I = xi_I.map(lambda a: a[rows_I]) if det_of else None
            post, valid, new = filter_step(self.model, state, g_I, observed, T_k.expand(L, 4, 4), self.cfg.filter, xi_M=xi_M)
            pred_rows = [r for r in range(L) if bool(valid[r]) and r not in det_of]
            boxes = dict(zip(pred_rows, self._predicted_2d(post.map(lambda a: a[pred_rows]))[1])) if pred_rows else {}
            for r, t in enumerate(live):
                if not bool(valid[r]) or (not t.confirmed and r not in det_of):
                    continue  # lost after max_age unseen frames; a tentative track dies at its first miss
                t.filt = new.rows([r])
                g = post.map(lambda a, r=r: a[r : r + 1])
                if r in det_of:
                    d = dets[det_of[r]]
                    out += self._record(t, FrameResult(frame, True, d.bbox, d.keypoints, g, T_np), hit=True)
                else:
                    out += self._record(t, FrameResult(frame, False, boxes[r], np.zeros((33, 3)), g, T_np), hit=False)
                survivors.append(t)
        born = [i for i in usable if i not in set(det_of.values())]
        if born:
            B = len(born)
            empty = FilterState.empty(B, self.model.cfg.motion.history)
            g_I = xi_I.map(lambda a: a[born])
            post, _, new = filter_step(
                self.model, empty, g_I, torch.ones(B, dtype=torch.bool), T_k.expand(B, 4, 4), self.cfg.filter
            )
            for j, di in enumerate(born):
                t = Track(self.next_key, filt=new.rows([j]), person=dets[di].person)
                self.next_key += 1
                d = dets[di]
                g = post.map(lambda a, j=j: a[j : j + 1])
                out += self._record(t, FrameResult(frame, True, d.bbox, d.keypoints, g, T_np), hit=True)
                survivors.append(t)
        self.tracks = survivors
        return out

    def _record(self, t: Track, res: FrameResult, hit: bool) -> list[tuple[int, FrameResult]]:
        if hit:
            t.hits += 1
        if not t.confirmed:
            t.pending.append(res)
            if t.hits >= self.cfg.min_hits:
                t.confirmed = True
                t.id = self.next_id
                self.person_of[t.id] = t.person
                self.next_id += 1
                rows, t.pending = t.pending, []
                return [(t.id, r) for r in rows]
            return []
        return [(t.id, res)]

    # -- resume ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything the next frames depend on, as tensors and plain types (for
        ``torch.load(weights_only=True)``)."""
        from ..models.filter import _gaussian_dict

        def row(r: FrameResult) -> dict:
            return {
                "frame": r.frame,
                "observed": r.observed,
                "bbox": torch.as_tensor(r.bbox),
                "keypoints2d": torch.as_tensor(r.keypoints2d),
                "posterior": _gaussian_dict(r.posterior),
                "T_WC": torch.as_tensor(r.T_WC),
            }

        return {
            "next_key": self.next_key,
            "next_id": self.next_id,
            "dropped_nonfinite": self.dropped_nonfinite,
            "last_T": self.last_T,
            "origin": None if self.origin is None else torch.as_tensor(self.origin),
            "tracks": [
                {
                    "key": t.key,
                    "id": t.id,
                    "hits": t.hits,
                    "confirmed": t.confirmed,
                    "person": t.person,
                    "filter": t.filt.state_dict(),
                    "pending": [row(r) for r in t.pending],
                }
                for t in self.tracks
            ],
        }

    def load_state_dict(self, sd: dict) -> None:
        from ..models.filter import _gaussian_from

        def row(d: dict) -> FrameResult:
            return FrameResult(
                d["frame"],
                d["observed"],
                d["bbox"].numpy(),
                d["keypoints2d"].numpy(),
                _gaussian_from(d["posterior"]),
                d["T_WC"].numpy(),
            )

        self.next_key, self.next_id = sd["next_key"], sd["next_id"]
        self.dropped_nonfinite = sd["dropped_nonfinite"]
        self.last_T = sd["last_T"]
        self.origin = None if sd.get("origin") is None else sd["origin"].numpy().copy()
        self.tracks = [
            Track(
                key=t["key"],
                filt=FilterState.from_state_dict(t["filter"]),
                id=t["id"],
                hits=t["hits"],
                confirmed=t["confirmed"],
                pending=[row(r) for r in t["pending"]],
                person=t.get("person"),
            )
            for t in sd["tracks"]
        ]

    def flush_pending(self) -> None:
        """Drop rows of tracks that never got confirmed (end of video)."""
        for t in self.tracks:
            t.pending = []
