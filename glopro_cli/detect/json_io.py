"""The detections JSON: per-frame person boxes and 2D keypoints, written by `glopro detect` and
read back as a box source.

Schema (version 1)::

    {"format": "glopro-detections", "version": 1,
     "video": "clip.mp4", "width": W, "height": H,          # video optional; W, H pixels
     "frames": [                                           # frames absent = not processed
       {"frame": k,                                        # 0-based frame index
        "persons": [
          {"bbox": [x0, y0, x1, y1],                       # pixels, x0 <= x1, y0 <= y1
           "score": s,                                     # in [0, 1]
           "keypoints": [[x, y, v], ... 33],               # optional; BlazePose order, v in [0, 1]
           "presence": [p, ... 33],                        # optional; in [0, 1]
           "kp_cov": [[[a, b], [b, c]], ... 33],           # optional; pixel², symmetric PD
           "world": [[x, y, z], ... 33]}]}]}               # optional; metres, hip-centred

Missing keypoints mean "box only": all 33 get visibility 0 at the box centre. Missing presence
copies the visibilities; a missing covariance is :func:`default_kp_cov` of the box. ``world``
holds the landmark model's metric 3D landmarks (relative to the hip centre, in the image's axes:
x right, y down, z away from the camera); without it the lift model reads the 2D landmarks only.
Pixel coordinates follow OpenCV (pixel centres at integers).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import GloProError
from ..io.atomic import atomic_path
from ..io.files import read_text
from .detection import Detection

FORMAT = "glopro-detections"
VERSION = 1
N_KP = 33
# without the detector's heatmaps a keypoint is known to about a tenth of the person's height
DEFAULT_COV_FRACTION = 0.1


def default_kp_cov(bbox: np.ndarray, n: int = N_KP, fraction: float = DEFAULT_COV_FRACTION) -> np.ndarray:
    """Isotropic covariances (n, 2, 2) px² with a standard deviation of ``fraction`` of the box
    height (at least 2 px), for keypoints that come without one."""
    sigma = max(2.0, fraction * float(bbox[3] - bbox[1]))
    return np.broadcast_to(np.eye(2) * sigma**2, (n, 2, 2)).copy()


def detection_to_json(d: Detection) -> dict:
    """One person as a JSON object (floats rounded to what pixels warrant)."""
    r = lambda a, k=2: np.round(np.asarray(a, np.float64), k).tolist()  # noqa: E731
    return {
        "bbox": r(d.bbox),
        "score": round(float(d.score), 4),
        "keypoints": r(d.keypoints, 3),
        "presence": r(d.presence, 3),
        "kp_cov": r(d.kp_cov, 3),
        **({} if d.world is None else {"world": r(d.world, 4)}),
    }


def write_detections(
    path: str | Path, frames: dict[int, list[Detection]], width: int, height: int, video: str | None = None
) -> None:
    """Write ``{frame index: detections}`` atomically (a temporary file renamed when complete)."""
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "video": video,
        "width": int(width),
        "height": int(height),
        "frames": [{"frame": int(k), "persons": [detection_to_json(d) for d in frames[k]]} for k in sorted(frames)],
    }
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(doc, f, separators=(",", ":"))
            f.write("\n")


def _array(value, shape: tuple, what: str, path: Path, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise GloProError(f"'{what}' must be numbers of shape {list(shape)}", path, where) from None
    if a.shape != shape:
        raise GloProError(f"'{what}' has shape {list(a.shape)}, expected {list(shape)}", path, where)
    if not np.isfinite(a).all():
        raise GloProError(f"'{what}' holds NaN or infinity", path, where)
    return a


def _person(p, path: Path, where: str) -> Detection:
    if not isinstance(p, dict):
        raise GloProError("a person must be an object with at least 'bbox'", path, where)
    if "bbox" not in p:
        raise GloProError("person lacks 'bbox' [x0, y0, x1, y1]", path, where)
    bbox = _array(p["bbox"], (4,), "bbox", path, where)
    if bbox[2] < bbox[0] or bbox[3] < bbox[1]:
        raise GloProError(f"bbox {bbox.tolist()} must have x0 <= x1 and y0 <= y1", path, where)
    score = p.get("score", 1.0)
    if isinstance(score, bool) or not isinstance(score, (int, float)) or not 0.0 <= score <= 1.0:
        raise GloProError(f"'score' must be a number in [0, 1], got {score!r}", path, where)
    if p.get("keypoints") is None:
        kps = np.zeros((N_KP, 3))
        kps[:, :2] = 0.5 * (bbox[:2] + bbox[2:])
    else:
        kps = _array(p["keypoints"], (N_KP, 3), "keypoints", path, where)
        if ((kps[:, 2] < 0) | (kps[:, 2] > 1)).any():
            raise GloProError("keypoint visibilities must lie in [0, 1]", path, where)
    if p.get("presence") is None:
        presence = kps[:, 2].copy()
    else:
        presence = _array(p["presence"], (N_KP,), "presence", path, where)
        if ((presence < 0) | (presence > 1)).any():
            raise GloProError("presence values must lie in [0, 1]", path, where)
    if p.get("kp_cov") is None:
        cov = default_kp_cov(bbox)
    else:
        cov = _array(p["kp_cov"], (N_KP, 2, 2), "kp_cov", path, where)
        a, b, b2, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 0], cov[:, 1, 1]
        if not (np.allclose(b, b2, rtol=1e-6, atol=1e-6) and (a > 0).all() and (a * c - b * b > 0).all()):
            raise GloProError("every kp_cov must be a symmetric positive-definite 2x2 matrix", path, where)
    world = None if p.get("world") is None else _array(p["world"], (N_KP, 3), "world", path, where)
    return Detection(bbox=bbox, score=float(score), keypoints=kps, presence=presence, kp_cov=cov, world=world)


def read_detections(path: str | Path) -> tuple[dict, dict[int, list[Detection]]]:
    """Read and validate a detections JSON -> (header {video, width, height}, {frame: detections})."""
    path = Path(path)
    text = read_text(path, "a detections JSON")
    try:
        doc = json.loads(text, parse_constant=lambda c: math.nan)
    except json.JSONDecodeError as e:
        raise GloProError(f"not valid JSON ({e.msg})", path, f"line {e.lineno}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise GloProError(f'not a detections file (expected "format": "{FORMAT}")', path)
    if doc.get("version") != VERSION:
        raise GloProError(f"unsupported version {doc.get('version')!r} (this reader knows {VERSION})", path)
    for key in ("width", "height"):
        v = doc.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise GloProError(f"'{key}' must be a positive integer, got {v!r}", path)
    frames = doc.get("frames")
    if not isinstance(frames, list):
        raise GloProError("'frames' must be a list", path)
    out: dict[int, list[Detection]] = {}
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or isinstance(fr.get("frame"), bool) or not isinstance(fr.get("frame"), int):
            raise GloProError("each frame needs an integer 'frame' index", path, f"frames[{i}]")
        k = fr["frame"]
        if k < 0:
            raise GloProError(f"frame index {k} is negative", path, f"frame {k}")
        if k in out:
            raise GloProError(f"frame {k} appears twice", path, f"frame {k}")
        persons = fr.get("persons", [])
        if not isinstance(persons, list):
            raise GloProError("'persons' must be a list", path, f"frame {k}")
        out[k] = [_person(p, path, f"frame {k} person {j}") for j, p in enumerate(persons)]
    header = {"video": doc.get("video"), "width": doc["width"], "height": doc["height"]}
    return header, out
