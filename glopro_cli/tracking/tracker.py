"""The causal tracker: frame k sees frames ≤ k only.

Per frame: every live track's motion prior ξ_M (from its last M posteriors and the camera
poses), the image prior ξ_I of every detection, an assignment minimising a cost of box overlap,
keypoint similarity (OKS) and the Mahalanobis distance between the priors' roots, then the
fusion for matched tracks, the motion prior alone for unmatched ones (their variance grows),
and a new tentative track for each unmatched detection. Confirmed tracks are assigned first,
tentative ones get the detections left. A track is confirmed after ``min_hits`` observed frames
with person-like landmark support (its earlier frames are then emitted too: they were computed
causally). Track life, the rule against ghosts: an unobserved track whose predicted box lies in
the image with no detected person over it should have been seen, so after ``max_vanished`` such
frames it ends; while its box is covered by another person's (occluded) or out of the image, it
is predicted for up to the filter's ``max_age`` frames. A confirmed track that ends is
remembered (``tracking.reid``) and a new track of the same person, confirmed within the
memory, gets its id back.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..body.footlock import FootLock, FootLockConfig
from ..body.joints import FOOT_IDS
from ..body.lbs import joints45, pose_chain
from ..body.model import BodyModel
from ..body.smoothing import OrientationSmoother, OrientationSmoothingConfig
from ..body.state import ErrSlices
from ..detect.crops import undistort_pixels
from ..detect.nms import iou as box_iou
from ..geometry.camera import Intrinsics, project
from ..keypoints import JOINT_IDS, LANDMARK_IDS
from ..models import root_filter as RF
from ..models.calibration import MOTION_WINDOW, root_speed
from ..models.filter import FilterConfig, FilterState, WorldContext, motion_prior
from ..models.filter import step as filter_step
from ..models.gaussian import BodyGaussian
from ..models.glopro import GloPro
from ..models.ground import GroundConfig, GroundEstimator, KnownUp, Plane
from ..models.inputs import lift_input
from ..models.stance import BODY_POINTS, FootTriangulator, StanceConfig
from ..options import DEFAULT_GROUND
from .reid import LostTrack, Profile, ReidConfig, appearance, bhattacharyya, blend
from .reid import assign as reid_assign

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
    max_jump: float = 1.0  # box heights between a track's predicted box centre and a detection's, a frame after it was seen
    jump_growth: float = 0.2  # ... growing by this share per unseen frame
    min_det_score: float = 0.5
    # "cost": associate by the cost above (glopro track); "given": detections carry their person
    # (``Detection.person``, the GT-box evaluation), each person is one track
    association: str = "cost"
    # track life (no ghosts; the module docstring): a predicted box counts as in view when this
    # share of its area is in the image, as occluded when this share is under a detection's box
    max_vanished: int = 10
    in_view: float = 0.5
    occluded: float = 0.3
    confirm_support: float = 0.3  # a hit counts towards confirmation from this landmark support (Detection.support)
    tentative_frames: int = 10  # a tentative track not confirmed within this many frames ends (an object, a blur)
    duplicate_iou: float = 0.6  # a detection over a stronger one by this IoU is a duplicate: dropped
    duplicate_inside: float = 0.8  # ... or with this share of its box inside the stronger one's
    w_appearance: float = 1.0  # weight of the colour distance in the association cost
    reid: ReidConfig = field(default_factory=ReidConfig)
    # the ground plane for the world root filter: "auto" (estimated from the tracked people's
    # feet, models.ground), "off", a models.ground.KnownUp (the same with the floor's normal
    # given), or a models.ground.Plane in the trajectory's world frame
    ground: object = DEFAULT_GROUND
    # stance feet triangulated from camera motion (models.stance): metric points that do not
    # carry the person's stature, measurements of its root in the world root filter
    stance: StanceConfig = field(default_factory=StanceConfig)
    # planted feet on the emitted means (body.footlock): a foot in contact holds still in W
    foot_lock: FootLockConfig = field(default_factory=FootLockConfig)
    # the emitted means' root orientation filtered in W (body.smoothing), before the foot lock
    orientation: OrientationSmoothingConfig = field(default_factory=OrientationSmoothingConfig)


@dataclass
class FrameResult:
    """One track at one frame (batch-1 Gaussians in the camera frame of that frame)."""

    frame: int
    observed: bool
    bbox: np.ndarray  # (4,)
    keypoints2d: np.ndarray  # (33,3)
    posterior: BodyGaussian
    T_WC: np.ndarray  # (4,4), NaN when the frame has no pose
    root_cov: np.ndarray | None = None  # (3,3) the root position's full covariance in the camera frame
    seen: int = 0  # frames its track's filter has observed the person in, this one included
    speed: float = 0.0  # its track's root speed in W over the last emitted rows (m/frame; the calibration's motion term)


@dataclass
class Track:
    key: int  # internal, also for tentative tracks
    filt: FilterState  # the person's filter memory (batch 1)
    id: int = -1  # public id, given at confirmation: confirmed tracks are numbered 0, 1, 2, ...
    hits: int = 0
    confirmed: bool = False
    pending: list[FrameResult] = field(default_factory=list)  # frames before confirmation
    person: int | None = None  # with the "given" association: the person it follows
    first_frame: int = 0
    last_row: int = -1  # the frame of the last row emitted
    vanished: int = 0  # unobserved frames in view and unoccluded since the last observation
    profile: Profile | None = None  # what re-identifies it (tracking.reid), from its observed frames
    emitted_logvar: torch.Tensor | None = None  # (1,85) the last emitted (calibrated) row's
    trail: list = field(default_factory=list)  # (frame, root in W (3,)) of the last emitted rows with a pose
    stance: FootTriangulator | None = None  # its still feet, measured by its root filter (models.stance)
    feet: FootLock | None = None  # its planted feet on the emitted means (body.footlock)
    heading: OrientationSmoother | None = None  # its emitted root orientation, filtered in W (body.smoothing)


# the rows of the filter step's sole points (body.joints.FOOT_IDS) that the stance landmarks see
_STANCE_ROWS = [FOOT_IDS.index(i) for i in BODY_POINTS]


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
        # the checkpoint's variance map for this ground mode, applied to every emitted posterior
        self.calibration = self.model.calibration_for(self.cfg.ground)
        self.tracks: list[Track] = []
        self.next_key = 0
        self.next_id = 0
        self.dropped_nonfinite = 0
        self.last_T = torch.eye(4)  # the last known camera pose T_WC, relative to the origin
        self.origin = None if origin is None else np.asarray(origin, np.float64).copy()
        self.person_of: dict[int, int | None] = {}  # track id -> person (the "given" association)
        self.lost: list[LostTrack] = []  # ended confirmed tracks, remembered for re-identification
        self.world = WorldContext(body, depth_bias=self.cfg.ground != "off")
        g = self.cfg.ground
        known_up = GroundConfig(up=g.normal) if isinstance(g, KnownUp) else None
        self.ground_estimator = GroundEstimator(known_up) if g == "auto" or known_up else None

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
        # a person does not jump across the image: the box centres lie at most ``max_jump`` box
        # heights apart, more for every frame the track went unseen
        misses = np.array([float(t.filt.misses[0]) for t in tracks])
        centre = lambda b: 0.5 * (b[:, :2] + b[:, 2:])  # noqa: E731
        h = np.maximum(pred_box[:, 3] - pred_box[:, 1], 1.0)
        jump = np.linalg.norm(centre(pred_box)[:, None] - centre(det_box)[None], axis=-1) / h[:, None]
        feasible &= jump <= c.max_jump * (1 + c.jump_growth * misses[:, None])
        return np.where(feasible & (C < c.max_cost), C, INFEASIBLE)

    def _image_priors(self, dets, image: np.ndarray | None) -> tuple[BodyGaussian | None, np.ndarray]:
        if not dets:
            return None, np.zeros(0, bool)
        kp = np.stack([d.keypoints[:, :2] for d in dets])
        cov = np.stack([d.kp_cov for d in dets]) + 1e-3 * np.eye(2)
        conf = np.stack([d.keypoints[:, 2] * d.presence for d in dets])
        box = np.stack([d.bbox for d in dets])
        world = None  # only for a model that reads them
        if self.model.cfg.image.world_landmarks and any(d.world is not None for d in dets):
            world = np.stack([d.world if d.world is not None else np.full((33, 3), np.nan) for d in dets])
        obs = lift_input(kp, cov, conf, box, self.K, world=world)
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
        dets = self._distinct([d for d in detections if d.score >= self.cfg.min_det_score])
        pose_ok = T_WC is not None and np.isfinite(T_WC).all()
        if pose_ok:
            if self.origin is None:
                self.origin = np.array(T_WC[:3, 3], np.float64)
            T_rel = np.array(T_WC, np.float64)
            T_rel[:3, 3] -= self.origin  # float64 before the cast: see __init__
            self.last_T = torch.as_tensor(T_rel, dtype=torch.float32)
            if self.ground_estimator is not None:  # a level camera's rows lie in the floor's plane (auto)
                self.ground_estimator.add_camera(T_rel[:3, :3])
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
        det_boxes = np.stack([d.bbox for d in dets]) if dets else np.zeros((0, 4))
        det_apps = self._appearances(dets, det_boxes, image)
        if self.cfg.association == "given":
            track_of = {t.person: r for r, t in enumerate(live)}
            det_of = {track_of[dets[i].person]: i for i in usable if dets[i].person in track_of}
        else:
            det_of = self._associate(live, xi_M, dets, usable, sub_I, det_apps)
        confirming: list[Track] = []

        out: list[tuple[int, FrameResult]] = []
        survivors: list[Track] = []
        if live:
            observed = torch.tensor([r in det_of for r in range(L)])
            rows_I = [det_of.get(r, usable[0] if usable else 0) for r in range(L)]  # unobserved rows: ignored
            g_I = xi_I.map(lambda a: a[rows_I]) if det_of else None
            self.world.ground = self._ground()
            post, valid, new = filter_step(
                self.model, state, g_I, observed, T_k.expand(L, 4, 4), self.cfg.filter, xi_M=xi_M, world=self.world
            )
            root_cov = self.world.root_cov
            self._add_ground_evidence([t.confirmed for t in live])
            feet = self.world.foot_offsets
            pred_rows = [r for r in range(L) if bool(valid[r]) and r not in det_of]
            boxes = dict(zip(pred_rows, self._predicted_2d(post.map(lambda a: a[pred_rows]))[1])) if pred_rows else {}
            for r, t in enumerate(live):
                if not t.confirmed and (r not in det_of or len(t.pending) >= self.cfg.tentative_frames):
                    continue  # a tentative track dies at its first miss, or unconfirmed for too long
                if r not in det_of and bool(valid[r]) and self.cfg.association == "cost":
                    t.vanished += int(self._should_be_seen(boxes[r], det_boxes))
                if not bool(valid[r]) or t.vanished > self.cfg.max_vanished:
                    self._end(t, frame)  # unseen for max_age frames, or visibly gone
                    continue
                t.filt = new.rows([r])
                g = post.map(lambda a, r=r: a[r : r + 1])
                cov = None if root_cov is None else root_cov[r].numpy()
                if r in det_of:
                    d = dets[det_of[r]]
                    self._observe(t, frame, g, cov, T_k, det_apps[det_of[r]])
                    self._triangulate(t, d, T_k, None if feet is None else feet[r])
                    out += self._record(t, FrameResult(frame, True, d.bbox, d.keypoints, g, T_np, cov), self._hit(d), confirming)
                else:
                    self._triangulate(t, None, T_k, None if feet is None else feet[r])
                    res = FrameResult(frame, False, boxes[r], np.zeros((33, 3)), g, T_np, cov)
                    out += self._record(t, res, False, confirming)
                survivors.append(t)
        born = [i for i in usable if i not in set(det_of.values())]
        if born:
            B = len(born)
            empty = FilterState.empty(B, self.model.cfg.motion.history)
            g_I = xi_I.map(lambda a: a[born])
            self.world.ground = self._ground()
            post, _, new = filter_step(
                self.model, empty, g_I, torch.ones(B, dtype=torch.bool), T_k.expand(B, 4, 4), self.cfg.filter, world=self.world
            )
            root_cov = self.world.root_cov
            feet = self.world.foot_offsets
            for j, di in enumerate(born):
                t = Track(self.next_key, filt=new.rows([j]), person=dets[di].person, first_frame=frame)
                self.next_key += 1
                d = dets[di]
                g = post.map(lambda a, j=j: a[j : j + 1])
                cov = None if root_cov is None else root_cov[j].numpy()
                self._observe(t, frame, g, cov, T_k, det_apps[di])
                self._triangulate(t, d, T_k, None if feet is None else feet[j])
                out += self._record(t, FrameResult(frame, True, d.bbox, d.keypoints, g, T_np, cov), self._hit(d), confirming)
                survivors.append(t)
        self.tracks = survivors
        out += self._give_ids(confirming, frame)
        return out

    # -- association and track life ----------------------------------------------------------------
    def _associate(self, live: list[Track], xi_M, dets, usable: list[int], sub_I, det_apps) -> dict[int, int]:
        """Track row -> detection index by the least cost: confirmed tracks first, tentative ones
        on the detections left (a duplicate detection's young track must not win its person's
        detections from the person's confirmed track). Where a track and a detection both have
        colours, their distance joins the cost, and past the re-identification gate rules the
        pair out (people who cross or meet keep their ids); a track unseen for long (``_searching``)
        needs colours that agree."""
        if not live or not usable:
            return {}
        C = self._cost(live, xi_M, [dets[i] for i in usable], sub_I)
        for r, t in enumerate(live):
            ref = t.profile.appearance if t.profile is not None else None
            for c, i in enumerate(usable):
                if ref is not None and det_apps[i] is not None and C[r, c] < INFEASIBLE:
                    a = bhattacharyya(ref, det_apps[i])
                    C[r, c] = INFEASIBLE if a > self.cfg.reid.gate_appearance else C[r, c] + self.cfg.w_appearance * a
                elif self._searching(t):
                    C[r, c] = INFEASIBLE  # no colours to tell: a new track and re-identification decide
        det_of: dict[int, int] = {}
        free = np.ones(len(usable), bool)
        for confirmed in (True, False):
            rows = [r for r, t in enumerate(live) if t.confirmed == confirmed]
            cols = np.nonzero(free)[0]
            if not rows or not len(cols):
                continue
            sub = C[np.ix_(rows, cols)]
            for a, b in zip(*linear_sum_assignment(sub)):
                if sub[a, b] < INFEASIBLE:
                    det_of[rows[a]] = usable[cols[b]]
                    free[cols[b]] = False
        return det_of

    def _distinct(self, dets: list) -> list:
        """The detections without duplicates: one that overlaps a stronger one by
        ``duplicate_iou``, or lies mostly inside it (a part of the same body), is the same person
        again (it would start a second track, or feed a ghost). Not with the "given" association."""
        if self.cfg.association == "given" or len(dets) < 2:
            return dets
        kept: list = []
        for d in sorted(dets, key=lambda d: -d.score * float(getattr(d, "support", 1.0))):
            b = np.asarray(d.bbox, np.float64)
            if kept:
                others = np.stack([k.bbox for k in kept]).astype(np.float64)
                inter = np.clip(np.minimum(b[2:], others[:, 2:]) - np.maximum(b[:2], others[:, :2]), 0, None).prod(1)
                inside = inter / max(float((b[2] - b[0]) * (b[3] - b[1])), 1e-6)
                if ((box_iou(b[None], others) > self.cfg.duplicate_iou) | (inside > self.cfg.duplicate_inside)).any():
                    continue
            kept.append(d)
        return [d for d in dets if any(d is k for k in kept)]  # in the source's order

    def _should_be_seen(self, box: np.ndarray, det_boxes: np.ndarray) -> bool:
        """Whether a predicted box (4,) lies in the image and under no detected person's box
        (an occluder): the person would have been detected there."""
        W, H = self.K.width, self.K.height
        area = max(float((box[2] - box[0]) * (box[3] - box[1])), 1e-6)
        inside = np.clip(box, 0, [W, H, W, H])
        if (inside[2] - inside[0]) * (inside[3] - inside[1]) < self.cfg.in_view * area:
            return False  # out of view
        if len(det_boxes):
            lo = np.maximum(box[None, :2], det_boxes[:, :2])
            hi = np.minimum(box[None, 2:], det_boxes[:, 2:])
            if (np.clip(hi - lo, 0, None).prod(1) >= self.cfg.occluded * area).any():
                return False  # occluded by a person in front, or near one the detector merged
        return True

    def _hit(self, d) -> bool:
        """Whether a detection counts towards confirmation: person-like landmark support."""
        return float(getattr(d, "support", 1.0)) >= self.cfg.confirm_support

    def _appearances(self, dets, det_boxes: np.ndarray, image: np.ndarray | None) -> list:
        """Each detection's colour histograms (``tracking.reid.appearance``), None where there is
        no image, the regions are not visible, or another detection overlaps (mixed colours)."""
        if image is None or self.cfg.association == "given":
            return [None] * len(dets)
        out = []
        for i, d in enumerate(dets):
            others = np.delete(det_boxes, i, 0)
            clean = not len(others) or box_iou(det_boxes[i : i + 1], others).max() <= self.cfg.reid.max_overlap
            out.append(appearance(image, d.keypoints, d.bbox) if clean else None)
        return out

    def _observe(self, t: Track, frame: int, g: BodyGaussian, root_cov, T_k, hist) -> None:
        """Update the track's re-identification profile from an observed frame: the world root
        with its covariance, β, and the colours ``hist`` (None: none this frame)."""
        t.vanished = 0
        R, p = T_k[:3, :3].double().numpy(), T_k[:3, 3].double().numpy()
        r_C = g.mean.r_CH[0].double().numpy()
        cov_C = np.diag(g.var[0, ErrSlices.r_CH].double().numpy()) if root_cov is None else np.asarray(root_cov, np.float64)
        old = t.profile.appearance if t.profile is not None else None
        t.profile = Profile(
            frame,
            R @ r_C + p,
            R @ cov_C @ R.T,
            g.mean.betas[0].double().numpy(),
            g.var[0, ErrSlices.betas].double().numpy(),
            blend(old, hist, self.cfg.reid.appearance_rate),
        )

    def _end(self, t: Track, frame: int) -> None:
        """A track ends; a confirmed one is remembered for re-identification."""
        if t.confirmed and t.profile is not None:
            self.lost.append(LostTrack(t.id, t.profile, frame, t.last_row, t.person))

    def _give_ids(self, confirming: list[Track], frame: int) -> list[tuple[int, FrameResult]]:
        """Public ids for the tracks confirmed at this frame: a remembered track's, where one is
        the same person (with the "given" association: the same GT person), else a new one. A
        live track unseen for more than ``max_vanished`` frames is a candidate too: taken over,
        it ends. Returns their rows so far (those after the remembered track's last row)."""
        self.lost = [lt for lt in self.lost if frame - lt.ended <= self.cfg.reid.memory]
        if not confirming:
            return []
        searching = []
        if self.cfg.association == "given":
            of_person = {lt.person: i for i, lt in enumerate(self.lost)}
            pairs = {j: of_person[t.person] for j, t in enumerate(confirming) if t.person in of_person}
        else:
            searching = [u for u in self.tracks if u.id >= 0 and u.profile is not None and self._searching(u)]
            cands = self.lost + [LostTrack(u.id, u.profile, frame, u.last_row, u.person) for u in searching]
            pairs = reid_assign(cands, [(t.profile, t.first_frame) for t in confirming], self.cfg.reid)
        out = []
        for j, t in enumerate(confirming):
            rows, t.pending = t.pending, []
            if j in pairs and pairs[j] >= len(self.lost):  # a searching live track: it ends, the new one goes on
                u = searching[pairs[j] - len(self.lost)]
                self.tracks.remove(u)
                t.id = u.id
                t.profile.appearance = blend(u.profile.appearance, t.profile.appearance, 0.5)
                rows = [r for r in rows if r.frame > u.last_row]
            elif j in pairs:
                lt = self.lost[pairs[j]]
                t.id = lt.id
                t.profile.appearance = blend(lt.profile.appearance, t.profile.appearance, 0.5)
                rows = [r for r in rows if r.frame > lt.last_row]
            else:
                t.id = self.next_id
                self.next_id += 1
            self.person_of[t.id] = t.person
            if rows:
                t.last_row = rows[-1].frame
            out += [(t.id, r) for r in rows]
        taken = set(pairs.values())
        self.lost = [lt for i, lt in enumerate(self.lost) if i not in taken]
        return out

    def _searching(self, t: Track) -> bool:
        """A confirmed track unseen for longer than ``max_vanished`` frames (occluded or out of
        view): it is found again by re-identification-grade evidence only."""
        return t.confirmed and int(t.filt.misses[0]) > self.cfg.max_vanished

    def _ground(self):
        """The ground plane in the filter's coordinates (relative to the origin), or None."""
        g = self.cfg.ground
        if isinstance(g, Plane):
            return g.shifted(self.origin) if self.origin is not None else None
        return self.ground_estimator.plane if self.ground_estimator is not None else None

    def _add_ground_evidence(self, confirmed: list[bool]) -> None:
        """The observed confirmed tracks' up axes and lowest foot points of the last filter step
        into the ground estimate (tentative tracks may be on objects: they do not vote)."""
        ev = self.world.evidence
        if self.ground_estimator is None or ev is None or not len(ev[0]):
            return
        rows, up, feet = ev
        keep = np.array([confirmed[int(r)] for r in rows], bool)
        if keep.any():
            self.ground_estimator.add(up[keep], feet[keep])

    def _triangulates(self) -> bool:
        """Whether stance feet are triangulated: with the world root filter (not for no-cov,
        not without a world frame)."""
        m = self.model.cfg.motion
        return self.cfg.stance.enabled and self.cfg.filter.root.enabled and m.use_world and not m.deterministic

    def _triangulate(self, t: Track, det, T_k: torch.Tensor, foot_offsets: torch.Tensor | None) -> None:
        """The track's foot landmarks of this frame (``det``; None: unobserved, every run ends)
        into its stance runs, with where its posterior has those points (``foot_offsets`` (6,3):
        the filter step's sole points from the pelvis in W, placed at its root belief).
        A run that ended gives a stance point: a measurement of the track's root belief (its
        foot stood there up to this frame), which the next frame's filter step starts from."""
        if not self._triangulates() or t.filt.root is None or foot_offsets is None:
            return
        if t.stance is None:
            t.stance = FootTriangulator(self.cfg.stance)
        b = t.filt.root
        off = foot_offsets[_STANCE_ROWS].to(b.x.dtype)  # (4,3)
        if det is None:
            points = t.stance.miss()
        else:
            kp = np.array(det.keypoints, np.float64)
            kp[:, 2] *= det.presence
            kp[:, :2] = undistort_pixels(self.K, kp[:, :2])  # rays through a pinhole
            body_W = (b.x[0, :3] + off).double().numpy()
            points = t.stance.observe(kp, T_k.double().numpy(), self.K.K, body_W)
        for j, X, cov in points:
            b, _ = RF.foot_measurement(
                b,
                off[j : j + 1],
                torch.as_tensor(X, dtype=b.x.dtype)[None],
                torch.as_tensor(cov, dtype=b.x.dtype)[None],
                self.cfg.filter.root,
            )
        t.filt.root = b

    def _record(self, t: Track, res: FrameResult, hit: bool, confirming: list[Track]) -> list[tuple[int, FrameResult]]:
        """The rows to emit for ``res``: a confirmed track's at once; a tentative track's wait,
        and when it reaches ``min_hits`` it joins ``confirming`` (ids are given after the frame's
        association: ``_give_ids``)."""
        if hit:
            t.hits += 1
        res.seen = t.hits
        res.speed = self._speed(t, res)
        # the emitted posterior gets the variance calibration for its regime (frames since the
        # last observation) and the frames observed so far; the filter's memory ``t.filt`` keeps
        # the raw one (a predicted row's emitted variances never fall below the last emitted row's)
        res.posterior, res.root_cov = self.calibration.apply_frame(
            res.posterior, t.filt.misses, t.hits, res.root_cov, t.emitted_logvar, self.cfg.filter.prediction_growth, res.speed
        )
        t.emitted_logvar = res.posterior.logvar
        res.posterior = self._smooth_orientation(t, res)
        res.posterior = self._plant_feet(t, res)
        if not t.confirmed:
            t.pending.append(res)
            if t.hits >= self.cfg.min_hits:
                t.confirmed = True
                confirming.append(t)
            return []
        t.last_row = res.frame
        return [(t.id, res)]

    def _smooth_orientation(self, t: Track, res: FrameResult) -> BodyGaussian:
        """The emitted posterior with its mean's root orientation filtered in W (body.smoothing;
        the variances as they are; an unobserved row keeps the last written orientation)."""
        if not self.cfg.orientation.enabled:
            return res.posterior
        if t.heading is None:
            t.heading = OrientationSmoother(self.cfg.orientation)
        return BodyGaussian(t.heading.apply(res.posterior.mean, res.T_WC, res.observed), res.posterior.logvar)

    def _plant_feet(self, t: Track, res: FrameResult) -> BodyGaussian:
        """The emitted posterior with its mean's standing feet held still in W (body.footlock;
        the variances as they are; an unobserved row keeps the last observed row's change). The
        up axis: the ground's normal, else the camera's."""
        if not self.cfg.foot_lock.enabled:
            return res.posterior
        if t.feet is None:
            t.feet = FootLock(self.cfg.foot_lock)
        plane = self._ground()
        up = plane.normal.double().numpy() if plane is not None else -np.asarray(res.T_WC[:3, 1], np.float64)
        mean = t.feet.apply(self.body, res.posterior.mean, res.T_WC, up, res.observed)
        return BodyGaussian(mean, res.posterior.logvar)

    @staticmethod
    def _speed(t: Track, res: FrameResult) -> float:
        """The track's root speed in W (m/frame) over its last ``MOTION_WINDOW`` emitted rows and
        ``res`` (its root mean moved into W by the frame's camera pose); a frame without a pose
        adds nothing to the trail."""
        T = res.T_WC
        if np.isfinite(T).all():
            r = res.posterior.mean.r_CH[0].double().numpy()
            t.trail.append((res.frame, T[:3, :3] @ r + T[:3, 3]))
            del t.trail[: -(MOTION_WINDOW + 1)]
        return root_speed([x for _, x in t.trail], [f for f, _ in t.trail])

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
                "seen": r.seen,
                "speed": r.speed,
                **({} if r.root_cov is None else {"root_cov": torch.as_tensor(r.root_cov)}),
            }

        return {
            "next_key": self.next_key,
            "next_id": self.next_id,
            "dropped_nonfinite": self.dropped_nonfinite,
            "last_T": self.last_T,
            "origin": None if self.origin is None else torch.as_tensor(self.origin),
            "ground": None if self.ground_estimator is None else self.ground_estimator.state_dict(),
            "tracks": [
                {
                    "key": t.key,
                    "id": t.id,
                    "hits": t.hits,
                    "confirmed": t.confirmed,
                    "person": t.person,
                    "filter": t.filt.state_dict(),
                    "pending": [row(r) for r in t.pending],
                    "first_frame": t.first_frame,
                    "last_row": t.last_row,
                    "vanished": t.vanished,
                    "profile": None if t.profile is None else t.profile.state_dict(),
                    "emitted_logvar": t.emitted_logvar,
                    "trail": [(f, torch.as_tensor(x)) for f, x in t.trail],
                    "stance": None if t.stance is None else t.stance.state_dict(),
                    "feet": None if t.feet is None else t.feet.state_dict(),
                    "heading": None if t.heading is None else t.heading.state_dict(),
                }
                for t in self.tracks
            ],
            "lost": [lt.state_dict() for lt in self.lost],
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
                d["root_cov"].numpy() if "root_cov" in d else None,
                d.get("seen", 0),
                d.get("speed", 0.0),
            )

        self.next_key, self.next_id = sd["next_key"], sd["next_id"]
        self.dropped_nonfinite = sd["dropped_nonfinite"]
        self.last_T = sd["last_T"]
        self.origin = None if sd.get("origin") is None else sd["origin"].numpy().copy()
        if self.ground_estimator is not None and sd.get("ground") is not None:
            self.ground_estimator.load_state_dict(sd["ground"])
        self.tracks = [
            Track(
                key=t["key"],
                filt=FilterState.from_state_dict(t["filter"]),
                id=t["id"],
                hits=t["hits"],
                confirmed=t["confirmed"],
                pending=[row(r) for r in t["pending"]],
                person=t.get("person"),
                first_frame=t.get("first_frame", 0),
                last_row=t.get("last_row", -1),
                vanished=t.get("vanished", 0),
                profile=None if t.get("profile") is None else Profile.from_state_dict(t["profile"]),
                emitted_logvar=t.get("emitted_logvar"),
                trail=[(int(f), x.numpy()) for f, x in t.get("trail", [])],
                stance=self._restored(FootTriangulator, self.cfg.stance, t.get("stance")),
                feet=self._restored(FootLock, self.cfg.foot_lock, t.get("feet")),
                heading=self._restored(OrientationSmoother, self.cfg.orientation, t.get("heading")),
            )
            for t in sd["tracks"]
        ]
        self.lost = [LostTrack.from_state_dict(d) for d in sd.get("lost", [])]

    @staticmethod
    def _restored(kind, cfg, d: dict | None):
        """A track's per-track helper (``kind(cfg)``: its stance runs, its foot locks) from its
        state dict, or None where it had none."""
        if d is None:
            return None
        x = kind(cfg)
        x.load_state_dict(d)
        return x

    def flush_pending(self) -> None:
        """Drop rows of tracks that never got confirmed (end of video)."""
        for t in self.tracks:
            t.pending = []
