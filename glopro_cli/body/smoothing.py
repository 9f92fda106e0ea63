"""A steadier body orientation on the emitted means (beyond the paper).

The image model reads the root orientation afresh in every frame, and the learned filter passes
most of that frame-to-frame noise through: the whole body turns about its pelvis by a degree or
two from one frame to the next, and a foot a metre below the pelvis moves with it. On
validation sequences (val_000-023, the tracker without the foot lock) the true root orientation
in place of the emitted one takes foot sliding from 35.7 to 32.0 mm/frame with the emitted
position, and from 28.4 to 23.5 with the true position (weights/README.md).

People turn smoothly in the world, so the emitted orientation is filtered there, causally: per
track, ``q_W ← q_W ⊞ α (q ⊟ q_W)`` (a step ``alpha`` of the way along the geodesic from the
last output to this frame's mean, both in W), then moved back into the frame's camera. It
changes only the emitted mean's root orientation: PA-MPJPE (aligned per frame) does not see it,
the position, posture, shape, every variance and the filter's own memory stay as they were.
While the person is unseen the last written orientation is kept; a frame without a camera pose
restarts it. ``glopro track --no-smooth-orientation`` turns it off.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..geometry.rotations import quat_boxminus, quat_boxplus, quat_conj, quat_product, rotmat_to_quat
from .state import BodyState


@dataclass
class OrientationSmoothingConfig:
    enabled: bool = True
    # the step towards each new frame's orientation (1: none; the lag is about (1 − α)/α
    # frames). Validation (val_000-023 offline, with the foot lock; foot sliding / G-Accel /
    # G-MPJPE, a mean over tracks): off 31.7 / 32.8 / 321.9; 0.5 -> 30.2 / 29.6 / 321.9;
    # 0.3 -> 29.5 / 28.5 / 322.0; 0.2 -> 29.2 / 28.1 / 322.7
    alpha: float = 0.3


@dataclass
class OrientationSmoother:
    """One track's smoother; :meth:`apply` to each emitted mean in frame order."""

    cfg: OrientationSmoothingConfig = field(default_factory=OrientationSmoothingConfig)
    q_W: np.ndarray | None = None  # (4,) xyzw: the last emitted root orientation in W

    def apply(self, state: BodyState, T_WC: np.ndarray, observed: bool = True) -> BodyState:
        """The mean ``state`` (batch 1, camera frame of ``T_WC`` (4,4)) with its root
        orientation filtered in W. A frame the person is not ``observed`` in keeps the last
        written orientation (the filter holds it through a gap, and the written one stays the
        last written, as the foot lock keeps the legs')."""
        if not self.cfg.enabled:
            return state
        if not np.isfinite(T_WC).all() or not bool(torch.isfinite(state.q_CH).all()):
            self.q_W = None
            return state
        q_WC = rotmat_to_quat(torch.as_tensor(np.asarray(T_WC[:3, :3], np.float64)))
        q = quat_product(q_WC, state.q_CH[0].detach().double())
        if self.q_W is not None:
            last = torch.as_tensor(self.q_W)
            q = quat_boxplus(last, self.cfg.alpha * quat_boxminus(q, last)) if observed else last
        self.q_W = q.numpy()
        q_CH = quat_product(quat_conj(q_WC), q).to(state.q_CH.dtype)[None]
        return BodyState(state.betas, state.theta, state.r_CH, q_CH)

    def state_dict(self) -> dict:
        return {"q_W": None if self.q_W is None else self.q_W.tolist()}

    def load_state_dict(self, d: dict) -> None:
        q = d.get("q_W")
        self.q_W = None if q is None else np.asarray(q, np.float64)
