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

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..body.lbs import joints45, pose_chain
from ..body.model import BodyModel
from ..body.state import ErrSlices
from ..geometry.camera import Intrinsics, project
from ..models.gaussian import BodyGaussian
from ..models.glopro import REACQUIRE_GAP, GloPro, motion_only, push_history
from ..models.inputs import lift_input
from ..data.keypoints import JOINT_IDS, LANDMARK_IDS

# OKS falloff per landmark (COCO-like, as a fraction of the box scale)
OKS_KAPPA = 0.08
INFEASIBLE = 1e6


@dataclass
class TrackerConfig:
    min_hits: int = 3
    max_age: int = 45  # frames without a detection before a track ends
    w_iou: float = 1.0
    w_oks: float = 1.0
    w_maha: float = 0.5
    max_cost: float = 2.45  # a lost track (no box overlap, no keypoint match) can still match on its root alone
    gate_chi2: float = 30.0  # root Mahalanobis² gate (3 dof)
    min_det_score: float = 0.5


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
    id: int = -1  # public id, given at confirmation: confirmed tracks are numbered 0, 1, 2, ...
    history: list[BodyGaussian] = field(default_factory=list)
    T_hist: list[torch.Tensor] = field(default_factory=list)
    hits: int = 0
    misses: int = 0
    confirmed: bool = False
    pending: list[FrameResult] = field(default_factory=list)  # frames before confirmation


