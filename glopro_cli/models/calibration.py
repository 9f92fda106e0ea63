"""Run-time variance calibration of the posteriors the tracker emits (not of the filter's memory:
the recursion keeps the variances it was trained with).

Per state block b (β; posture θ, one block per joint, whose calibration differs widely; root
position r_CH, one block per camera axis: x lateral, y vertical, z depth, whose errors differ by
an order of magnitude; root orientation q_CH) and per
regime (the person observed at this frame, or predicted for 1-5, 6-15, 16-45 frames: the filter's
``misses`` count), a monotone map of the log-variances

    log σ'² = c + a + s (log σ² − c)

(``a`` a log scale, ``s`` a slope about the pivot ``c``). ``s = 1`` is a plain variance scale
``exp(a)``. To it is added ``γ log(1 + n / n₀)``, where ``n`` is how many frames the filter has
observed the person in so far (its track's hits, this frame included) and ``n₀ =
EVIDENCE_FRAMES``: the filter accumulates each frame's image evidence as if its errors were
independent, while the errors that matter most are one person's over the whole track (the
stature the image model cannot see, hence the depth along the ray). Measured on the 48
validation sequences (raw variances, `glopro track`'s floor, observed frames), the mean
normalised squared error per dimension grows from 6.8 (β) and 0.8 (depth) in a track's first 10
frames to 282 and 5.1 after 200: the posterior narrows and the error does not. Then the depth
variance is added along the viewing ray, in each regime's proportion ``k`` ≥ 0: ``σ'²_x += k (x/z)² σ'²_z`` (likewise y). A monocular depth error moves the root along
its ray, so for a person off the optical axis it is also a lateral error (measured on validation:
the x error correlates 0.95 with (x/z)·(depth error)); Σ is diagonal, so this is the most of that
correlation a variance can carry. Before the ray term, each block also gets ``μ log(1 + v / v₀)``,
where ``v`` is the person's root speed in the world frame over the emitted posteriors' means of
the last ``MOTION_WINDOW`` frames (m/frame, causal) and ``v₀ = MOTION_SPEED``: the image model
and the motion prior are least sure of a person who moves fast (measured on the 48 validation
sequences under the map without it, observed frames: joint coverage at 95 % 0.945 in the slowest
quarter of frames and 0.867 in the fastest, above 43 mm/frame). It is fitted only on request
(``--set calibrate_motion=true``): 4-fold cross-validation on those sequences found no held-out
gain (``weights/README.md``), so the shipped map has μ = 0. The identity (a = 0, s = 1, γ =
0, μ = 0, k = 0) is what a checkpoint without a calibration gets. Fitted on validation sequences by ``glopro train --stage calibrate``
(``train/calibrate.py``). The tracker's floor changes the posteriors (a known up direction pins
the feet harder than an estimated normal), so a map is fitted for one ``--ground`` mode
(``models.ground.ground_mode``: auto, off, up, plane): the checkpoint's main map is auto's, and
``GloPro.ground_calibrations`` holds the others that were fitted (``--set
calibrate_ground=up:y``); a mode without its own map gets auto's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from ..body.state import N_BODY_JOINTS, ErrSlices
from .gaussian import BodyGaussian

THETA_BLOCKS = tuple(f"theta{j:02d}" for j in range(1, N_BODY_JOINTS + 1))  # SMPL joints 1..23
BLOCKS = ("betas", *THETA_BLOCKS, "r_x", "r_y", "r_z", "q_CH")
_t, _r = ErrSlices.theta.start, ErrSlices.r_CH.start
BLOCK_SLICES = {
    "betas": ErrSlices.betas,
    **{name: slice(_t + 3 * j, _t + 3 * j + 3) for j, name in enumerate(THETA_BLOCKS)},
    "r_x": slice(_r, _r + 1),
    "r_y": slice(_r + 1, _r + 2),
    "r_z": slice(_r + 2, _r + 3),
    "q_CH": ErrSlices.q_CH,
}
# the block of each of the 85 dimensions (BLOCKS tile them in order)
_BLOCK_OF_DIM = torch.tensor(
    [j for j, name in enumerate(BLOCKS) for _ in range(BLOCK_SLICES[name].stop - BLOCK_SLICES[name].start)]
)
# regime r holds the frames with EDGES[r-1] < misses <= EDGES[r] (0: observed); beyond the last
# edge the filter has lost the person, so the last regime also takes anything further
EDGES = (0, 5, 15, 45)
EVIDENCE_FRAMES = 10.0  # n₀ above: the evidence term is log(1 + n / n₀)
MOTION_SPEED = 0.02  # v₀ above (m/frame): the motion term is log(1 + v / v₀)
MOTION_WINDOW = 5  # frames over which v is measured (fewer at a track's start)


def regime_names(edges: tuple[int, ...] = EDGES) -> list[str]:
    """'observed', 'predicted 1-5', ... for the regimes of ``edges``."""
    return ["observed"] + [f"predicted {lo + 1}-{hi}" for lo, hi in zip(edges[:-1], edges[1:])]


def _ones(n: int, value: float) -> list[list[float]]:
    return [[value] * len(BLOCKS) for _ in range(n)]


@dataclass
class VarianceCalibration:
    """offset, slope, pivot, evidence, motion: (regimes, blocks) nested lists (a, s, c, γ, μ above); ray:
    (regimes,) the k above; ``fitted_on``: what the fit saw and reached (split, sequences,
    figures), for the model card."""

    edges: tuple[int, ...] = EDGES
    offset: list[list[float]] = field(default_factory=lambda: _ones(len(EDGES), 0.0))
    slope: list[list[float]] = field(default_factory=lambda: _ones(len(EDGES), 1.0))
    pivot: list[list[float]] = field(default_factory=lambda: _ones(len(EDGES), 0.0))
    ray: list[float] = field(default_factory=lambda: [0.0] * len(EDGES))
    fitted_on: dict = field(default_factory=dict)
    evidence: list[list[float]] = field(default_factory=lambda: _ones(len(EDGES), 0.0))  # γ (regimes, blocks)
    motion: list[list[float]] = field(default_factory=lambda: _ones(len(EDGES), 0.0))  # μ (regimes, blocks)

    @property
    def is_identity(self) -> bool:
        return (
            all(a == 0.0 for r in self.offset for a in r)
            and all(s == 1.0 for r in self.slope for s in r)
            and all(k == 0.0 for k in self.ray)
            and all(y == 0.0 for r in self.evidence for y in r)
            and all(m == 0.0 for r in self.motion for m in r)
        )

    def regime(self, misses: torch.Tensor) -> torch.Tensor:
        """Regime index (B,) of frames ``misses`` (B,) frames after the last observation."""
        edges = torch.as_tensor(self.edges[:-1], dtype=misses.dtype, device=misses.device)
        return torch.bucketize(misses, edges, right=False).clamp_max(len(self.edges) - 1)

    def params(self, r: torch.Tensor, dtype=torch.float64) -> tuple:
        """(a, s, c, k, γ, μ) of the regimes ``r`` (B,), as :func:`mapped_logvar` takes them."""
        return tuple(
            torch.as_tensor(x, dtype=dtype)[r]
            for x in (self.offset, self.slope, self.pivot, self.ray, self.evidence, self.motion)
        )

    def apply(self, g: BodyGaussian, misses: torch.Tensor, seen: torch.Tensor, speed: torch.Tensor | None = None) -> BodyGaussian:
        """``g`` (B) with calibrated variances; ``misses`` (B,) from the filter state (0 where the
        person is observed at this frame), ``seen`` (B,) how many frames its filter has observed
        the person in (this one included), ``speed`` (B,) its root speed in W (m/frame, see the
        module docstring; None: 0). The mean is untouched."""
        if self.is_identity:
            return g
        dt = g.logvar.dtype
        a, s, c, k, gamma, mu = self.params(self.regime(misses), dt)
        h = evidence_feature(torch.as_tensor(seen, dtype=dt).reshape(-1))
        m = motion_feature(torch.zeros_like(h) if speed is None else torch.as_tensor(speed, dtype=dt).reshape(-1))
        return BodyGaussian(g.mean, mapped_logvar(g.logvar, g.mean.r_CH.to(dt), a, s, c, k, gamma, h, mu, m))

    def apply_frame(
        self, g: BodyGaussian, misses: torch.Tensor, seen: int, root_cov=None, last=None, growth: float = 0.0, speed: float = 0.0
    ):
        """:meth:`apply` for one emitted row (``seen``: its track's observed frames so far;
        ``speed``: its root speed in W), and
        its full root covariance (3,3) (the world root filter's; None: none) with each axis scaled as its variance: ``ρ_i ρ_j Σ_ij`` with
        ``ρ_i = σ'_i / σ_i``, so it stays the covariance whose diagonal the posterior carries.
        ``last`` (1,85): the previous emitted row's log-variances, for a predicted row (misses
        > 0): its variances are at least those, grown by ``growth`` (β, one person's constant
        shape, held). Each regime has its own map, so without this floor the emitted variance
        could step down where the regime changes while the person is still unseen (the floor
        compares the root's camera axes across frames: a bound, not a propagation)."""
        out = self.apply(g, misses, torch.tensor([float(seen)]), torch.tensor([float(speed)]))
        if last is not None and int(misses.reshape(-1)[0]) > 0:
            floor = last + math.log1p(growth)
            floor[:, ErrSlices.betas] = last[:, ErrSlices.betas]
            out = BodyGaussian(out.mean, torch.maximum(out.logvar, floor))
        if root_cov is None or out is g:
            return out, root_cov
        cov = torch.as_tensor(root_cov, dtype=torch.float64)[None]
        return out, scaled_root_cov(cov, g.logvar.double(), out.logvar.double())[0].numpy()

    def to_dict(self) -> dict:
        return {
            "edges": list(self.edges),
            "blocks": list(BLOCKS),
            "offset": self.offset,
            "slope": self.slope,
            "pivot": self.pivot,
            "ray": self.ray,
            "evidence": self.evidence,
            "evidence_frames": EVIDENCE_FRAMES,
            "motion": self.motion,
            "motion_speed": MOTION_SPEED,
            "motion_window": MOTION_WINDOW,
            "fitted_on": self.fitted_on,
        }

    @classmethod
    def from_dict(cls, d: dict | None) -> VarianceCalibration:
        """From :meth:`to_dict`; ``None`` or ``{}`` (a checkpoint from before calibration): the identity."""
        if not d:
            return cls()
        if d.get("blocks") != list(BLOCKS):
            raise ValueError(f"calibration blocks {d.get('blocks')} are not {list(BLOCKS)}")
        edges = tuple(int(e) for e in d["edges"])
        if float(d.get("evidence_frames", EVIDENCE_FRAMES)) != EVIDENCE_FRAMES:
            raise ValueError(f"calibration evidence_frames {d['evidence_frames']} is not {EVIDENCE_FRAMES}")
        for key, ours in (("motion_speed", MOTION_SPEED), ("motion_window", MOTION_WINDOW)):
            if key in d and float(d[key]) != ours:
                raise ValueError(f"calibration {key} {d[key]} is not {ours}")
        evidence = d.get("evidence", _ones(len(edges), 0.0))  # a calibration from before the term: none
        motion = d.get("motion", _ones(len(edges), 0.0))  # likewise
        return cls(edges, d["offset"], d["slope"], d["pivot"], d["ray"], d.get("fitted_on", {}), evidence, motion)


def evidence_feature(seen: torch.Tensor) -> torch.Tensor:
    """log(1 + n / n₀) of the observed-frame counts ``seen`` (B,)."""
    return torch.log1p(seen.clamp_min(0) / EVIDENCE_FRAMES)


def motion_feature(speed: torch.Tensor) -> torch.Tensor:
    """log(1 + v / v₀) of the root speeds ``speed`` (B,) (m/frame; NaN: 0)."""
    return torch.log1p(torch.nan_to_num(speed, nan=0.0).clamp_min(0) / MOTION_SPEED)


def root_speed(roots_W: list, frames: list) -> float:
    """The root speed (m/frame) over the emitted rows' world root means ``roots_W`` (each (3,))
    at ``frames``, oldest first (up to ``MOTION_WINDOW`` + 1 of them): the displacement from the
    oldest to the newest over the frames between; 0 with fewer than two."""
    if len(roots_W) < 2 or frames[-1] <= frames[0]:
        return 0.0
    d = torch.as_tensor(roots_W[-1], dtype=torch.float64) - torch.as_tensor(roots_W[0], dtype=torch.float64)
    return float(torch.linalg.vector_norm(d)) / (frames[-1] - frames[0])


def mapped_logvar(logvar: torch.Tensor, r_CH: torch.Tensor, a, s, c, k, gamma, h, mu=0.0, m=0.0) -> torch.Tensor:
    """The map of the module docstring, differentiable in its parameters: logvar (B,85), r_CH
    (B,3) the root means; a, s, c, gamma, mu (B,blocks) or (blocks,); k (B,) or a scalar; h (B,)
    the evidence feature (:func:`evidence_feature`), m (B,) or a scalar the motion feature
    (:func:`motion_feature`)."""
    B = logvar.shape[0]
    # each block's parameters spread over its dimensions (BLOCKS tile the 85 in order)
    a, s, c, gamma, mu = (
        torch.as_tensor(x, dtype=logvar.dtype).expand(B, len(BLOCKS))[:, _BLOCK_OF_DIM] for x in (a, s, c, gamma, mu)
    )
    k = torch.as_tensor(k, dtype=logvar.dtype).expand(B)
    h = torch.as_tensor(h, dtype=logvar.dtype).expand(B).reshape(B, 1)
    m = torch.as_tensor(m, dtype=logvar.dtype).expand(B).reshape(B, 1)
    out = c + a + s * (logvar - c) + gamma * h + mu * m
    r = ErrSlices.r_CH.start
    tan2 = (r_CH[:, :2] / r_CH[:, 2:3].abs().clamp_min(0.1)) ** 2  # (x/z)², (y/z)² of the ray
    lateral = out[:, r : r + 2].exp() + k[:, None] * tan2 * out[:, r + 2 : r + 3].exp()
    return torch.cat([out[:, :r], lateral.log(), out[:, r + 2 :]], -1)


def full_root_cov(logvar: torch.Tensor, root_cov: torch.Tensor | None = None) -> torch.Tensor:
    """The root position's covariance (B,3,3): ``root_cov`` where given and finite, else the
    diagonal of the posterior's log-variances (B,85)."""
    diag = torch.diag_embed(logvar[:, ErrSlices.r_CH].exp())
    if root_cov is None:
        return diag
    root_cov = torch.as_tensor(root_cov, dtype=logvar.dtype)
    ok = torch.isfinite(root_cov).flatten(1).all(-1)
    return torch.where(ok[:, None, None], root_cov, diag)


def scaled_root_cov(root_cov: torch.Tensor, logvar: torch.Tensor, mapped: torch.Tensor) -> torch.Tensor:
    """``root_cov`` (B,3,3) with axis i scaled by σ'_i / σ_i, from the log-variances before
    (``logvar``) and after (``mapped``) the map (B,85)."""
    S = ErrSlices.r_CH
    rho = torch.exp(0.5 * (mapped[:, S] - logvar[:, S]))
    return rho[:, :, None] * root_cov * rho[:, None, :]
