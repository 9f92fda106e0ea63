"""BVH export: one skeleton animation per track (``track<id>.bvh``), lengths in metres, angles
in degrees, one frame per video frame at the file's frame rate.

Encoding. The hierarchy is the body model's 24-joint tree; each OFFSET is the joint's rest
position relative to its parent for the track's median β (the root's OFFSET is 0). β is
estimated per frame, and a BVH skeleton has one set of offsets, which would move the joints by
up to several cm (measured on the demo: 29 cm on a track whose shape converges late). So every
joint carries position channels too, holding that frame's own offset from its parent (the
root's: the pelvis in the chosen frame): as Blender's importer reads them, a joint's position
channels are its whole translation from its parent, replacing OFFSET. Rotations are the
parent-relative rotations θ (the root's: q_CH or q_WH) as ``Zrotation Yrotation Xrotation``,
i.e. R = Rz · Ry · Rx, intrinsic. The ``Frame Time:`` line states this after its value
(Blender's and three.js's readers take the third token and ignore the rest).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..body.joints import N_SMPL_JOINTS
from ..body.model import BodyModel
from ..errors import GloProError
from .animation import Animation, contiguous_parts, track_animation
from .atomic import atomic_path
from .tracks_codec import decode_file

ROTATION_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")  # R = Rz Ry Rx
EULER = "ZYX"  # roma's intrinsic convention for the same product


def euler_degrees(q: np.ndarray) -> np.ndarray:
    """xyzw quaternions (..., 4) -> (..., 3) intrinsic Z, Y, X angles in degrees."""
    import roma  # here, not at the top: its import loads torch._dynamo (~1.4 s), which no other command needs

    R = roma.unitquat_to_rotmat(torch.as_tensor(q, dtype=torch.float64))
    return roma.rotmat_to_euler(EULER, R, degrees=True).numpy()


def _hierarchy(anim: Animation, rest: np.ndarray) -> tuple[list[str], list[int]]:
    """The HIERARCHY lines and the joints in the file's (depth-first) order, which is the order
    of the motion's channels."""
    children = {j: [k for k in range(N_SMPL_JOINTS) if anim.parents[k] == j] for j in range(N_SMPL_JOINTS)}
    chans = "CHANNELS 6 Xposition Yposition Zposition " + " ".join(ROTATION_CHANNELS)
    lines: list[str] = []
    order: list[int] = []

    def node(j: int, depth: int) -> None:
        order.append(j)
        pad = "  " * depth
        off = np.zeros(3) if j == 0 else rest[j]
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {anim.names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        lines.append(f"{pad}  {chans}")
        for k in children[j]:
            node(k, depth + 1)
        if not children[j]:  # an end site 5 cm along the bone, for viewers that draw bones
            d = rest[j] / max(np.linalg.norm(rest[j]), 1e-9) * 0.05
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET {d[0]:.6f} {d[1]:.6f} {d[2]:.6f}", pad + "  }"])
        lines.append(pad + "}")

    node(0, 0)
    return lines, order


def bvh_text(anim: Animation, fps: float, frame: str) -> str:
    """The BVH file of one animation (see the module docstring for the encoding)."""
    med = np.median(anim.betas, 0)
    idx = int(np.argmin(np.abs(anim.betas - med).sum(1)))  # offsets of the row nearest the median β
    rest = anim.offsets[idx]
    pos = anim.offsets.copy()
    pos[:, 0] = anim.root_position  # the root's translation is the pelvis itself
    rot = euler_degrees(anim.local)  # (T,24,3)
    hierarchy, order = _hierarchy(anim, rest)
    motion = np.concatenate([pos, rot], -1)[:, order].reshape(len(anim.frame_index), -1)
    lines = [
        "HIERARCHY",
        *hierarchy,
        "MOTION",
        f"Frames: {len(motion)}",
        f"Frame Time: {1.0 / fps:.9f} s; lengths in metres, angles in degrees, {frame} frame; "
        f"position channels replace OFFSET; frame 1 is video frame {int(anim.frame_index[0])} "
        f"at t = {anim.times[0]:.6f} s",
    ]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in motion]
    return "\n".join(lines) + "\n"


def export_bvh(data: dict, body: BodyModel, out_dir: Path, frame: str = "world") -> int:
    """``track<id>.bvh`` per track (per run of consecutive frames: ``animation.contiguous_parts``)
    into ``out_dir``; returns the number of files."""
    fps = float(data["attrs"].get("fps") or 0)
    if not np.isfinite(fps) or fps <= 0:
        raise GloProError("the tracks file states no frame rate (attrs fps)")
    texts = {}
    for tid, track in decode_file(data).items():
        for name, tr in contiguous_parts(tid, track):
            texts[name] = bvh_text(track_animation(body, tr, data["frames"]["timestamp"], frame), fps, frame)
    if not texts:
        raise GloProError("nothing to export: the tracks file has no tracks")
    for name, text in texts.items():
        with atomic_path(out_dir / f"{name}.bvh", suffix=".part.bvh") as tmp:
            tmp.write_text(text)
    return len(texts)
