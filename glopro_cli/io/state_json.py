"""Body states as JSON: ``{"betas": [10], "body_pose": [23][4] xyzw, "global_orient": [4] xyzw,
"transl": [3]}`` where ``transl`` is r_CH (the pelvis in camera coordinates, metres)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from ..body.state import BodyState
from ..errors import GloProError

UNIT_TOL = 1e-3


def _numbers(value, shape: tuple[int, ...], key: str, path: Path) -> list:
    flat: list[float] = []

    def walk(v, dims, where):
        if not dims:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GloProError(f"'{key}{where}' must be a finite number", path)
            flat.append(float(v))
            return
        if not isinstance(v, list) or len(v) != dims[0]:
            raise GloProError(f"'{key}{where}' must be a list of {dims[0]}", path)
        for i, item in enumerate(v):
            walk(item, dims[1:], f"{where}[{i}]")

    walk(value, shape, "")
    return flat


def _unit(q: torch.Tensor, key: str, path: Path) -> torch.Tensor:
    n = q.norm(dim=-1)
    bad = (n - 1).abs() > UNIT_TOL
    if bad.any():
        i = int(bad.nonzero()[0][0]) if q.dim() > 1 else None
        where = "" if i is None else f"[{i}]"
        norm = float(n[i] if i is not None else n)
        raise GloProError(f"'{key}{where}' is not a unit quaternion xyzw (norm {norm:.4f})", path)
    return q / n[..., None]


def read_state_json(path: str | Path) -> BodyState:
    """Read one body state; raises GloProError naming the key that is wrong."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as e:
        raise GloProError(f"cannot read state file: {e.strerror}", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        where = f"line {e.lineno}" if isinstance(e, json.JSONDecodeError) else None
        raise GloProError("not valid JSON", path, where) from None
    if not isinstance(obj, dict):
        raise GloProError("a state file holds one JSON object", path)
    shapes = {"betas": (10,), "body_pose": (23, 4), "global_orient": (4,), "transl": (3,)}
    missing = [k for k in shapes if k not in obj]
    if missing:
        raise GloProError(f"missing keys {', '.join(missing)} (expected {', '.join(shapes)})", path)
    t = {k: torch.tensor(_numbers(obj[k], s, k, path), dtype=torch.float64).reshape(s) for k, s in shapes.items()}
    return BodyState(
        betas=t["betas"][None],
        theta=_unit(t["body_pose"], "body_pose", path)[None],
        r_CH=t["transl"][None],
        q_CH=_unit(t["global_orient"], "global_orient", path)[None],
    )


def state_to_json(state: BodyState, index: int = 0) -> dict:
    s = state.map(lambda a: a[index].detach().cpu().double())
    return {
        "betas": s.betas.tolist(),
        "body_pose": s.theta.tolist(),
        "global_orient": s.q_CH.tolist(),
        "transl": s.r_CH.tolist(),
    }
