"""BlazePose on the CPU with LiteRT: tiled multi-scale person detection, landmarks with heatmap
covariances, and optional ROI tracking across the frames of one video (DESIGN §2)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import cv2
import numpy as np

from ..errors import GloProError
from .anchors import ANCHORS, INPUT_SIZE, decode_detections, sigmoid
from .detection import Detection
from .fetch import DETECTOR, FETCH_HINT, LANDMARKS, ensure_models
from .landmarks import ROI_SCALE, Roi, decode_landmarks
from .nms import iou, weighted_nms
from .tiles import TILE_OVERLAP, tile_regions

NMS_IOU = 0.3
MIN_LANDMARK_SCORE = 0.5  # the landmark model's pose flag: below it the ROI holds no person
# fraction of landmarks with a confident heatmap: ≥ 0.33 on every person seen (upper bodies
# included), ≤ 0.03 on the cats, rockets and cups the detector and the pose flag accept
MIN_SUPPORT = 0.2
# a tile only vouches for people at its scale and inside it: a ROI larger than this share of the
# tile side (true detections reach 0.66) is a part of someone the coarser levels see whole
MAX_ROI_PER_TILE = 0.8
DUPLICATE_IOU = 0.5  # two landmark boxes overlapping this much are one person
# two ROIs on one person agree on the face (nose, eyes, ears, mouth) even where their boxes do
# not (a ROI guesses the legs of an upper body differently): face centres closer than this share
# of the smaller box's height are one person (measured: <= 0.11 on one person, >= 0.25 apart on
# neighbours)
FACE = slice(0, 11)
DUPLICATE_FACE = 0.15
# with ROI tracking, the detector's regions (the frame and its tiles) are spread over this many
# frames, a share each frame: a newcomer is looked for everywhere once every DETECT_EVERY
# frames, so (with the tracker's 3 hits to confirm) it has a track within 3 frames
DETECT_EVERY = 2


def _num_threads() -> int:
    return max(1, min(4, os.cpu_count() or 1))


class _TfliteModel:
    """A LiteRT interpreter whose outputs are looked up by shape, not by name or order
    (names and orders differ between runtimes and model versions)."""

    def __init__(self, path: Path):
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError:
            raise GloProError("the detector needs the `ai-edge-litert` package (pip install ai-edge-litert)") from None
        try:
            self.it = Interpreter(model_path=str(path), num_threads=_num_threads())
            self.it.allocate_tensors()
        except (ValueError, RuntimeError) as e:
            raise GloProError(f"LiteRT cannot load the model ({e}); {FETCH_HINT}", path) from None
        self.input = self.it.get_input_details()[0]
        self.outputs = [(tuple(int(x) for x in d["shape"]), d["index"]) for d in self.it.get_output_details()]

    def output(self, want) -> int:
        """Tensor index of the output whose shape satisfies ``want(shape)``."""
        for shape, idx in self.outputs:
            if want(shape):
                return idx
        raise GloProError(f"the model has no output of the expected shape (has {[s for s, _ in self.outputs]})")

    def run(self, x: np.ndarray) -> None:
        self.it.set_tensor(self.input["index"], x[None].astype(np.float32, copy=False))
        self.it.invoke()

    def get(self, idx: int) -> np.ndarray:
        return self.it.get_tensor(idx)[0]


def _as_rgb(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise GloProError(f"expected an 8-bit RGB image, got dtype {a.dtype}")
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, 2)
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4) or min(a.shape[:2]) < 8:
        raise GloProError(f"expected an HxWx3 RGB image, got shape {a.shape}")
    if a.shape[2] == 1:
        a = np.repeat(a, 3, 2)
    return np.ascontiguousarray(a[..., :3])


def _same_person(a: Detection, b: Detection) -> bool:
    """Whether two landmark results describe one person (overlapping boxes or one face)."""
    if iou(a.bbox, b.bbox)[0, 0] > DUPLICATE_IOU:
        return True
    h = min(a.bbox[3] - a.bbox[1], b.bbox[3] - b.bbox[1])
    face_a, face_b = a.keypoints[FACE, :2].mean(0), b.keypoints[FACE, :2].mean(0)
    return bool(np.linalg.norm(face_a - face_b) < DUPLICATE_FACE * h)


class BlazePose:
    """BlazePose person detector + landmark model, for the frames of one video.

    ``tiles``: ``"auto"`` (the whole frame plus overlapping tiles at scales down to 256 px when
    the frame is larger than 384 px, so people down to ~55 px tall are found), ``"off"`` (the
    letterboxed frame only) or an int (smallest tile side in pixels); ``tile_sides``: explicit
    tile levels in pixels instead (``tiles.tile_regions``), ``tile_overlap`` the share of a
    tile its neighbours overlap. ``track_rois``: derive the next frame's ROIs from this frame's
    landmarks (as BlazePose does on video) and spread the detector's regions over
    ``detect_every`` frames (region i runs on the frames k with k ≡ i mod ``detect_every``), so
    that each frame costs a share of a full pass and every place is searched once every
    ``detect_every`` frames; call :meth:`reset` between videos. ``min_score``: detector score
    threshold; ``min_landmark_score`` and ``min_support``: the landmark model's pose flag and
    heatmap support below which a ROI holds no person. ``model_dir``: where the .tflite files
    are (default: the user cache; fetched there on first use).
    """

    def __init__(
        self,
        tiles="auto",
        max_people: int = 8,
        track_rois: bool = True,
        min_score: float = 0.5,
        model_dir: str | Path | None = None,
        detect_every: int = DETECT_EVERY,
        min_support: float = MIN_SUPPORT,
        min_landmark_score: float = MIN_LANDMARK_SCORE,
        tile_sides: tuple[float, ...] | None = None,
        tile_overlap: float = TILE_OVERLAP,
    ):
        if not (tiles in ("auto", "off") or (isinstance(tiles, int) and not isinstance(tiles, bool) and tiles >= 32)):
            raise GloProError(f"tiles must be 'auto', 'off' or a tile side of at least 32 pixels, got {tiles!r}")
        if max_people < 1:
            raise GloProError(f"max_people must be at least 1, got {max_people}")
        if not 0.0 <= min_score <= 1.0:
            raise GloProError(f"min_score must lie in [0, 1], got {min_score}")
        paths = ensure_models(None if model_dir is None else Path(model_dir), log=lambda m: print(m, file=sys.stderr))
        self.detector = _TfliteModel(paths[DETECTOR.name])
        self.landmarker = _TfliteModel(paths[LANDMARKS.name])
        d = self.detector
        self._boxes = d.output(lambda s: s[-1] == 12)
        self._scores = d.output(lambda s: s[-1] == 1 and len(s) == 3)
        m = self.landmarker
        self._lm = m.output(lambda s: len(s) == 2 and s[-1] == 39 * 5)
        self._flag = m.output(lambda s: int(np.prod(s)) == 1)
        self._heatmap = m.output(lambda s: len(s) == 4 and s[-1] == 39)
        self._world = m.output(lambda s: len(s) == 2 and s[-1] == 39 * 3)  # metric 3D landmarks
        self.tiles = tiles
        self.max_people = max_people
        self.track_rois = track_rois
        self.min_score = min_score
        self.detect_every = max(1, int(detect_every))
        self.min_support = float(min_support)
        self.min_landmark_score = float(min_landmark_score)
        self.tile_sides = None if tile_sides is None else tuple(float(t) for t in tile_sides)
        self.tile_overlap = float(tile_overlap)
        self.reset()

    def reset(self) -> None:
        """Forget the tracked ROIs and restart the region schedule (call between videos)."""
        self._tracks: list[tuple[Roi, float]] = []
        self._frame = 0

    def regions(self, width: int, height: int) -> list[tuple[float, float, float]]:
        """The detector's regions for a frame of this size: the frame first, then the tiles."""
        return tile_regions(width, height, self.tiles, overlap=self.tile_overlap, sides=self.tile_sides)

    # -- detector ---------------------------------------------------------------------------
    def _detect_region(self, image: np.ndarray, region) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Detector on one square region (cx, cy, side) -> boxes (N, 4), keypoints (N, 4, 2),
        scores (N,) in image pixels, above ``min_score``."""
        cx, cy, side = region
        s = INPUT_SIZE / side
        half = INPUT_SIZE / 2.0 - 0.5
        M = np.array([[s, 0.0, half - s * cx], [0.0, s, half - s * cy]])
        # letterbox with warpAffine (bilinear, zero border): a plain resize lost detections
        x = cv2.warpAffine(image, M, (INPUT_SIZE, INPUT_SIZE), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        self.detector.run(x.astype(np.float32) * (2.0 / 255.0) - 1.0)
        raw_scores = self.detector.get(self._scores).reshape(-1)
        keep = sigmoid(raw_scores.astype(np.float64)) >= self.min_score  # decode only the anchors that pass
        boxes, kps, scores = decode_detections(self.detector.get(self._boxes)[keep], raw_scores[keep], ANCHORS[keep])
        # normalised input coordinates span the region: continuous [0, 1] -> pixel centres
        origin = np.array([cx, cy]) - side / 2.0
        to_px = lambda p: origin + p * side  # noqa: E731
        return to_px(boxes.reshape(-1, 2, 2)).reshape(-1, 4), to_px(kps), scores

    def detect(self, image_rgb: np.ndarray, share: tuple[int, int] = (0, 1)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Person detector alone over the frame and its tiles, merged by weighted NMS at IoU 0.3;
        ``share`` (j, n): only the regions i with i ≡ j mod n (the schedule of ROI tracking).

        Returns boxes (M, 4) (the detector's box, around the head), keypoints (M, 4, 2) (hip
        centre, full-body scale point, shoulder centre, upper-body scale point) and scores (M,),
        best first.
        """
        image = _as_rgb(image_rgb)
        h, w = image.shape[:2]
        parts = [(np.zeros((0, 4)), np.zeros((0, 4, 2)), np.zeros(0))]
        j, n = share
        for i, (cx, cy, side) in enumerate(self.regions(w, h)):
            if i % n != j % n:
                continue
            b, k, s = self._detect_region(image, (cx, cy, side))
            if i > 0:  # a tile, not the whole frame
                roi_size = 2.0 * ROI_SCALE * np.linalg.norm(k[:, 1] - k[:, 0], axis=-1)
                inside = (np.abs(k[:, 0] - [cx, cy]) <= side / 2).all(-1)
                ok = inside & (roi_size <= MAX_ROI_PER_TILE * side)
                b, k, s = b[ok], k[ok], s[ok]
            parts.append((b, k, s))
        boxes = np.concatenate([p[0] for p in parts])
        kps = np.concatenate([p[1] for p in parts])
        scores = np.concatenate([p[2] for p in parts])
        b, s, k = weighted_nms(boxes, scores, kps, iou_threshold=NMS_IOU)
        return b, k.reshape(-1, 4, 2), s

    # -- landmarks --------------------------------------------------------------------------
    def landmarks(self, image_rgb: np.ndarray, roi: Roi):
        """Landmark model on one ROI -> :class:`landmarks.LandmarkResult` (image pixels)."""
        image = _as_rgb(image_rgb)
        self.landmarker.run(roi.crop(image).astype(np.float32) * (1.0 / 255.0))
        m = self.landmarker
        flag = float(m.get(self._flag).reshape(-1)[0])
        return decode_landmarks(roi, m.get(self._lm), m.get(self._heatmap), flag, m.get(self._world).reshape(-1))

    def __call__(self, image_rgb: np.ndarray) -> list[Detection]:
        """People in one frame (HxWx3 uint8 RGB), best first, at most ``max_people``."""
        image = _as_rgb(image_rgb)
        candidates: list[tuple[Roi, float]] = list(self._tracks) if self.track_rois else []
        share = (self._frame, self.detect_every) if self.track_rois else (0, 1)
        self._frame += 1
        boxes, kps, scores = self.detect(image, share)
        candidates += [(Roi.from_alignment(k[0], k[1]), float(s)) for k, s in zip(kps, scores)]
        found: list[Detection] = []
        for roi, score in candidates:
            if not (np.isfinite(roi.size) and roi.size > 4):
                continue
            r = self.landmarks(image, roi)
            if (
                r.score < self.min_landmark_score
                or r.support < self.min_support
                or not np.isfinite(r.keypoints).all()
                or not np.isfinite(r.kp_cov).all()
            ):
                continue
            xy = r.keypoints[:, :2]
            bbox = np.concatenate([xy.min(0), xy.max(0)])
            found.append(
                Detection(
                    bbox,
                    score,
                    r.keypoints,
                    r.presence,
                    r.kp_cov,
                    landmark_score=r.score,
                    support=r.support,
                    alignment=r.alignment,
                    world=r.world,
                )
            )
        # tracked and fresh ROIs on one person give overlapping landmark boxes: keep the surer one
        found.sort(key=lambda d: -d.landmark_score * d.score)
        kept: list[Detection] = []
        for d in found:
            if any(_same_person(d, k) for k in kept):
                continue
            kept.append(d)
            if len(kept) == self.max_people:
                break
        kept.sort(key=lambda d: -d.score)
        if self.track_rois:
            self._tracks = [(Roi.from_alignment(d.alignment[0], d.alignment[1]), d.score) for d in kept]
        return kept
