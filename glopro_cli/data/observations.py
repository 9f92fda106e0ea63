"""Per-person 2D observations of training sequences, cached beside the data:
``<root>/observations/<source>/<sequence>.npz`` with arrays over (persons P, frames N):
``kp (P,N,33,2)`` px, ``kp_cov (P,N,33,2,2)`` px², ``conf (P,N,33)``, ``bbox (P,N,4)``,
``found (P,N)``, ``world (P,N,33,3)`` the landmark model's metric 3D landmarks (m, hip-centred,
the image's axes; NaN where there are none: the ``gt`` source and frames without a detection).
A ``landmarks`` or ``detector`` cache written before the world landmarks were kept lacks
``world``; it counts as missing and is rebuilt (:func:`cache_is_current`). Sources:

- ``landmarks`` (the default): each GT person is localised from its ``poses2d`` (the 3DPW "GT
  boxes" protocol), and the real BlazePose landmark model measures the 33 landmarks and their
  heatmap Gaussians on the rendered frame — the detector's own errors are in the data;
- ``detector``: the full BlazePose pipeline (detector + landmarks + ROI tracking) with its
  detections associated to the GT persons by box overlap — what `glopro track` sees, but about
  ten times slower to build on large frames;
- ``gt``: the ``poses2d`` themselves with a nominal covariance (a quick fallback).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..body.state import BodyState
from ..detect.nms import iou as box_iou
from ..errors import GloProError
from ..geometry.camera import Intrinsics
from ..io.atomic import atomic_path
from ..io.threedpw import Sequence3DPW, read_3dpw
from ..keypoints import OPENPOSE18_TO_BLAZEPOSE33
from ..models.image import ImageInput
from ..models.inputs import lift_input

GT_KP_SIGMA = 0.012  # nominal σ of a GT keypoint, as a fraction of the box height


@dataclass
class TrackObservations:
    """One person's observations over N frames (see the module docstring) and, once
    :meth:`inputs` has run, the image-model inputs of every observed frame."""

    kp: np.ndarray
    kp_cov: np.ndarray
    conf: np.ndarray
    bbox: np.ndarray
    found: np.ndarray
    world: np.ndarray | None = None  # (N,33,3), NaN rows where there are none
    _inputs: ImageInput | None = None

    def inputs(self, K: Intrinsics) -> ImageInput:
        """ImageInput (N) for all frames (rows without a detection hold a placeholder)."""
        if self._inputs is None:
            box = np.where(self.found[:, None], self.bbox, [K.cx - 50, K.cy - 50, K.cx + 50, K.cy + 50])
            self._inputs = lift_input(self.kp, self.kp_cov + 1e-3 * np.eye(2), self.conf, box, K, world=self.world)
        return self._inputs


def cache_path(root: str | Path, source: str, name: str) -> Path:
    return Path(root) / "observations" / source / f"{name}.npz"


def cache_is_current(path: Path, source: str) -> bool:
    """Whether an observation cache exists and holds every array its source writes today (a
    ``landmarks`` or ``detector`` cache needs ``world``)."""
    if not path.is_file():
        return False
    if source not in ("landmarks", "detector"):
        return True
    try:
        with np.load(path) as z:
            return "world" in z.files
    except (OSError, ValueError):
        return False  # unreadable: rebuild it


def _empty_arrays(P: int, N: int) -> dict:
    return {
        "kp": np.zeros((P, N, 33, 2)),
        "kp_cov": np.tile(np.eye(2), (P, N, 33, 1, 1)),
        "conf": np.zeros((P, N, 33)),
        "bbox": np.zeros((P, N, 4)),
        "found": np.zeros((P, N), bool),
        "world": np.full((P, N, 33, 3), np.nan),
    }


def gt_keypoint_box(poses2d: np.ndarray, min_conf: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (N,4) around the confident OpenPose-18 keypoints (N,3,18) and which exist (N,)."""
    xy, c = poses2d[:, :2].transpose(0, 2, 1), poses2d[:, 2]
    ok = c > min_conf
    has = ok.sum(1) >= 3
    big = np.where(ok[..., None], xy, np.nan)
    import warnings

    with warnings.catch_warnings():  # frames with no confident keypoint: NaN, then zeroed
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanmin(big, 1), np.nanmax(big, 1)
    box = np.concatenate([lo, hi], 1)
    # the keypoints sit inside the body: pad to the silhouette (head top, feet)
    h = box[:, 3] - box[:, 1]
    box = box + np.stack([-0.1 * h, -0.15 * h, 0.1 * h, 0.05 * h], 1)
    return np.nan_to_num(box), has


