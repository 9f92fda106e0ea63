"""The options several commands share, validated in one place: fixed sets as Enums (Typer
shows and checks their values), free-form values (tiles, device) through one parser each."""

from __future__ import annotations

from enum import StrEnum

from .errors import GloProError


class ImageModel(StrEnum):
    lift = "lift"  # 2D keypoints with covariances -> ξ_I
    hmr = "hmr"  # RGB crops -> ξ_I


class EvalVariant(StrEnum):
    full = "full"
    no_world = "no-world"
    no_cov = "no-cov"
    all = "all"  # every variant and the box baseline


class Dataset(StrEnum):
    synth = "synth"
    threedpw = "3dpw"


class Boxes(StrEnum):
    gt = "gt"  # each GT person localised from poses2d, landmarks measured by BlazePose
    detector = "detector"  # the full pipeline: detector + tracker


class Stage(StrEnum):
    image = "image"
    motion = "motion"
    fusion = "fusion"
    end2end = "end2end"
    calibrate = "calibrate"  # variance calibration of `init` on the validation split


class Prepare(StrEnum):
    landmarks = "landmarks"
    detector = "detector"
    gt = "gt"
    crops = "crops"


class Camera(StrEnum):
    static = "static"
    follow = "follow"
    orbit = "orbit"
    handheld = "handheld"
    mixed = "mixed"


class Frame(StrEnum):
    camera = "camera"
    world = "world"


def parse_tiles(value: str | int) -> str | int:
    """``auto`` | ``off`` | a tile side in pixels (>= 32) -> the ``BlazePose(tiles=...)`` value."""
    if isinstance(value, int):
        return value
    v = str(value).strip().lower()
    if v in ("auto", "off"):
        return v
    try:
        n = int(v)
    except ValueError:
        raise GloProError(f"--tiles must be auto, off or a tile side in pixels, got {value!r}") from None
    if n < 32:
        raise GloProError(f"--tiles must be at least 32 pixels, got {n}")
    return n


# `track` and `eval`'s floor: estimated from the tracked people (weights/README.md, "--ground auto")
DEFAULT_GROUND = "auto"


def parse_ground(value: str):
    """``auto`` | ``off`` | ``up:AXIS`` (the world frame is gravity-aligned with AXIS up: x, y,
    z, -x, -y, -z or a,b,c; the floor's height is estimated) | ``a,b,c,d`` (the plane a x + b y
    + c z + d = 0 in the trajectory's world frame, normal up) -> the ``TrackerConfig.ground``
    value."""
    v = str(value).strip().lower()
    if v in ("auto", "off"):
        return v
    from .models.ground import parse_plane, parse_up

    if v.startswith("up:"):
        return parse_up(v[3:])
    return parse_plane(v)


def check_device(device: str) -> str:
    """Refuse a device this machine does not have, before anything is loaded onto it."""
    import torch

    kind, _, index = device.partition(":")
    if kind not in ("cpu", "cuda") or (index and not index.isdigit()):
        raise GloProError(f"--device {device!r}: expected cpu, cuda or cuda:N")
    if kind == "cuda" and not torch.cuda.is_available():
        raise GloProError(
            f"--device {device}: there is no CUDA device on this machine (torch {torch.__version__}); use --device cpu"
        )
    if kind == "cuda" and index and int(index) >= torch.cuda.device_count():
        raise GloProError(f"--device {device}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return device