def box_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (A,B) of boxes (A,4), (B,4)."""
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)


class Tracker:
    def __init__(self, model: GloPro, body: BodyModel, K: Intrinsics, cfg: TrackerConfig | None = None):
        self.model = model.eval()
        self.body = body
        self.K = K
        self.K_t = torch.as_tensor(K.K, dtype=torch.float32)
        self.cfg = cfg or TrackerConfig()
        self.tracks: list[Track] = []
        self.next_key = 0
        self.next_id = 0
        self.dropped_nonfinite = 0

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
        iou = box_iou_matrix(pred_box, det_box)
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

    def _motion_priors(self, live: list[Track], T_k: torch.Tensor) -> BodyGaussian:
        """ξ_M of every live track, batched over tracks with equally long histories."""
        groups: dict[int, list[int]] = {}
        for i, t in enumerate(live):
            groups.setdefault(len(t.history), []).append(i)
        parts: dict[int, BodyGaussian] = {}
        for n, idx in groups.items():
            hist = [BodyGaussian.cat([live[i].history[j] for i in idx]) for j in range(n)]
            T_hist = torch.stack([torch.stack(live[i].T_hist, 0) for i in idx])
            g = self.model.motion_model(hist, T_hist, T_k[None].expand(len(idx), 4, 4))
            for row, i in enumerate(idx):
                parts[i] = g.map(lambda a, r=row: a[r : r + 1])
        return BodyGaussian.cat([parts[i] for i in range(len(live))])

    def _image_priors(self, dets, image: np.ndarray | None) -> tuple[BodyGaussian | None, np.ndarray]:
        if not dets:
            return None, np.zeros(0, bool)
        kp = np.stack([d.keypoints[:, :2] for d in dets])
        cov = np.stack([d.kp_cov for d in dets]) + 1e-3 * np.eye(2)
        conf = np.stack([d.keypoints[:, 2] * d.presence for d in dets])
        box = np.stack([d.bbox for d in dets])
        obs = lift_input(kp, cov, conf, box, self.K)
        if self.model.cfg.image.kind == "hmr":  # the RGB crops in each person's virtual camera
            if image is None:
                raise ValueError("the hmr image model needs the frame")
            from ..detect.crops import make_crop

            size = self.model.cfg.image.crop_size
            crops = [make_crop(image, self.K, d, size).image for d in dets]
            obs.image = torch.as_tensor(np.stack(crops)).permute(0, 3, 1, 2).float() / 255.0
        xi_I = self.model.image_model(obs)
        ok = torch.isfinite(xi_I.logvar).all(-1) & torch.isfinite(xi_I.mean.pack()).all(-1)
        return xi_I, ok.numpy()

    # -- the step ------------------------------------------------------------------------------
    @torch.inference_mode()
    def step(self, frame: int, detections: list, T_WC: np.ndarray | None, image: np.ndarray | None = None) -> list[tuple[int, FrameResult]]:
        """Advance to ``frame`` (``image``: the RGB frame, needed by the hmr image model);
        returns the (track id, result) rows that became final."""
        dets = [d for d in detections if d.score >= self.cfg.min_det_score]
        pose_ok = T_WC is not None and np.isfinite(T_WC).all()
        if pose_ok:
            T_k = torch.as_tensor(T_WC, dtype=torch.float32)
        else:  # no camera pose: track in the camera frame, as if the camera had not moved
            T_k = self.tracks[0].T_hist[-1] if self.tracks and self.tracks[0].T_hist else torch.eye(4)
        live = [t for t in self.tracks if t.history]
        xi_M = None
        if live:
            xi_M = self._motion_priors(live, T_k)
        xi_I, finite = self._image_priors(dets, image)
        self.dropped_nonfinite += int((~finite).sum())
        usable = [i for i in range(len(dets)) if finite[i]]
        sub_I = xi_I.map(lambda a: a[usable]) if usable else None
        C = self._cost(live, xi_M, [dets[i] for i in usable], sub_I) if (live and usable) else np.zeros((len(live), 0))
        rows, cols = linear_sum_assignment(np.minimum(C, INFEASIBLE)) if C.size else (np.zeros(0, int), np.zeros(0, int))
        matches = [(r, c) for r, c in zip(rows, cols) if C[r, c] < INFEASIBLE]
        matched_t = {r for r, _ in matches}
        matched_d = {c for _, c in matches}

        out: list[tuple[int, FrameResult]] = []
        T_np = T_WC if pose_ok else np.full((4, 4), np.nan)
        for r, c in matches:
            t = live[r]
            di = usable[c]
            g_I = xi_I.map(lambda a: a[di : di + 1])
            g_M = xi_M.map(lambda a: a[r : r + 1])
            post = self.model.fusion(g_I, g_M)
            d = dets[di]
            out += self._record(t, FrameResult(frame, True, d.bbox, d.keypoints, post, T_np), T_k, hit=True)
        for r, t in enumerate(live):
            if r in matched_t:
                continue
            post = motion_only(xi_M.map(lambda a: a[r : r + 1]), t.history[-1], t.T_hist[-1][None], T_k[None])
            _, box = self._predicted_2d(post)
            out += self._record(t, FrameResult(frame, False, box[0], np.zeros((33, 3)), post, T_np), T_k, hit=False)
        for c in range(len(usable)):
            if c in matched_d:
                continue
            di = usable[c]
            t = Track(self.next_key)
            self.next_key += 1
            self.tracks.append(t)
            d = dets[di]
            post = xi_I.map(lambda a: a[di : di + 1])
            out += self._record(t, FrameResult(frame, True, d.bbox, d.keypoints, post, T_np), T_k, hit=True)
        self.tracks = [t for t in self.tracks if self._alive(t)]
        return out

    def _record(self, t: Track, res: FrameResult, T_k: torch.Tensor, hit: bool) -> list[tuple[int, FrameResult]]:
        M = self.model.cfg.motion.history
        t.history, t.T_hist = push_history(t.history, t.T_hist, res.posterior, T_k, M, reacquired=hit and t.misses >= REACQUIRE_GAP)
        if hit:
            t.hits += 1
            t.misses = 0
        else:
            t.misses += 1
        if not t.confirmed:
            t.pending.append(res)
            if t.hits >= self.cfg.min_hits:
                t.confirmed = True
                t.id = self.next_id
                self.next_id += 1
                rows, t.pending = t.pending, []
                return [(t.id, r) for r in rows]
            return []
        return [(t.id, res)]

    def _alive(self, t: Track) -> bool:
        if not t.confirmed:
            return t.misses == 0  # a tentative track dies at its first miss
        return t.misses <= self.cfg.max_age

    # -- resume ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything the next frames depend on, as tensors and plain types (for
        ``torch.load(weights_only=True)``)."""

        def g(x: BodyGaussian) -> dict:
            m = x.mean
            return {"betas": m.betas, "theta": m.theta, "r_CH": m.r_CH, "q_CH": m.q_CH, "logvar": x.logvar}

        def row(r: FrameResult) -> dict:
            return {"frame": r.frame, "observed": r.observed, "bbox": torch.as_tensor(r.bbox),
                    "keypoints2d": torch.as_tensor(r.keypoints2d), "posterior": g(r.posterior),
                    "T_WC": torch.as_tensor(r.T_WC)}  # fmt: skip

        return {
            "next_key": self.next_key, "next_id": self.next_id, "dropped_nonfinite": self.dropped_nonfinite,
            "tracks": [{"key": t.key, "id": t.id, "hits": t.hits, "misses": t.misses, "confirmed": t.confirmed,
                        "history": [g(h) for h in t.history], "T_hist": list(t.T_hist),
                        "pending": [row(r) for r in t.pending]} for t in self.tracks],
        }  # fmt: skip

    def load_state_dict(self, sd: dict) -> None:
        from ..body.state import BodyState

        def g(d: dict) -> BodyGaussian:
            return BodyGaussian(BodyState(d["betas"], d["theta"], d["r_CH"], d["q_CH"]), d["logvar"])

        def row(d: dict) -> FrameResult:
            return FrameResult(d["frame"], d["observed"], d["bbox"].numpy(), d["keypoints2d"].numpy(),
                               g(d["posterior"]), d["T_WC"].numpy())  # fmt: skip

        self.next_key, self.next_id = sd["next_key"], sd["next_id"]
        self.dropped_nonfinite = sd["dropped_nonfinite"]
        self.tracks = [
            Track(key=t["key"], id=t["id"], history=[g(h) for h in t["history"]], T_hist=list(t["T_hist"]),
                  hits=t["hits"], misses=t["misses"], confirmed=t["confirmed"],
                  pending=[row(r) for r in t["pending"]])
            for t in sd["tracks"]
        ]  # fmt: skip

    def flush_pending(self) -> None:
        """Drop rows of tracks that never got confirmed (end of video)."""
        for t in self.tracks:
            t.pending = []
