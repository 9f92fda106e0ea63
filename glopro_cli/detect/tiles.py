"""Where the short-range BlazePose detector looks: the whole frame plus overlapping square tiles
at several scales (DESIGN §2: on a 768×576 street scene the letterboxed frame found none of
seven people 60–100 px tall, 192 px tiles found six).

A region is a square ``(cx, cy, side)`` in image pixels (OpenCV convention, pixel centres at
integers); it is letterboxed into the 224×224 detector input with a zero border where it leaves
the image.
"""

from __future__ import annotations

import math

import numpy as np

# smallest tile side. The detector finds people whose ROI (≈ 1.25 × their height) spans
# 0.27-0.66 of its input (measured on rendered wide shots), so 256 px tiles reach people of
# ~60-130 px and halving levels above them leave no gap in between.
MIN_TILE = 256
TILE_OVERLAP = 0.5  # neighbouring tiles share half their side, so a person up to side/2 tall fits in one


def _axis_centres(length: int, side: float, overlap: float) -> np.ndarray:
    """Tile centres along one axis: tiles of ``side`` covering [0, length) with at least
    ``overlap`` · side shared between neighbours, spread evenly."""
    if side >= length:
        return np.array([(length - 1) / 2.0])
    step = side * (1.0 - overlap)
    n = int(math.ceil((length - side) / step)) + 1
    first, last = side / 2.0 - 0.5, length - side / 2.0 - 0.5
    return np.linspace(first, last, n)


def tile_regions(
    width: int,
    height: int,
    tiles="auto",
    min_tile: int = MIN_TILE,
    overlap: float = TILE_OVERLAP,
    sides: tuple[float, ...] | None = None,
) -> list[tuple[float, float, float]]:
    """Detector regions ``(cx, cy, side)`` for a ``width``×``height`` frame.

    ``tiles``: ``"off"`` the letterboxed frame only; ``"auto"`` the frame plus a pyramid of tile
    levels whose sides halve from the frame's long side down to ``min_tile`` (frames up to
    1.5 × ``min_tile`` get no tiles: the frame itself is that small); an int N: the same pyramid
    down to tiles of N pixels. ``sides``: these tile levels instead of the pyramid (pixels;
    levels not smaller than the frame are left out). Coarse levels come first.
    """
    long_side = max(width, height)
    regions = [((width - 1) / 2.0, (height - 1) / 2.0, float(long_side))]
    if tiles == "off":
        return regions
    if sides is not None:
        sides = sorted((float(s) for s in sides if s < long_side), reverse=True)
    else:
        sides = _pyramid(long_side, float(min_tile if tiles == "auto" else int(tiles)))
    for s in sides:
        for cy in _axis_centres(height, s, overlap):
            for cx in _axis_centres(width, s, overlap):
                regions.append((float(cx), float(cy), float(s)))
    return regions


def _pyramid(long_side: int, smallest: float) -> list[float]:
    """Tile sides halving from ``long_side`` / 2 down to ``smallest``."""
    side = long_side / 2.0
    sides = []
    while side > smallest * 1.25:
        sides.append(side)
        side /= 2.0
    if long_side > smallest * 1.5:
        sides.append(smallest)  # always end at the smallest tile so small people get their scale
    return sides
