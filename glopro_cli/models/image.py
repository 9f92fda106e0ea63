"""Image models: the prior ξ_I from one observation of a person (paper Sec. V-A, "Image Model").

Both models regress the state HMR-style — three refinement steps from a mean state — and a
log-variance MLP on (features, refined state, its difference to the mean), in the virtual camera
V of the person's crop; R_VC maps the Gaussian back to the real camera C.

- ``HMRImageModel``: a ResNet on the RGB crop.
- ``LiftImageModel``: the detector's 33 landmarks with their 2D covariances and visibilities, in
  V's normalised coordinates — cheap on a CPU, and it transfers to real video because its input
  comes from a real detector. With ``world_landmarks`` it also reads the landmark model's metric
  3D landmarks (trained on real people; issue 12, item 5), rotated into V; a detection without
  them (a detections JSON, the ``gt`` source) is flagged and still works, since training drops
  them at random (``world_dropout``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ..body.state import ERR_DIM
from .backbone import ResNet
from .gaussian import BodyGaussian
from .layers import RAW_DIM, ResMLP, bounded_logvar, mean_raw, raw_to_state

N_LANDMARKS = 33
KP_FEATURES = 6  # per landmark: 2 position, confidence, 2 log-variances, correlation
WORLD_FEATURES = N_LANDMARKS * 3 + 1  # the confidence-weighted 3D landmarks and whether they exist
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class ImageModelConfig:
    kind: str = "lift"  # lift | hmr
    hidden: int = 512
    blocks: int = 3
    iterations: int = 3
    backbone_depth: int = 18  # hmr only
    crop_size: int = 224  # hmr only
    deterministic: bool = False  # the no-cov ablation: no variances (log-variance 0)
    world_landmarks: bool = False  # lift only: read the landmark model's metric 3D landmarks too
    world_dropout: float = 0.2  # lift only, training: the share of rows whose 3D landmarks are hidden


@dataclass
class ImageInput:
    """One observation per batch row, all in the crop's virtual camera V.

    keypoints (B,33,2): landmark rays (x/z, y/z) in V, divided by the person's angular size s;
    kp_cov (B,33,2,2): their covariances in the same units; confidence (B,33): visibility ×
    presence in [0,1]; log_scale (B,): log s (radians); R_VC (B,3,3); image (B,3,H,W) RGB crop
    in [0,1] (hmr only); world (B,33,3): the landmark model's metric 3D landmarks relative to the
    hip centre in V's axes, metres (NaN rows, or None, where there are none).
    """

    keypoints: torch.Tensor
    kp_cov: torch.Tensor
    confidence: torch.Tensor
    log_scale: torch.Tensor
    R_VC: torch.Tensor
    image: torch.Tensor | None = None
    world: torch.Tensor | None = None

    def _fields(self) -> tuple:
        return (self.keypoints, self.kp_cov, self.confidence, self.log_scale, self.R_VC, self.image, self.world)

    def to(self, device) -> ImageInput:
        return ImageInput(*(None if t is None else t.to(device) for t in self._fields()))

    def rows(self, idx) -> ImageInput:
        return ImageInput(*(None if t is None else t[idx] for t in self._fields()))

    def world_or_nan(self) -> torch.Tensor:
        """(B,33,3): the 3D landmarks, NaN where there are none."""
        if self.world is not None:
            return self.world
        return torch.full((*self.keypoints.shape[:2], 3), float("nan"), dtype=self.keypoints.dtype)

    @staticmethod
    def cat(items: list[ImageInput]) -> ImageInput:
        """Batches joined along the first axis (all with images or all without; rows without 3D
        landmarks get NaN ones where others have them)."""
        cols = list(zip(*(x._fields()[:6] for x in items)))
        out = ImageInput(*(None if c[0] is None else torch.cat(c) for c in cols))
        if any(x.world is not None for x in items):
            out.world = torch.cat([x.world_or_nan() for x in items])
        return out


class StateRegressor(nn.Module):
    """HMR's iterative error feedback plus the variance head of GloPro."""

    def __init__(self, d_feat: int, cfg: ImageModelConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("raw0", mean_raw())
        self.refine = ResMLP(d_feat + RAW_DIM + 1, cfg.hidden, RAW_DIM, blocks=2, zero_last=True)
        self.variance = ResMLP(d_feat + 2 * RAW_DIM + 1, cfg.hidden // 2, ERR_DIM, blocks=1)

    def forward(self, feat: torch.Tensor, log_scale: torch.Tensor, R_VC: torch.Tensor) -> BodyGaussian:
        B = feat.shape[0]
        ls = log_scale[:, None]
        raw = self.raw0.expand(B, -1)
        for _ in range(self.cfg.iterations):
            raw = raw + self.refine(torch.cat([feat, raw, ls], -1))
        if self.cfg.deterministic:
            logvar = torch.zeros(B, ERR_DIM, dtype=feat.dtype, device=feat.device)
        else:
            logvar = bounded_logvar(self.variance(torch.cat([feat, raw, raw - self.raw0, ls], -1)))
        g_V = BodyGaussian(raw_to_state(raw, log_scale), logvar)
        T_CV = torch.zeros(B, 4, 4, dtype=feat.dtype, device=feat.device)
        T_CV[:, :3, :3] = R_VC.transpose(1, 2)
        T_CV[:, 3, 3] = 1
        g = g_V.transformed(T_CV)
        if self.cfg.deterministic:  # a frame change must not invent variances either
            g = BodyGaussian(g.mean, torch.zeros_like(g.logvar))
        return g


def keypoint_features(x: ImageInput) -> torch.Tensor:
    """(B, 33*6) from the landmarks: confidence-weighted position, confidence, log-variances and
    correlation of each landmark's 2D Gaussian."""
    c = x.confidence.clamp(0, 1)
    var = torch.diagonal(x.kp_cov, dim1=-2, dim2=-1).clamp_min(1e-8)
    corr = x.kp_cov[..., 0, 1] / var.prod(-1).sqrt()
    f = torch.cat([x.keypoints * c[..., None], c[..., None], var.log() * c[..., None], (corr * c)[..., None]], -1)
    return f.flatten(1)


def world_features(x: ImageInput, drop: torch.Tensor | None = None) -> torch.Tensor:
    """(B, 33*3 + 1) from the metric 3D landmarks: each weighted by its landmark's confidence,
    and a last column 1 where the row has them; rows without them (or ``drop`` true) are 0."""
    w = x.world_or_nan()
    has = torch.isfinite(w).all(-1).all(-1)
    if drop is not None:
        has = has & ~drop
    c = x.confidence.clamp(0, 1) * has[:, None]
    w = torch.nan_to_num(w, nan=0.0, posinf=0.0, neginf=0.0) * c[..., None]
    return torch.cat([w.flatten(1), has[:, None].to(w.dtype)], -1)


class LiftImageModel(nn.Module):
    def __init__(self, cfg: ImageModelConfig | None = None):
        super().__init__()
        self.cfg = cfg or ImageModelConfig(kind="lift")
        d_in = N_LANDMARKS * KP_FEATURES + 1 + (WORLD_FEATURES if self.cfg.world_landmarks else 0)
        self.encoder = ResMLP(d_in, self.cfg.hidden, self.cfg.hidden, blocks=self.cfg.blocks)
        self.regressor = StateRegressor(self.cfg.hidden, self.cfg)

    def add_world_landmarks(self) -> None:
        """Widen a model trained without the 3D landmarks to read them: their input weights
        start at 0, so the widened model's output is the old one's until it is trained."""
        if self.cfg.world_landmarks:
            return
        old = self.encoder.inp
        new = nn.Linear(old.in_features + WORLD_FEATURES, old.out_features).to(old.weight)
        with torch.no_grad():
            new.weight.zero_()
            new.weight[:, : old.in_features] = old.weight
            new.bias.copy_(old.bias)
        self.encoder.inp = new
        self.cfg.world_landmarks = True

    def forward(self, x: ImageInput) -> BodyGaussian:
        parts = [keypoint_features(x), x.log_scale[:, None]]
        if self.cfg.world_landmarks:
            drop = None
            if self.training and self.cfg.world_dropout > 0:
                drop = torch.rand(x.keypoints.shape[0], device=x.keypoints.device) < self.cfg.world_dropout
            parts.append(world_features(x, drop))
        feat = self.encoder(torch.cat(parts, -1))
        return self.regressor(feat, x.log_scale, x.R_VC)


class HMRImageModel(nn.Module):
    def __init__(self, cfg: ImageModelConfig | None = None):
        super().__init__()
        self.cfg = cfg or ImageModelConfig(kind="hmr")
        self.backbone = ResNet(self.cfg.backbone_depth)
        self.register_buffer("pix_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("pix_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
        self.regressor = StateRegressor(self.backbone.feature_dim, self.cfg)

    def forward(self, x: ImageInput) -> BodyGaussian:
        if x.image is None:
            raise ValueError("the hmr image model needs the RGB crop")
        feat = self.backbone((x.image - self.pix_mean) / self.pix_std)
        return self.regressor(feat, x.log_scale, x.R_VC)


def build_image_model(cfg: ImageModelConfig) -> nn.Module:
    if cfg.kind == "lift":
        return LiftImageModel(cfg)
    if cfg.kind == "hmr":
        return HMRImageModel(cfg)
    raise ValueError(f"unknown image model '{cfg.kind}' (expected lift or hmr)")
