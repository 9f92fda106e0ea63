"""The staged trainer (DESIGN §2 "Training"): image model on frames; motion model on
ground-truth sequences with noise; fusion on sequences with the image model frozen; optional
end-to-end fine-tuning. Adam, lr 1e-3, batch 24, M = 4 by default; seeded; CSV log; resumable
checkpoints loadable with ``torch.load(weights_only=True)``."""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..body.model import BodyModel, load_body_model
from ..body.state import ERR_DIM, BodyState, ErrSlices
from ..config import build, merge
from ..data.observations import Observations, load_observations
from ..data.sequences import PersonTrack, load_tracks, sequence_files
from ..errors import GloProError
from ..models.checkpoint import load_checkpoint, save_checkpoint
from ..models.filter import FilterConfig, FilterState
from ..models.filter import step as filter_step
from ..models.gaussian import BodyGaussian
from ..models.glopro import GloPro, GloProConfig
from ..options import DEFAULT_GROUND
from .losses import LossWeights, beta_prior, evaluated_terms, nll, reprojection_terms

STAGES = ("image", "motion", "fusion", "end2end", "calibrate")  # calibrate: train/calibrate.py, no gradients


@dataclass
class TrainConfig:
    stage: str = "motion"
    data_root: str = "data/synth"
    train_split: str = "train"
    val_split: str = "val"
    observations: str = "landmarks"  # which observation cache: landmarks | detector | gt
    out: str = "runs/glopro.pt"
    init: str = ""  # checkpoint to start from (earlier stages)
    init_motion: str = ""  # take the motion model from this checkpoint (fusion after separate stages)
    resume: bool = False
    epochs: int = 10
    steps_per_epoch: int = 200
    batch: int = 24
    lr: float = 1e-3
    seed: int = 0
    window: int = 12  # frames per fusion window
    rollout: int = 6  # motion stage: steps predicted from the model's own outputs
    calibrate_folds: int = 0  # calibrate stage: also report k-fold cross-validation by sequence (0: none)
    calibrate_motion: bool = False  # calibrate stage: fit the root-speed term μ too (off: μ = 0, as shipped)
    # calibrate stage: the --ground the tracker runs with (auto | off | up:AXIS | a,b,c,d); the map
    # is stored for that mode (models.ground.ground_mode), the checkpoint's other maps are kept
    calibrate_ground: str = DEFAULT_GROUND
    spike_sigmas: float = 10.0  # skip a batch whose loss is this many robust σ above the recent median (SpikeGuard; 0: off)
    device: str = "cpu"
    loss: LossWeights = field(default_factory=LossWeights)
    model: GloProConfig = field(default_factory=GloProConfig)

    @classmethod
    def from_toml(cls, path: str | Path, overrides: dict | None = None) -> TrainConfig:
        """The file's tables over the defaults, ``overrides`` (nested, from ``--set``) on top."""
        path = Path(path)
        try:
            d = tomllib.loads(path.read_text(encoding="utf-8-sig"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            raise GloProError(f"cannot read training config ({e})", path) from None
        cfg = build(cls, merge(d, overrides or {}), path)
        if cfg.stage not in STAGES:
            raise GloProError(f"unknown stage '{cfg.stage}' (expected {', '.join(STAGES)})", path)
        return cfg

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        return d


# -- noise model of the motion stage -------------------------------------------------------------
# per error-state block: the range of σ drawn for synthetic "posteriors" fed to the motion model
_NOISE = {"betas": (0.02, 0.4), "theta": (0.01, 0.25), "r_CH": (0.01, 0.35), "q_CH": (0.01, 0.25)}


def noisy_posterior(gt: BodyState, gen: torch.Generator) -> BodyGaussian:
    """GT perturbed by noise whose σ (drawn per sample and block, log-uniform) is also the
    Gaussian's σ: a well-calibrated stand-in for a posterior."""
    B = gt.betas.shape[0]
    dtype = gt.betas.dtype
    sig = torch.empty(B, ERR_DIM, dtype=dtype)
    S = ErrSlices
    for name, (lo, hi) in _NOISE.items():
        sl = getattr(S, name)
        u = torch.rand(B, 1, generator=gen, dtype=dtype)
        level = torch.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
        jitter = torch.exp(0.3 * torch.randn(B, sl.stop - sl.start, generator=gen, dtype=dtype))
        sig[:, sl] = level * jitter
    d = torch.randn(B, ERR_DIM, generator=gen, dtype=dtype) * sig
    return BodyGaussian(gt.boxplus(d).normalized(), torch.log(sig**2))


def _gather(state: BodyState, idx: torch.Tensor) -> BodyState:
    return state.map(lambda a: a[idx])


class _Windows:
    """Random windows (track, start) over a list of tracks."""

    def __init__(self, tracks: list[PersonTrack], length: int, rng: np.random.Generator):
        self.tracks = [t for t in tracks if t.n_frames >= length]
        if not self.tracks:
            raise GloProError(f"no training sequence has {length} frames")
        self.length = length
        self.rng = rng

    def sample(self, n: int, accept=None) -> list[tuple[PersonTrack, int]]:
        """n random windows; ``accept(track, start)`` filters them (e.g. a detection at the start)."""
        out = []
        while len(out) < n:
            t = self.tracks[int(self.rng.integers(len(self.tracks)))]
            s = int(self.rng.integers(0, t.n_frames - self.length + 1))
            if accept is None or accept(t, s):
                out.append((t, s))
        return out


def _stack_states(items: list[tuple[PersonTrack, int]], offset: int) -> tuple[BodyState, torch.Tensor]:
    """GT states (B) and T_WC (B,4,4) at frame start+offset of each window."""
    states = [_gather(t.gt_C, torch.tensor([s + offset])) for t, s in items]
    st = BodyState.cat(states)
    T = torch.stack([t.T_WC[s + offset] for t, s in items])
    return st.map(lambda a: a.float()), T.float()


def motion_loss(model: GloPro, items, cfg: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    """Motion stage: M noisy GT posteriors, then ``rollout`` predictions. Each window has one gap
    of random start and length (up to the whole rollout) in which the next input is the model's
    own (detached) prediction instead of a fresh noisy observation, so it learns to predict
    through occlusions and to grow its variance while a person is unobserved."""
    M = cfg.model.motion.history
    det = cfg.model.variant == "no-cov"
    B = len(items)

    def as_input(g: BodyGaussian) -> BodyGaussian:
        return BodyGaussian(g.mean, torch.zeros_like(g.logvar)) if det else g

    hist, Ts = [], []
    for j in range(M):
        gt, T = _stack_states(items, j)
        hist.append(as_input(noisy_posterior(gt, gen)))
        Ts.append(T)
    gap_start = torch.randint(0, cfg.rollout, (B,), generator=gen)
    gap_len = torch.randint(0, cfg.rollout + 1, (B,), generator=gen)
    loss = 0.0
    for r in range(cfg.rollout):
        gt, T_k = _stack_states(items, M + r)
        xi_M = model.motion_model(hist, torch.stack(Ts, 1), T_k)
        loss = loss + (nll(xi_M, gt, deterministic=det) + evaluated_terms(xi_M, gt, cfg.loss, T_k, det)).mean()
        unobserved = (r >= gap_start) & (r < gap_start + gap_len)
        nxt = BodyGaussian.where(unobserved, xi_M.detach(), noisy_posterior(gt, gen))
        hist = hist[1:] + [as_input(nxt)]
        Ts = Ts[1:] + [T_k]
    return loss / cfg.rollout


def image_loss(model: GloPro, body: BodyModel, batch, cfg: TrainConfig) -> tuple[torch.Tensor, dict]:
    """Image stage: NLL of ξ_I against GT, plus the 2D KL and reprojection terms against the
    detector's Gaussians, plus the shape prior."""
    obs, gt, K, kp, kp_cov, conf, scale = batch
    det = cfg.model.variant == "no-cov"
    xi_I = model.image_model(obs)
    l_nll = nll(xi_I, gt, deterministic=det).mean()
    kl, rp = reprojection_terms(body, xi_I, K, kp, kp_cov, conf, scale, deterministic=det)
    l_b = beta_prior(xi_I).mean()
    w = cfg.loss
    l_3d = evaluated_terms(xi_I, gt, w, None, det, body)  # no camera pose here: the root in C (the same NLL)
    total = w.nll * l_nll + w.kl * kl.mean() + w.rp * rp.mean() + w.beta * l_b + torch.as_tensor(l_3d).mean()
    return total, {"nll": l_nll.item(), "kl": kl.mean().item(), "rp": rp.mean().item(), "beta": l_b.item()}


def fusion_loss(model: GloPro, items, obs_by_track, cfg: TrainConfig, gen) -> torch.Tensor:
    """Fusion / end-to-end stage: the filter step of inference (``models.filter``) unrolled over a
    window, with random gaps in the detections; NLL of every posterior."""
    det = cfg.model.variant == "no-cov"
    B = len(items)
    state = FilterState.empty(B, cfg.model.motion.history)
    fcfg = FilterConfig()
    loss = 0.0
    # a gap of 0-10 frames per window, somewhere after the first frames
    gap_start = torch.randint(2, cfg.window, (B,), generator=gen)
    gap_len = torch.randint(0, 11, (B,), generator=gen)
    for j in range(cfg.window):
        gt, T_k = _stack_states(items, j)
        frames = [s + j for _, s in items]
        o = Observations.batch([obs_by_track[(t.name, t.person)] for t, _ in items], frames, [t.intrinsics for t, _ in items])
        seen = o.found & ~((j >= gap_start) & (j < gap_start + gap_len))
        xi_I = model.image_model(o.image_input) if seen.any() else None
        post, valid, state = filter_step(model, state, xi_I, seen, T_k, fcfg)
        # windows start at a detection and are shorter than max_age: every row has a posterior
        loss = loss + (nll(post, gt, deterministic=det) + evaluated_terms(post, gt, cfg.loss, T_k, det))[valid].sum() / B
    return loss / cfg.window


def _distributed() -> tuple[int, int]:
    """(rank, world size) under ``torchrun`` (which sets WORLD_SIZE, RANK, MASTER_ADDR...);
    (0, 1) in a plain single process."""
    import os

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), world


def _average_gradients(params: list[torch.nn.Parameter], world: int) -> None:
    """Data parallelism across the torchrun processes: every rank draws its own batch, and the
    gradients are averaged before each step (what DistributedDataParallel does; done explicitly
    because a stage calls the sub-models directly rather than one module's forward)."""
    import torch.distributed as dist

    for p in params:
        if p.grad is not None:
            dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
            p.grad /= world


class SpikeGuard:
    """Skips the optimiser step of an outlier batch: one whose loss lies more than ``k`` robust
    σ (1.4826 × the median absolute deviation) above the median of the last ``window`` kept
    losses, once ``warmup`` are known. A Gaussian NLL can jump by orders of magnitude on one
    batch (a near-zero variance meets a large error: ~1e8 in a 2,000-step fine-tune of the image
    stage, see weights/README.md); gradient clipping bounds the step's size but not what it does
    to Adam's moments, so such a batch is left out altogether. Works on negative losses (an NLL
    can be below 0)."""

    def __init__(self, k: float = 10.0, window: int = 50, warmup: int = 20):
        self.k, self.window, self.warmup = k, window, warmup
        self.recent: list[float] = []
        self.skipped = 0

    def keep(self, loss: float) -> bool:
        """Whether to step on a batch of this loss (a kept loss joins the window)."""
        if len(self.recent) >= self.warmup:
            med = float(np.median(self.recent))
            sigma = 1.4826 * float(np.median(np.abs(np.asarray(self.recent) - med)))
            if loss > med + self.k * max(sigma, 1e-6 * max(1.0, abs(med))):
                self.skipped += 1
                return False
        self.recent = (self.recent + [loss])[-self.window :]
        return True


def train(cfg: TrainConfig, log: Callable[[str], None] = print) -> Path:
    """Run one stage; returns the checkpoint path. Under ``torchrun --nproc_per_node N`` the
    processes share the work (per-rank data, averaged gradients); rank 0 writes the outputs.
    The calibrate stage fits the variance calibration of ``init`` on the validation split."""
    if cfg.stage == "calibrate":
        from .calibrate import fit_calibration

        return fit_calibration(cfg, log)
    rank, world = _distributed()
    if rank != 0:
        log = lambda m: None  # noqa: E731
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank
    rng = np.random.default_rng([cfg.seed, rank])
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    body = load_body_model()
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model, start_epoch, opt_state = _initial_model(cfg, out, log)
    data = _StageData(cfg, body, rng)
    params = _stage_parameters(model, cfg.stage)
    opt = torch.optim.Adam(params, lr=cfg.lr)
    if opt_state is not None:
        opt.load_state_dict(opt_state)

    def step_loss() -> torch.Tensor:
        if cfg.stage == "motion":
            return motion_loss(model, data.windows.sample(cfg.batch), cfg, gen)
        if cfg.stage == "image":
            return image_loss(model, body, Observations.training_batch(data.obs, data.windows, cfg.batch, data.crops, rng), cfg)[
                0
            ]
        starts = data.windows.sample(
            cfg.batch, lambda t, s: bool(data.obs[(t.name, t.person)].found[s])
        )  # a track starts with a detection
        return fusion_loss(model, starts, data.obs, cfg, gen)

    log_path = out.with_suffix(".csv") if rank == 0 else Path(os.devnull)
    new_log = not (cfg.resume and log_path.is_file())
    with open(log_path, "a" if not new_log else "w", newline="") as fh:
        writer = csv.writer(fh)
        if new_log:
            writer.writerow(["epoch", "step", "loss", "seconds", "stage"])
        t0 = time.time()
        guard = SpikeGuard(k=cfg.spike_sigmas) if cfg.spike_sigmas > 0 else None
        if world > 1:
            import torch.distributed as dist
        for epoch in range(start_epoch, cfg.epochs):
            model.train()
            running = []
            skipped_before = guard.skipped if guard else 0
            for step in range(cfg.steps_per_epoch):
                loss = step_loss()
                if not torch.isfinite(loss):
                    raise GloProError(f"training diverged at epoch {epoch + 1}, step {step + 1} (loss {float(loss)})")
                keep = guard is None or guard.keep(loss.item())
                if world > 1 and guard is not None:  # every rank steps or none does (the gradients are all-reduced)
                    flag = torch.tensor([0.0 if keep else 1.0])
                    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                    keep = flag.item() == 0.0
                if not keep:
                    continue
                opt.zero_grad()
                loss.backward()
                if world > 1:
                    _average_gradients(params, world)
                torch.nn.utils.clip_grad_norm_(params, 5.0)
                opt.step()
                running.append(loss.item())
            skipped = (guard.skipped if guard else 0) - skipped_before
            if not running:
                raise GloProError(
                    f"training diverged at epoch {epoch + 1}: every batch's loss was an outlier ({skipped} skipped)"
                )
            mean = float(np.mean(running))
            writer.writerow([epoch + 1, (epoch + 1) * cfg.steps_per_epoch, f"{mean:.5f}", f"{time.time() - t0:.1f}", cfg.stage])
            fh.flush()
            note = f", {skipped} outlier batches skipped" if skipped else ""
            log(f"epoch {epoch + 1}/{cfg.epochs} {cfg.stage} loss {mean:.4f} ({time.time() - t0:.0f} s{note})")
            if rank == 0:
                extra = {"epoch": epoch + 1, "train_config": cfg.to_dict(), "stage": cfg.stage, "world_size": world}
                save_checkpoint(out, model, extra)
                torch.save(opt.state_dict(), out.with_suffix(".optim.pt"))
    return out


def _initial_model(cfg: TrainConfig, out: Path, log) -> tuple[GloPro, int, dict | None]:
    """The model a stage starts from: the checkpoint being resumed (with its epoch and optimiser
    state), an earlier stage's (``init``, ``init_motion``), or a new one."""
    start_epoch, opt_state = 0, None
    if cfg.resume and out.is_file():
        model, extra = load_checkpoint(out)
        start_epoch = int(extra.get("epoch", 0))
        opt_path = out.with_suffix(".optim.pt")
        opt_state = torch.load(opt_path, weights_only=True) if opt_path.is_file() else None
        log(f"resuming {out} after epoch {start_epoch}")
    elif cfg.init:
        model, _ = load_checkpoint(cfg.init)
        # the stage's variant decides the ablation switches of the loaded model
        model.cfg = GloProConfig.from_dict({**model.cfg.to_dict(), "variant": cfg.model.variant})
        model.motion_model.cfg = model.cfg.motion
        model.image_model.cfg = model.cfg.image
        model.image_model.regressor.cfg = model.cfg.image
        if cfg.model.image.world_landmarks and not model.cfg.image.world_landmarks:
            if model.cfg.image.kind != "lift":
                raise GloProError("world_landmarks is an input of the lift image model only", cfg.init)
            model.image_model.add_world_landmarks()  # starts as the loaded model, learns the new input
            model.cfg.image.world_dropout = cfg.model.image.world_dropout
            log(f"{cfg.init}: the image model now reads the 3D landmarks too (their weights start at 0)")
    else:
        model = GloPro(cfg.model)
    if cfg.init_motion and not cfg.resume:
        model.motion_model.load_state_dict(load_checkpoint(cfg.init_motion)[0].motion_model.state_dict())
    return model.to(cfg.device), start_epoch, opt_state


class _StageData:
    """What a stage trains on: the GT person tracks of the train split, their observations
    (image, fusion, end2end), the hmr crops (image stage of the hmr model) and random windows."""

    def __init__(self, cfg: TrainConfig, body: BodyModel, rng: np.random.Generator):
        files = sequence_files(cfg.data_root, cfg.train_split)
        if not files:
            raise GloProError(f"no sequences in {cfg.data_root}/sequenceFiles/{cfg.train_split}")
        tracks = [t for f in files for t in load_tracks(f, body)]
        self.obs = None
        if cfg.stage in ("image", "fusion", "end2end"):
            self.obs = {(t.name, t.person): load_observations(cfg.data_root, t, cfg.observations) for t in tracks}
        self.crops = None
        if cfg.stage == "image" and cfg.model.image.kind == "hmr":
            from ..data.observations import CropSet

            self.crops = CropSet(cfg.data_root, tracks, cfg.model.image.crop_size)
        length = (cfg.model.motion.history + cfg.rollout) if cfg.stage == "motion" else cfg.window
        self.windows = _Windows(tracks, 1 if cfg.stage == "image" else length, rng)


def _stage_parameters(model: GloPro, stage: str) -> list[torch.nn.Parameter]:
    if stage == "image":
        return list(model.image_model.parameters())
    if stage == "motion":
        return list(model.motion_model.parameters())
    if stage == "fusion":  # image model frozen (paper Sec. VI): fusion and motion model train
        for p in model.image_model.parameters():
            p.requires_grad_(False)
        return list(model.fusion.parameters()) + list(model.motion_model.parameters())
    return list(model.parameters())


def prepare_caches(cfg: TrainConfig, kind: str, progress=None) -> int:
    """`glopro train --prepare KIND`: the observation cache (landmarks | detector | gt) or the hmr
    crops of the train and validation splits, where missing. Returns how many were built."""
    from ..data.caches import ensure_crops, ensure_observations

    splits = (cfg.train_split, cfg.val_split)
    if kind == "crops":
        return ensure_crops(Path(cfg.data_root), splits, cfg.model.image.crop_size, cfg.observations, progress=progress)
    return ensure_observations(Path(cfg.data_root), splits, kind, seed=cfg.seed, progress=progress)


def run_training(cfg: TrainConfig, config_path: Path, log: Callable[[str], None] = print) -> Path:
    """`glopro train`: the checkpoint is claimed first (never one of the inputs, one writer;
    under torchrun only rank 0 writes outputs), then :func:`train`."""
    import contextlib

    from ..io.outputs import claim_output

    rank0 = os.environ.get("RANK", "0") == "0"
    inputs = [Path(config_path)] + [Path(p) for p in (cfg.init, cfg.init_motion) if p]
    if rank0:
        try:
            Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise GloProError(f"cannot make the output folder: {e.strerror}", Path(cfg.out).parent) from None
    with claim_output(Path(cfg.out), inputs) if rank0 else contextlib.nullcontext():
        return train(cfg, log=log)
