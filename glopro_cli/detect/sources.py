"""Box sources behind one interface: ``source(frame_index, image_rgb) -> list[Detection]``.

``BlazePoseSource`` runs the detector (the default), ``DetectionsJsonSource`` replays a
detections JSON, ``ThreeDPWSource`` turns a 3DPW sequence's ``poses2d`` into detections (for
evaluation with ground-truth boxes).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import GloProError
from ..io.threedpw import Sequence3DPW
from ..keypoints import BLAZEPOSE_FROM_OPENPOSE18
from .detection import Detection
from .json_io import read_detections

N_KP = 33

# the others sit on a nearby mapped landmark, with zero visibility and presence (the position
# only keeps them plausible for code that ignores visibility)
NEAREST_MAPPED = {
    1: 2,
    3: 2,
    4: 5,
    6: 5,
    9: 0,
    10: 0,
    17: 15,
    19: 15,
    21: 15,
    18: 16,
    20: 16,
    22: 16,
    29: 27,
    31: 27,
    30: 28,
    32: 28,
}
CONFIDENT = 0.3  # OpenPose confidence from which a keypoint counts
MIN_CONFIDENT = 3  # fewer confident keypoints than this: no box
BOX_PAD = 0.1  # keypoint boxes grow by this share of their larger side on each side (head top, feet)
# ground-truth keypoints: σ = 3 % of the box height (at least 2 px); landmarks without an
# OpenPose counterpart get 5× that
GT_SIGMA_FRACTION = 0.03
UNMAPPED_SIGMA_FACTOR = 5.0


@runtime_checkable
class BoxSource(Protocol):
    def __call__(self, frame_index: int, image_rgb: np.ndarray | None) -> list[Detection]: ...


class BlazePoseSource:
    """The BlazePose detector as a box source; frames must come in order (tracking state),
    going back in time resets the tracked ROIs. Keyword arguments go to ``BlazePose``."""

    def __init__(self, **kwargs):
        from .blazepose import BlazePose

        self.detector = BlazePose(**kwargs)
        self._last = None

    def __call__(self, frame_index: int, image_rgb: np.ndarray) -> list[Detection]:
        if image_rgb is None:
            raise GloProError(f"frame {frame_index}: the detector needs the image")
        if self._last is not None and frame_index <= self._last:
            self.detector.reset()
        self._last = frame_index
        return self.detector(image_rgb)

    def reset(self) -> None:
        """Forget the tracked ROIs (the next frame runs the full detector)."""
        self.detector.reset()


class DetectionsJsonSource:
    """Detections replayed from a detections JSON; frames the file lacks have none."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.header, self.frames = read_detections(self.path)

    def __call__(self, frame_index: int, image_rgb: np.ndarray | None = None) -> list[Detection]:
        return list(self.frames.get(int(frame_index), []))

    def check_video(self, width: int, height: int, n_frames: int) -> None:
        """Refuse a detections file made for another video: its recorded image size, frames
        beyond the video's ``n_frames`` (0: unknown, not checked) and boxes wholly outside the
        image. A box that only overlaps the border is fine (people walk out of view)."""
        w, h = self.header["width"], self.header["height"]
        if (w, h) != (width, height):
            raise GloProError(f"detections are for a {w}x{h} video but this one is {width}x{height}", self.path)
        if n_frames > 0 and self.frames and max(self.frames) >= n_frames:
            k = max(self.frames)
            raise GloProError(
                f"detections for frame {k}, but the video has {n_frames} frames (0..{n_frames - 1})", self.path, f"frame {k}"
            )
        for k in sorted(self.frames):
            for j, d in enumerate(self.frames[k]):
                x0, y0, x1, y1 = d.bbox
                if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
                    raise GloProError(
                        f"bbox {np.round(d.bbox, 1).tolist()} lies wholly outside the {width}x{height} image",
                        self.path,
                        f"frame {k} person {j}",
                    )


def openpose18_to_detection(kp18: np.ndarray, person: int | None = None) -> Detection | None:
    """OpenPose-18 keypoints (3, 18) or (18, 3) (x, y, confidence) -> a Detection, or None when
    fewer than 3 keypoints are confident. Box around the confident keypoints grown by 10 % of
    its larger side on each side; score = mean confidence of the confident keypoints."""
    k = np.asarray(kp18, np.float64)
    k = k.T if k.shape == (3, 18) else k
    if k.shape != (18, 3):
        raise GloProError(f"OpenPose-18 keypoints must have shape (3, 18) or (18, 3), got {k.shape}")
    ok = (k[:, 2] >= CONFIDENT) & np.isfinite(k).all(1)
    if ok.sum() < MIN_CONFIDENT:
        return None
    lo, hi = k[ok, :2].min(0), k[ok, :2].max(0)
    pad = BOX_PAD * float((hi - lo).max())
    bbox = np.concatenate([lo - pad, hi + pad])
    kps = np.zeros((N_KP, 3))
    presence = np.zeros(N_KP)
    sigma = max(2.0, GT_SIGMA_FRACTION * float(bbox[3] - bbox[1]))
    var = np.full(N_KP, (UNMAPPED_SIGMA_FACTOR * sigma) ** 2)
    centre = 0.5 * (bbox[:2] + bbox[2:])
    kps[:, :2] = centre
    for b, o in BLAZEPOSE_FROM_OPENPOSE18.items():
        if ok[o]:
            kps[b] = [k[o, 0], k[o, 1], min(1.0, k[o, 2])]
            presence[b] = 1.0
            var[b] = sigma**2
    for b, near in NEAREST_MAPPED.items():
        if kps[near, 2] > 0:
            kps[b, :2] = kps[near, :2]
    cov = var[:, None, None] * np.eye(2)
    return Detection(bbox=bbox, score=float(k[ok, 2].mean()), keypoints=kps, presence=presence, kp_cov=cov, person=person)


class ThreeDPWSource:
    """Ground-truth boxes from a 3DPW(-format) sequence's ``poses2d`` (P, N, 3, 18).

    Detections come in person order, skipping people with fewer than 3 confident keypoints in
    that frame; each carries its ground-truth index in ``Detection.person``.
    """

    def __init__(self, seq: Sequence3DPW):
        self.seq = seq
        self._row = {int(f): i for i, f in enumerate(seq.img_frame_ids)}

    def __call__(self, frame_index: int, image_rgb: np.ndarray | None = None) -> list[Detection]:
        n = self._row.get(int(frame_index))
        if n is None:
            return []
        out = []
        for p in range(self.seq.poses2d.shape[0]):
            d = openpose18_to_detection(self.seq.poses2d[p, n], person=p)
            if d is not None:
                out.append(d)
        return out


def strongest(dets: list[Detection], max_people: int) -> list[Detection]:
    """At most ``max_people`` detections, the highest-scoring (``--max-people``, for every box
    source)."""
    if len(dets) <= max_people:
        return dets
    return sorted(dets, key=lambda d: -d.score)[:max_people]
