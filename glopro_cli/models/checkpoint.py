"""GloPro checkpoints: the state dict and the resolved config as JSON, loadable with
``torch.load(weights_only=True)``; shipped weights in fp16; image-model variants that share one
motion model and fusion; the variance calibration of the emitted posteriors (identity when a
checkpoint has none)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import torch

from ..errors import GloProError
from ..options import check_device
from .calibration import VarianceCalibration
from .glopro import GloPro, GloProConfig

CHECKPOINT_FORMAT = "glopro-checkpoint"
SHARED_PARTS = ("motion_model.", "fusion.")  # what image-model variants share


def save_checkpoint(
    path: str | Path, model: GloPro, extra: dict | None = None, half: bool = False, share_from: str | Path | None = None
) -> None:
    """State dict + the resolved config as JSON (loadable with ``weights_only=True``);
    ``half`` stores floating-point tensors as fp16 (shipped weights; loading makes them fp32).
    ``share_from``: a checkpoint in the same folder whose motion model and fusion this one uses
    (they act on Gaussians, so both image models share them); they are then not stored here,
    only that file's name and sha256."""
    from ..io.atomic import atomic_path
    from ..paths import sha256_of

    sd = model.state_dict()
    shared = None
    if share_from is not None:
        share_from = Path(share_from)
        shared = {"file": share_from.name, "sha256": sha256_of(share_from), "prefixes": list(SHARED_PARTS)}
        sd = {k: v for k, v in sd.items() if not k.startswith(SHARED_PARTS)}
    if half:
        sd = {k: v.half() if v.is_floating_point() else v for k, v in sd.items()}
    blob = {
        "format": CHECKPOINT_FORMAT,
        "config": json.dumps(model.cfg.to_dict()),
        "shared": json.dumps(shared),
        "state_dict": sd,
        "extra": json.dumps(extra or {}),
        "calibration": json.dumps(model.calibration.to_dict()),
        "ground_calibrations": json.dumps({k: c.to_dict() for k, c in model.ground_calibrations.items()}),
    }
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)


def _ground_maps(blob: dict) -> dict:
    """A checkpoint's per-``--ground``-mode maps as dicts by mode (none before they existed)."""
    return json.loads(blob.get("ground_calibrations", "null") or "null") or {}


def write_calibration(src: str | Path, dst: str | Path, calibration: VarianceCalibration, mode: str = "auto") -> None:
    """``src`` written to ``dst`` with ``calibration`` in place of its own map for the ground
    ``mode`` (``models.ground.GROUND_MODES``; "auto", the default ground's, is the checkpoint's
    main map), everything else as it is (the other modes' maps, weights, fp16, the shared-parts
    reference: a sharing checkpoint needs its partner beside ``dst`` too)."""
    from ..io.atomic import atomic_path
    from .ground import GROUND_MODES

    if mode not in GROUND_MODES:
        raise GloProError(f"no ground mode '{mode}' (expected one of {', '.join(GROUND_MODES)})")
    load_checkpoint(src)  # a loadable GloPro checkpoint, or the reason why not
    blob = torch.load(Path(src), map_location="cpu", weights_only=True)
    if mode == "auto":
        blob["calibration"] = json.dumps(calibration.to_dict())
    else:
        maps = _ground_maps(blob)
        maps[mode] = calibration.to_dict()
        blob["ground_calibrations"] = json.dumps(maps)
    with atomic_path(Path(dst)) as tmp:
        torch.save(blob, tmp)


def load_checkpoint(path: str | Path, map_location="cpu") -> tuple[GloPro, dict]:
    from ..paths import sha256_of

    path = Path(path)
    if not path.is_file():
        raise GloProError("checkpoint not found", path)
    check_device(str(map_location))  # before torch.load blames the file for a missing GPU
    try:
        blob = torch.load(path, map_location=map_location, weights_only=True)
        if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a GloPro checkpoint")
        cfg = GloProConfig.from_dict(json.loads(blob["config"]))
        model = GloPro(cfg)
        sd = {k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
        shared = json.loads(blob.get("shared", "null") or "null")
        if shared:
            src = path.parent / shared["file"]
            if not src.is_file() or sha256_of(src) != shared["sha256"]:
                raise ValueError(
                    f"needs {shared['file']} (sha256 {shared['sha256'][:12]}…) beside it for its motion model and fusion"
                )
            other = torch.load(src, map_location=map_location, weights_only=True)["state_dict"]
            sd.update({k: v.float() if v.is_floating_point() else v for k, v in other.items() if k.startswith(SHARED_PARTS)})
        model.load_state_dict(sd)
        model.calibration = VarianceCalibration.from_dict(json.loads(blob.get("calibration", "null") or "null"))
        model.ground_calibrations = {k: VarianceCalibration.from_dict(d) for k, d in _ground_maps(blob).items()}
    except GloProError:
        raise
    except pickle.UnpicklingError:
        # torch's message for a disallowed global spans lines and advises weights_only=False:
        # never do that with a file from elsewhere
        raise GloProError(
            "not a GloPro checkpoint: it holds Python objects other than tensors, which are not loaded", path
        ) from None
    except Exception as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise GloProError(f"not a loadable GloPro checkpoint ({type(e).__name__}: {first})", path) from None
    return model, json.loads(blob.get("extra", "{}"))
