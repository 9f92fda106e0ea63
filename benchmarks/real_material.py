"""Real photographs to measure the detector on, fetched at benchmark time and never committed.

- ``astronaut``: scikit-image's ``skimage.data.astronaut()`` (installed with scikit-image);
- ``bus`` (4 people) and ``zidane`` (2 people): ``ultralytics/assets/*.jpg`` inside the PyPI
  wheel ``ultralytics==8.4.190``, downloaded once with ``pip download --no-deps`` and cached as
  plain JPEGs under ``<cache>/bench/photos`` (``GLOPRO_CACHE`` moves the cache; the wheel is
  deleted after extraction).

The people in them, with boxes drawn by eye, are in ``data/real_people.json`` beside this file.

    python benchmarks/real_material.py            # fetch (if needed) and list what is cached
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import cv2
import numpy as np

from glopro_cli.paths import cache_dir

ULTRALYTICS = "ultralytics==8.4.190"
WHEEL_ASSETS = {"bus": "ultralytics/assets/bus.jpg", "zidane": "ultralytics/assets/zidane.jpg"}
ANNOTATIONS = Path(__file__).resolve().parent / "data" / "real_people.json"


def bench_cache() -> Path:
    """``<glopro cache>/bench``: fetched photos and the clips made from them."""
    return cache_dir() / "bench"


def _fetch_wheel_assets(dest: Path) -> None:
    """Download the ultralytics wheel into a temporary folder and extract the two photos."""
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "pip", "download", ULTRALYTICS, "--no-deps", "--only-binary=:all:", "-d", tmp, "-q"]
        subprocess.run(cmd, check=True)
        wheel = next(Path(tmp).glob("ultralytics-*.whl"))
        with zipfile.ZipFile(wheel) as z:
            for name, member in WHEEL_ASSETS.items():
                (dest / f"{name}.jpg").write_bytes(z.read(member))


def load_photos(cache: Path | None = None) -> dict[str, np.ndarray]:
    """name -> RGB uint8 image for every annotated photo (fetching the wheel's on first use)."""
    from skimage import data

    folder = (cache or bench_cache()) / "photos"
    if not all((folder / f"{n}.jpg").is_file() for n in WHEEL_ASSETS):
        print(f"fetching {ULTRALYTICS} (photos only) into {folder}", file=sys.stderr)
        _fetch_wheel_assets(folder)
    photos = {"astronaut": data.astronaut()}
    for name in WHEEL_ASSETS:
        bgr = cv2.imread(str(folder / f"{name}.jpg"), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RuntimeError(f"cannot read {folder / name}.jpg (delete it to fetch again)")
        photos[name] = np.ascontiguousarray(bgr[..., ::-1])
    return photos


def load_annotations() -> dict:
    """The by-eye boxes: ``{"images": {name: {"size", "people": [{"box", "partial"}], "objects"}}}``,
    checked against the photos' sizes by :func:`check_annotations`."""
    return json.loads(ANNOTATIONS.read_text())


def check_annotations(photos: dict[str, np.ndarray], ann: dict) -> None:
    for name, a in ann["images"].items():
        h, w = photos[name].shape[:2]
        if [w, h] != a["size"]:
            raise RuntimeError(f"{name}: annotated for {a['size']} but the photo is {w}x{h}")
        for p in a["people"] + a["objects"]:
            x0, y0, x1, y1 = p["box"]
            if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
                raise RuntimeError(f"{name}: box {p['box']} outside the {w}x{h} photo")


def main() -> None:
    photos = load_photos()
    ann = load_annotations()
    check_annotations(photos, ann)
    for name, img in photos.items():
        a = ann["images"][name]
        full = sum(not p["partial"] for p in a["people"])
        print(f"{name:10s} {img.shape[1]}x{img.shape[0]}  people {len(a['people'])} ({full} whole)  objects {len(a['objects'])}")


if __name__ == "__main__":
    main()
