"""The GloPro step: image prior, motion prior and fusion for a batch of tracked persons, plus the
configuration of the paper's variants (full, no-world, no-cov) and checkpoint I/O."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from ..errors import GloProError
from .fusion import Fusion, FusionConfig
from .gaussian import BodyGaussian
from .image import ImageInput, ImageModelConfig, build_image_model
from .motion import MotionModel, MotionModelConfig

VARIANTS = ("full", "no-world", "no-cov")
CHECKPOINT_FORMAT = "glopro-checkpoint"


@dataclass
class GloProConfig:
    variant: str = "full"
    image: ImageModelConfig = field(default_factory=ImageModelConfig)
    motion: MotionModelConfig = field(default_factory=MotionModelConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant '{self.variant}' (expected {', '.join(VARIANTS)})")
        det = self.variant == "no-cov"
        self.image.deterministic = det
        self.motion.deterministic = det
        self.motion.use_world = self.variant != "no-world"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GloProConfig":
        return cls(
            variant=d.get("variant", "full"),
            image=ImageModelConfig(**d.get("image", {})),
            motion=MotionModelConfig(**d.get("motion", {})),
            fusion=FusionConfig(**d.get("fusion", {})),
        )


class GloPro(nn.Module):
    def __init__(self, cfg: GloProConfig | None = None):
        super().__init__()
        self.cfg = cfg or GloProConfig()
        self.image_model = build_image_model(self.cfg.image)
        self.motion_model = MotionModel(self.cfg.motion)
        self.fusion = Fusion(self.cfg.fusion)

    def step(
        self,
        obs: ImageInput | None,
        history: list[BodyGaussian],
        T_WC_hist: torch.Tensor | None,
        T_WC_k: torch.Tensor | None,
    ) -> tuple[BodyGaussian, BodyGaussian | None, BodyGaussian | None]:
        """Posterior ξ_k and the priors (ξ_I, ξ_M) for one batch of persons at frame k.
        ``obs`` None: no detection (motion prior only); empty history: image prior only."""
        xi_I = self.image_model(obs) if obs is not None else None
        xi_M = self.motion_model(history, T_WC_hist, T_WC_k) if history else None
        if xi_I is None and xi_M is not None:
            return motion_only(xi_M, history[-1], T_WC_hist[:, -1], T_WC_k), xi_I, xi_M
        return self.fusion(xi_I, xi_M), xi_I, xi_M


PREDICTION_GROWTH = 0.02  # the least relative variance growth of a prediction step


def motion_only(xi_M: BodyGaussian, prev: BodyGaussian, T_WC_prev: torch.Tensor, T_WC_k: torch.Tensor) -> BodyGaussian:
    """The posterior of a frame without a detection: the motion prior, whose variance cannot
    fall below the previous posterior's (moved into the current camera) grown by 2 % — a
    prediction without a measurement never gains certainty (as a Kalman prediction step)."""
    from ..geometry import se3

    prev_k = prev.transformed(se3.inverse(T_WC_k) @ T_WC_prev)
    floor = prev_k.logvar + math.log1p(PREDICTION_GROWTH)
    return BodyGaussian(xi_M.mean, torch.maximum(xi_M.logvar, floor))


REACQUIRE_GAP = 2  # frames without a detection after which a new detection restarts the history


def push_history(
    hist: list[BodyGaussian], Ts: list[torch.Tensor], post: BodyGaussian, T_k: torch.Tensor, M: int, reacquired: bool
) -> tuple[list[BodyGaussian], list[torch.Tensor]]:
    """The motion model's input after frame k: the last M posteriors. When a person is seen again
    after a gap (``reacquired``), the predictions made during the gap are dropped: the jump from
    the last prediction to the new posterior is not motion, and would read as a huge velocity."""
    if reacquired:
        return [post], [T_k]
    return (hist + [post])[-M:], (Ts + [T_k])[-M:]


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
    }
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)


SHARED_PARTS = ("motion_model.", "fusion.")


def load_checkpoint(path: str | Path, map_location="cpu") -> tuple[GloPro, dict]:
    from ..paths import sha256_of

    path = Path(path)
    if not path.is_file():
        raise GloProError("checkpoint not found", path)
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
                raise ValueError(f"needs {shared['file']} (sha256 {shared['sha256'][:12]}…) beside it for its motion model and fusion")
            other = torch.load(src, map_location=map_location, weights_only=True)["state_dict"]
            sd.update({k: v.float() if v.is_floating_point() else v for k, v in other.items() if k.startswith(SHARED_PARTS)})
        model.load_state_dict(sd)
    except GloProError:
        raise
    except Exception as e:
        raise GloProError(f"not a loadable GloPro checkpoint ({type(e).__name__}: {e})", path) from None
    return model, json.loads(blob.get("extra", "{}"))


@torch.inference_mode()
def causal_filter(
    model: GloPro, obs: list[ImageInput | None], T_WC: torch.Tensor, max_age: int = 45
) -> tuple[BodyGaussian, torch.Tensor]:
    """Run GloPro causally over one person's frames with known association: ``obs[k]`` its
    observation at frame k (batch 1) or None, T_WC (N,4,4). As in the tracker, a person unseen
    for more than ``max_age`` frames is lost (no estimate) until seen again, which restarts the
    recursion from the image prior. Returns the posteriors (N rows; NaN where there is no
    estimate) and which frames were observed (N,)."""
    M = model.cfg.motion.history
    hist: list[BodyGaussian] = []
    Ts: list[torch.Tensor] = []
    out: list[BodyGaussian | None] = []
    misses = 0
    for k, o in enumerate(obs):
        if o is None and misses >= max_age:
            hist, Ts = [], []  # lost: the next detection starts afresh
        if not hist and o is None:
            out.append(None)
            misses += 1
            continue
        T_k = T_WC[k : k + 1].float()
        post, _, _ = model.step(o, hist, torch.stack(Ts, 1) if hist else None, T_k)
        hist, Ts = push_history(hist, Ts, post, T_k, M, reacquired=o is not None and misses >= REACQUIRE_GAP)
        misses = 0 if o is not None else misses + 1
        out.append(post)
    from ..body.state import BodyState

    nan = BodyGaussian(BodyState.neutral(1), torch.zeros(1, 85)).map(lambda a: torch.full_like(a, float("nan")))
    rows = BodyGaussian.cat([g if g is not None else nan for g in out])
    return rows, torch.tensor([o is not None for o in obs])
