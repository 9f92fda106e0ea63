"""The GloPro network: image model, motion model and fusion, and the configuration of the
paper's variants (full, no-world, no-cov). The recursion that runs them is ``models.filter``;
checkpoints are ``models.checkpoint``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from torch import nn

from .calibration import VarianceCalibration
from .fusion import Fusion, FusionConfig
from .image import ImageModelConfig, build_image_model
from .motion import MotionModel, MotionModelConfig

VARIANTS = ("full", "no-world", "no-cov")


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
    def from_dict(cls, d: dict) -> GloProConfig:
        from ..config import build

        return build(cls, d, prefix="model.")


class GloPro(nn.Module):
    def __init__(self, cfg: GloProConfig | None = None):
        super().__init__()
        self.cfg = cfg or GloProConfig()
        self.image_model = build_image_model(self.cfg.image)
        self.motion_model = MotionModel(self.cfg.motion)
        self.fusion = Fusion(self.cfg.fusion)
        # applied to the posteriors the tracker emits (models.calibration); fitted, not trained.
        # ``calibration`` is the map fitted with the default ground (auto); another --ground mode
        # (models.ground.ground_mode) whose posteriors differ gets its own, where one was fitted
        self.calibration = VarianceCalibration()
        self.ground_calibrations: dict[str, VarianceCalibration] = {}

    def calibration_for(self, ground) -> VarianceCalibration:
        """The map for a tracker with ``ground`` (a ``TrackerConfig.ground`` value): the one
        fitted for its mode, else the default ground's."""
        from .ground import ground_mode

        return self.ground_calibrations.get(ground_mode(ground), self.calibration)

    def calibration_ground(self, ground) -> str:
        """The ``--ground`` that :meth:`calibration_for` ``ground``'s map was fitted with ("none":
        no map, the raw variances)."""
        cal = self.calibration_for(ground)
        return "none" if cal.is_identity else str(cal.fitted_on.get("ground", "auto"))
