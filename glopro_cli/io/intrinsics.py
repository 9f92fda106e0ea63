"""Camera intrinsics files: JSON ``{"fx","fy","cx","cy","width","height","distortion"?}`` or a
3×3 matrix as text (then the image size comes from the video)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import GloProError
from ..geometry.camera import Intrinsics
from .atomic import atomic_path
from .files import read_text


def read_intrinsics(path: str | Path, image_size: tuple[int, int] | None = None) -> Intrinsics:
    """Read and validate intrinsics; ``image_size`` (W, H) of the video, when known, must match."""
    path = Path(path)
    text = read_text(path, "intrinsics JSON or a 3x3 matrix")
    if text.lstrip().startswith("{"):
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as e:
            raise GloProError("not valid JSON", path, f"line {e.lineno}") from None
        keys = ("fx", "fy", "cx", "cy", "width", "height")
        if not isinstance(obj, dict):
            raise GloProError(f"expected a JSON object with {', '.join(keys)}", path)
        _refuse_unknown_keys(obj, (*keys, "distortion"), path)
        missing = [k for k in keys if k not in obj]
        if missing:
            raise GloProError(f"missing keys {', '.join(missing)} (expected {', '.join(keys)})", path)
        vals = {}
        for k in keys:
            v = obj[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GloProError(f"'{k}' must be a finite number", path)
            vals[k] = v
        if vals["width"] != int(vals["width"]) or vals["height"] != int(vals["height"]):
            raise GloProError("'width' and 'height' must be whole numbers of pixels", path)
        dist = obj.get("distortion") or []
        if not isinstance(dist, list) or not all(isinstance(d, (int, float)) and math.isfinite(d) for d in dist):
            raise GloProError("'distortion' must be a list of numbers [k1, k2, p1, p2, k3]", path)
        K = Intrinsics(
            float(vals["fx"]),
            float(vals["fy"]),
            float(vals["cx"]),
            float(vals["cy"]),
            int(vals["width"]),
            int(vals["height"]),
            tuple(float(d) for d in dist),
        )
    else:
        try:
            M = np.array(
                [
                    [float(x) for x in line.replace(",", " ").split()]
                    for line in text.splitlines()
                    if line.strip() and not line.lstrip().startswith("#")
                ]
            )
        except ValueError:
            raise GloProError("expected a 3x3 matrix of numbers or a JSON object", path) from None
        if M.shape != (3, 3) or not np.isfinite(M).all():
            raise GloProError(f"expected a 3x3 matrix, got shape {M.shape}", path)
        if not np.allclose(M[2], [0, 0, 1]) or M[0, 1] != 0 or M[1, 0] != 0:
            raise GloProError("a pinhole matrix has rows [fx 0 cx], [0 fy cy], [0 0 1]", path)
        if image_size is None:
            raise GloProError("a 3x3 matrix needs the image size from the video", path)
        K = Intrinsics(M[0, 0], M[1, 1], M[0, 2], M[1, 2], int(image_size[0]), int(image_size[1]))
    problems = K.problems()
    if problems:
        raise GloProError(problems[0], path)
    if image_size is not None and (K.width, K.height) != tuple(image_size):
        raise GloProError(f"intrinsics are for {K.width}x{K.height} but the video is {image_size[0]}x{image_size[1]}", path)
    return K


def _refuse_unknown_keys(obj: dict, known: tuple[str, ...], path: Path) -> None:
    """A misspelt key (``distorsion``) would otherwise be ignored without a word."""
    import difflib

    for k in obj:
        if k not in known:
            close = difflib.get_close_matches(str(k), known, n=1)
            hint = f"did you mean '{close[0]}'?" if close else f"expected only {', '.join(known)}"
            raise GloProError(f"unknown key {str(k)!r}: {hint}", path)


def intrinsics_to_dict(K: Intrinsics) -> dict:
    d = {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width, "height": K.height}
    if K.distortion:
        d["distortion"] = list(K.distortion)
    return d


def write_intrinsics(path: str | Path, K: Intrinsics) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(intrinsics_to_dict(K), indent=2) + "\n")
