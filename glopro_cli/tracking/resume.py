"""What `glopro track --resume` checks before it continues a partial file: the same input files
(by fingerprint, ``io.fingerprints``) and the same resolved configuration."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import GloProError
from ..io.fingerprints import differences

# options that do not change the result (the files are compared by fingerprint instead)
_NOT_RESUMED = ("resume", "overwrite", "weights", "body_model", "detections")


_ROLE_NAMES = {
    "video": "the video",
    "poses": "the poses file",
    "intrinsics": "the intrinsics file",
    "detections": "the detections JSON",
    "weights": "the weights",
    "body_model": "the body model",
}


def _resumable_config(config: dict) -> dict:
    track = {k: v for k, v in config.get("track", {}).items() if k not in _NOT_RESUMED}
    return json.loads(json.dumps({**config, "track": track}))


def check_resumable(attrs, inputs: dict, config: dict, partial: Path) -> None:
    """Refuse to resume a partial file made from other input files or another configuration."""
    hint = "start again without --resume"
    if "inputs" not in attrs:
        raise GloProError(f"the partial file records no input fingerprints (an older glopro made it): {hint}", partial)
    recorded = json.loads(attrs["inputs"])
    diff = [_ROLE_NAMES.get(r, r) for r in differences(recorded, inputs)]
    if diff:
        what = diff[0] if len(diff) == 1 else ", ".join(diff[:-1]) + " and " + diff[-1]
        one = len(diff) == 1
        raise GloProError(
            f"cannot resume: {what} differ{'s' if one else ''} from the one{'' if one else 's'} "
            f"this partial file was made from: {hint}",
            partial,
        )
    old, new = _flat(_resumable_config(json.loads(attrs["config"]))), _flat(_resumable_config(config))
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if keys:
        what = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in keys[:3])
        raise GloProError(f"cannot resume: the configuration differs ({what}): {hint}", partial)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