def gt_observations(seq: Sequence3DPW, rng: np.random.Generator) -> dict:
    """Observations from the GT 2D keypoints with noise of the nominal σ (the fallback source)."""
    P, N = seq.n_persons, seq.n_frames
    out = _empty_arrays(P, N)
    for i in range(P):
        box, has = gt_keypoint_box(seq.poses2d[i])
        sigma = GT_KP_SIGMA * np.maximum(box[:, 3] - box[:, 1], 1.0)
        for op, bp in enumerate(OPENPOSE18_TO_BLAZEPOSE33):
            if bp < 0:
                continue
            xy = seq.poses2d[i, :, :2, op]
            out["kp"][i, :, bp] = xy + rng.normal(0, 1, xy.shape) * sigma[:, None]
            out["kp_cov"][i, :, bp] = np.eye(2) * (sigma**2)[:, None, None]
            out["conf"][i, :, bp] = seq.poses2d[i, :, 2, op]
        out["bbox"][i] = box
        out["found"][i] = has
    return out


CACHE_MIN_TILE_FRACTION = 5  # smallest detector tile for caches: the frame's long side / 5


def detector_observations(seq: Sequence3DPW, detector, progress=None) -> dict:
    """Run ``detector`` (a BlazePose-like callable image -> detections) on every frame and
    associate its detections to the GT persons by box overlap (greedy on IoU ≥ 0.3).

    For these caches the smallest detector tile grows with the frame (long side / 5, at least
    the default 256 px): the synthetic people are ≥ ~120 px tall at every resolution, and on a
    1920×1080 frame this cuts the tiled pass from over a hundred detector runs to about twenty."""
    P, N = seq.n_persons, seq.n_frames
    out = _empty_arrays(P, N)
    gt = [gt_keypoint_box(seq.poses2d[i]) for i in range(P)]
    detector.reset()
    w = int(round(2 * seq.K[0, 2]))
    h = int(round(2 * seq.K[1, 2]))
    if hasattr(detector, "tiles"):
        detector.tiles = max(256, max(w, h) // CACHE_MIN_TILE_FRACTION)
    for k, image in seq.frames():
        dets = detector(image)
        pairs = []
        for i in range(P):
            if not gt[i][1][k]:
                continue
            for d, det in enumerate(dets):
                pairs.append((float(box_iou(gt[i][0][k], det.bbox)[0, 0]), i, d))
        used_p, used_d = set(), set()
        for iou, i, d in sorted(pairs, reverse=True):
            if iou < 0.3 or i in used_p or d in used_d:
                continue
            used_p.add(i)
            used_d.add(d)
            det = dets[d]
            out["kp"][i, k] = det.keypoints[:, :2]
            out["kp_cov"][i, k] = det.kp_cov
            out["conf"][i, k] = det.keypoints[:, 2] * det.presence
            out["bbox"][i, k] = det.bbox
            out["found"][i, k] = True
            if det.world is not None:
                out["world"][i, k] = det.world
        if progress:
            progress(1)
    return out


def gt_roi(poses2d_k: np.ndarray, min_conf: float = 0.3):
    """BlazePose's alignment points (hip centre, a point above it at the body's radius) from one
    frame's OpenPose-18 keypoints (3,18); None with fewer than 3 confident keypoints."""
    xy, c = poses2d_k[:2].T, poses2d_k[2]
    ok = c > min_conf
    if ok.sum() < 3:
        return None
    pts = xy[ok]
    if ok[8] and ok[11]:
        centre = 0.5 * (xy[8] + xy[11])
    else:
        centre = 0.5 * (pts.min(0) + pts.max(0))
    if ok[2] and ok[5] and (ok[8] and ok[11]):
        up = 0.5 * (xy[2] + xy[5]) - centre
        up = up / max(np.linalg.norm(up), 1e-6)
    else:
        up = np.array([0.0, -1.0])
    radius = 1.15 * np.linalg.norm(pts - centre, axis=1).max()
    return centre, centre + radius * up


def landmark_observations(seq: Sequence3DPW, detector, progress=None) -> dict:
    """The landmark model on a ROI around each GT person (from ``poses2d``), per frame; a person
    counts as found where the landmark model accepts it (BlazePose's own score and support
    thresholds)."""
    from ..detect.blazepose import MIN_LANDMARK_SCORE, MIN_SUPPORT
    from ..detect.landmarks import Roi

    P, N = seq.n_persons, seq.n_frames
    out = _empty_arrays(P, N)
    for k, image in seq.frames():
        for i in range(P):
            align = gt_roi(seq.poses2d[i, k])
            if align is None:
                continue
            r = detector.landmarks(image, Roi.from_alignment(*align))
            if r.score < MIN_LANDMARK_SCORE or r.support < MIN_SUPPORT or not np.isfinite(r.keypoints).all():
                continue
            xy = r.keypoints[:, :2]
            out["kp"][i, k] = xy
            out["kp_cov"][i, k] = r.kp_cov
            out["conf"][i, k] = r.keypoints[:, 2] * r.presence
            out["bbox"][i, k] = np.concatenate([xy.min(0), xy.max(0)])
            out["found"][i, k] = True
            if r.world is not None:
                out["world"][i, k] = r.world
        if progress:
            progress(1)
    return out


def build_observations(seq_path: Path, source: str, detector=None, seed: int = 0, progress=None) -> Path:
    """Compute and cache one sequence's observations; returns the cache file."""
    seq = read_3dpw(seq_path)
    root = seq.dataset_root()
    if source == "gt":
        arrays = gt_observations(seq, np.random.default_rng([seed, len(seq.name)]))
    elif source == "detector":
        arrays = detector_observations(seq, detector, progress)
    elif source == "landmarks":
        arrays = landmark_observations(seq, detector, progress)
    else:
        raise GloProError(f"unknown observation source '{source}' (expected landmarks, detector or gt)")
    path = cache_path(root, source, seq.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".part.npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    return path


def load_observations(root: str | Path, track, source: str) -> TrackObservations:
    path = cache_path(root, source, track.name)
    if not path.is_file():
        raise GloProError(f"no cached {source} observations; run `glopro train --prepare {source}` first", path)
    with np.load(path) as z:
        arrays = [z[k][track.person] for k in ("kp", "kp_cov", "conf", "bbox", "found")]
        world = z["world"][track.person] if "world" in z.files else None
    return TrackObservations(*arrays, world=world)


@dataclass
class ObservationBatch:
    found: torch.Tensor  # (B,) bool
    image_input: ImageInput
    kp: torch.Tensor
    kp_cov: torch.Tensor
    conf: torch.Tensor
    bbox: torch.Tensor


class Observations:
    """Batching of cached observations into model inputs."""

    @staticmethod
    def batch(obs: list[TrackObservations], frames: list[int], Ks: list[Intrinsics]) -> ObservationBatch:
        """Row i: track observations ``obs[i]`` at frame ``frames[i]`` in the image of ``Ks[i]``."""
        f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
        rows = [o.inputs(K) for o, K in zip(obs, Ks)]
        fields = ("keypoints", "kp_cov", "confidence", "log_scale", "R_VC")
        cat = ImageInput(*(torch.stack([getattr(r, f)[k] for r, k in zip(rows, frames)]) for f in fields))
        if any(r.world is not None for r in rows):
            cat.world = torch.stack([r.world_or_nan()[k] for r, k in zip(rows, frames)])
        return ObservationBatch(
            torch.as_tensor(np.array([bool(o.found[k]) for o, k in zip(obs, frames)])),
            cat,
            f32([o.kp[k] for o, k in zip(obs, frames)]),
            f32([o.kp_cov[k] + 1e-3 * np.eye(2) for o, k in zip(obs, frames)]),
            f32([o.conf[k] for o, k in zip(obs, frames)]),
            f32([o.bbox[k] for o, k in zip(obs, frames)]),
        )

    @staticmethod
    def training_batch(obs_by_track: dict, windows, n: int, crops: CropSet | None = None, rng=None):
        """(ImageInput, gt BodyState, K, kp, kp_cov, conf, scale) for n frames with a detection;
        with ``crops`` (the hmr stage) the frames are those with a cached crop, which the
        ImageInput then carries as its image."""
        image = None
        if crops is not None:
            picked = crops.sample(n, rng)
            items = [(t, k, obs_by_track[(t.name, t.person)]) for t, k, _, _ in picked]
            image = torch.stack([torch.as_tensor(c[r]).permute(2, 0, 1) for _, _, c, r in picked]).float() / 255.0
        else:
            items = []
            while len(items) < n:
                for t, s in windows.sample(n):
                    o = obs_by_track[(t.name, t.person)]
                    if o.found[s]:
                        items.append((t, s, o))
            items = items[:n]
        b = Observations.batch([o for _, _, o in items], [s for _, s, _ in items], [t.intrinsics for t, _, _ in items])
        if image is not None:
            b.image_input.image = image
        states = [t.gt_C.map(lambda a, s=s: a[s : s + 1]) for t, s, _ in items]
        gt = BodyState(*(torch.cat([getattr(x, f) for x in states]).float() for f in ("betas", "theta", "r_CH", "q_CH")))
        K = torch.stack([t.K for t, _, _ in items]).float()
        scale = (b.bbox[:, 3] - b.bbox[:, 1]).clamp_min(10.0)
        return b.image_input, gt, K, b.kp, b.kp_cov, b.conf, scale


# -- RGB crops for the hmr image model -----------------------------------------------------------


def crops_path(root: str | Path, name: str, size: int) -> Path:
    return Path(root) / "observations" / f"crops{size}" / f"{name}.npz"


def build_crops(seq_path: Path, size: int = 128, every: int = 2, source: str = "landmarks") -> Path:
    """Virtual-camera RGB crops (size × size) of every ``every``-th observed frame of each person,
    from the sequence's frames and its cached observations: ``crops (M,size,size,3) uint8``,
    ``person (M,)``, ``frame (M,)``."""
    from ..detect.crops import make_crop
    from ..detect.detection import Detection
    from .sequences import sequence_intrinsics

    seq = read_3dpw(seq_path)
    root = seq.dataset_root()
    K = sequence_intrinsics(seq)
    with np.load(cache_path(root, source, seq.name)) as z:
        obs = {k: z[k] for k in z.files}
    crops, person, frame = [], [], []
    for k, image in seq.frames():
        if k % every:
            continue
        for i in range(seq.n_persons):
            if not obs["found"][i, k]:
                continue
            kp = np.concatenate([obs["kp"][i, k], obs["conf"][i, k, :, None]], 1)
            d = Detection(obs["bbox"][i, k], 1.0, kp, np.ones(33), obs["kp_cov"][i, k])
            crops.append(make_crop(image, K, d, size).image)
            person.append(i)
            frame.append(k)
    path = crops_path(root, seq.name, size)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".part.npz") as tmp:
        np.savez(
            tmp,
            crops=np.stack(crops) if crops else np.zeros((0, size, size, 3), np.uint8),
            person=np.array(person, np.int64),
            frame=np.array(frame, np.int64),
        )
    return path


class CropSet:
    """All cached crops of a split, for the hmr image stage."""

    def __init__(self, root: str | Path, tracks, size: int):
        self.items = []  # (track, frame, crop array, row)
        by_name = {}
        for t in tracks:
            by_name.setdefault(t.name, []).append(t)
        for name, ts in by_name.items():
            path = crops_path(root, name, size)
            if not path.is_file():
                raise GloProError("no cached crops; run `glopro train --prepare crops` first", path)
            z = np.load(path)
            crops = z["crops"]
            for row, (p, k) in enumerate(zip(z["person"], z["frame"])):
                t = next(t for t in ts if t.person == int(p))
                self.items.append((t, int(k), crops, row))
        if not self.items:
            raise GloProError(f"no crops under {root}")

    def sample(self, n: int, rng: np.random.Generator):
        return [self.items[i] for i in rng.integers(0, len(self.items), n)]
