"""The per-person GloPro filter step — the one recursion that `glopro track`, `glopro eval` and
the trainer's unrolled windows all run.

At frame k, for each person of a batch: the motion prior ξ_M from the last M posteriors and
the camera poses (paper Eq. 8-10), the image prior ξ_I where the person is observed, and

    observed, history   -> fusion(ξ_I, ξ_M)                  (paper Sec. V-A, "Fusion Model")
    observed, none      -> ξ_I                               (a new or re-found person)
    unobserved, history -> ξ_M, never more certain than the previous posterior grown by
                           ``prediction_growth`` (a Kalman prediction step never gains certainty)
    unobserved, none    -> no estimate

The filter's memory (:class:`FilterState`) is the last M posteriors with their camera poses,
padded to M by repeating the oldest (the motion model pads short histories the same way, so a
padded history gives the same prior as the short one), and the count of frames since the last
observation. Life rules, each owned here (:class:`FilterConfig`):

- a person unobserved for ``max_age`` frames is predicted ``max_age`` times; at the next frame
  without an observation it is lost (no estimate, the memory is cleared);
- a person observed again after at least ``reacquire_gap`` unobserved frames restarts its
  history from the new posterior: the jump from the last prediction to the new posterior is
  not motion, and would read as a huge velocity.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import torch

from ..body.state import BodyState, ErrSlices
from ..geometry import se3
from . import root_filter as RF
from .gaussian import BodyGaussian
from .ground import Plane
from .root_filter import RootBelief, RootFilterConfig


@dataclass
class FilterConfig:
    max_age: int = 45  # frames a person without an observation is predicted before it is lost
    reacquire_gap: int = 2  # unobserved frames after which an observation restarts the history
    prediction_growth: float = 0.02  # the least relative variance growth of a prediction step
    # while a person is unseen, hold the last posterior's posture θ and its orientation in W
    # (the motion prior still sets how fast their variances grow, the world root filter moves
    # the root): the motion model's own rollout of θ and q drifts further than standing still.
    # Validation (auto ground, val_000-007 / val_008-015): G-MPJPE 427.5 / 388.4 -> 424.8 /
    # 379.7 mm, PA-MPJPE 56.6 / 64.7 -> 52.2 / 58.6, unobserved 745 / 813 -> 712 / 767.
    hold_pose_in_gaps: bool = True
    accumulate_shape: bool = True  # β is one person's: fuse it over the track (Kalman), never re-guess it
    root: RootFilterConfig = field(default_factory=RootFilterConfig)  # the world root filter (with a WorldContext)

    def loses(self, misses):
        """Whether a person unobserved at this frame, after ``misses`` unobserved frames before
        it, is lost (works on ints and tensors)."""
        return misses >= self.max_age


@dataclass
class FilterState:
    """The filter memory of B persons.

    history: M posteriors (batch B each), oldest first, each in the camera frame of its frame;
    T_hist (B,M,4,4) their camera poses T_WC; has_history (B,) bool (False: nothing known yet,
    or lost); misses (B,) long, frames since the person was last observed.
    Rows without a history hold placeholder values that no result depends on.
    """

    history: list[BodyGaussian]
    T_hist: torch.Tensor
    has_history: torch.Tensor
    misses: torch.Tensor
    root: RootBelief | None = None  # the world root filter's beliefs (B), with a WorldContext

    @staticmethod
    def empty(batch: int, M: int) -> FilterState:
        """B persons nobody has seen yet (placeholder histories: a neutral body 3 m ahead)."""
        from ..body.state import ERR_DIM

        g = BodyGaussian(BodyState.neutral(batch, depth=3.0), torch.zeros(batch, ERR_DIM))
        return FilterState(
            history=[g] * M,
            T_hist=torch.eye(4).expand(batch, M, 4, 4).clone(),
            has_history=torch.zeros(batch, dtype=torch.bool),
            misses=torch.zeros(batch, dtype=torch.long),
            root=RootBelief.empty(batch),
        )

    @property
    def batch(self) -> int:
        return int(self.misses.shape[0])

    def rows(self, idx) -> FilterState:
        """The persons ``idx`` (an index list, slice or mask)."""
        root = None if self.root is None else self.root.rows(idx)
        return FilterState(
            [g.map(lambda a: a[idx]) for g in self.history], self.T_hist[idx], self.has_history[idx], self.misses[idx], root
        )

    @staticmethod
    def cat(states: list[FilterState]) -> FilterState:
        M = len(states[0].history)
        return FilterState(
            [BodyGaussian.cat([s.history[j] for s in states]) for j in range(M)],
            torch.cat([s.T_hist for s in states]),
            torch.cat([s.has_history for s in states]),
            torch.cat([s.misses for s in states]),
            None if any(s.root is None for s in states) else RootBelief.cat([s.root for s in states]),
        )

    def state_dict(self) -> dict:
        """Tensors only (for ``torch.load(weights_only=True)``)."""
        return {
            "history": [_gaussian_dict(g) for g in self.history],
            "T_hist": self.T_hist,
            "has_history": self.has_history,
            "misses": self.misses,
            **({} if self.root is None else {"root_x": self.root.x, "root_P": self.root.P}),
        }

    @staticmethod
    def from_state_dict(d: dict) -> FilterState:
        root = RootBelief(d["root_x"], d["root_P"]) if "root_x" in d else None
        return FilterState([_gaussian_from(h) for h in d["history"]], d["T_hist"], d["has_history"], d["misses"], root)


def _gaussian_dict(g: BodyGaussian) -> dict:
    m = g.mean
    return {"betas": m.betas, "theta": m.theta, "r_CH": m.r_CH, "q_CH": m.q_CH, "logvar": g.logvar}


def _gaussian_from(d: dict) -> BodyGaussian:
    return BodyGaussian(BodyState(d["betas"], d["theta"], d["r_CH"], d["q_CH"]), d["logvar"])


def motion_prior(model, state: FilterState, T_k: torch.Tensor) -> BodyGaussian:
    """ξ_M (B) in C_k of every person (meaningless where ``state.has_history`` is False);
    T_k (B,4,4) the current camera poses T_WC."""
    return model.motion_model(state.history, state.T_hist, T_k)


def predicted(xi_M: BodyGaussian, state: FilterState, T_k: torch.Tensor, cfg: FilterConfig) -> BodyGaussian:
    """The posterior of a frame without an observation: the motion prior, whose variance cannot
    fall below the previous posterior's (moved into the current camera) grown by
    ``prediction_growth`` — a prediction without a measurement never gains certainty. With
    ``hold_pose_in_gaps`` its mean keeps the previous posterior's posture and orientation in W."""
    prev_k = state.history[-1].transformed(se3.inverse(T_k) @ state.T_hist[:, -1])
    floor = prev_k.logvar + math.log1p(cfg.prediction_growth)
    mean = xi_M.mean
    if cfg.hold_pose_in_gaps:
        mean = BodyState(mean.betas, prev_k.mean.theta, mean.r_CH, prev_k.mean.q_CH)
    return BodyGaussian(mean, torch.maximum(xi_M.logvar, floor))


@dataclass
class WorldContext:
    """What the world root filter needs besides the networks: the body model (the feet's offset
    from the pelvis) and the ground plane in the filter's world coordinates (None: no ground,
    or not yet). Each step leaves here, for its rows: ``root_cov`` (B,3,3) the root position's
    full covariance in the camera frame, ``foot_offsets`` (B,6,3) the sole points'
    (``body.joints.FOOT_IDS``) offsets from the pelvis in W as the posteriors have them (for
    the stance points, ``models.stance``), and ``evidence`` (rows, up axes (n,3), lowest foot
    points (n,3) in W) of the observed persons, placed at the image prior's root (for a
    :class:`~glopro_cli.models.ground.GroundEstimator`; None without a world frame)."""

    body: object
    ground: Plane | None = None
    # carry the image's depth bias s: only where a ground can observe it (``--ground`` auto or a
    # plane); without one, s and the depth along the ray cannot be told apart and s only drifts
    # (validation: −1.1 m along the ray on a person, test G-MPJPE 1198 mm against 569 before)
    depth_bias: bool = False
    root_cov: torch.Tensor | None = None
    foot_offsets: torch.Tensor | None = None
    evidence: tuple | None = None


def step(
    model,
    state: FilterState,
    xi_I: BodyGaussian | None,
    observed: torch.Tensor,
    T_k: torch.Tensor,
    cfg: FilterConfig,
    xi_M: BodyGaussian | None = None,
    world: WorldContext | None = None,
) -> tuple[BodyGaussian, torch.Tensor, FilterState]:
    """One frame for B persons.

    xi_I: the image priors (B; rows where ``observed`` is False are ignored, None when no row
    is observed); observed (B,) bool; T_k (B,4,4) camera poses T_WC of this frame; xi_M: the
    motion priors if already computed (the tracker needs them for association); world: run the
    world root filter (the root position from ``models.root_filter``; not for the deterministic
    no-cov variant, whose variances mean nothing).
    Returns the posteriors (B), which rows have one (B,) bool, and the new filter state.
    """
    B = state.batch
    has = state.has_history
    lost = ~observed & has & cfg.loses(state.misses)
    predicting = ~observed & has & ~lost
    if has.any():
        if xi_M is None:
            xi_M = motion_prior(model, state, T_k)
    if xi_I is None:
        if observed.any():
            raise ValueError("observed rows need image priors")
        post = predicted(xi_M, state, T_k, cfg) if xi_M is not None else state.history[-1]
    elif xi_M is None:
        post = xi_I
    else:
        fused = model.fusion(xi_I, xi_M)
        post = BodyGaussian.where(observed & has, fused, xi_I)
        if predicting.any():
            post = BodyGaussian.where(predicting, predicted(xi_M, state, T_k, cfg), post)
    valid = observed | predicting
    if cfg.accumulate_shape and has.any() and not model.cfg.motion.deterministic:  # no-cov: no variances to weigh by
        post = _accumulate_shape(post, state.history[-1], xi_I, observed & has, predicting)
    root = state.root
    if world is not None and cfg.root.enabled and not model.cfg.motion.deterministic:
        post, root = _world_root(model, state, xi_I, xi_M, observed, valid, T_k, post, cfg, world)
    # the new memory: push the posterior (Eq. 9: past states move into H_{k-1} at the next
    # prior); a restart fills the whole padded history with it
    restart = observed & (~has | (state.misses >= cfg.reacquire_gap))
    keep = valid & ~restart
    M = len(state.history)
    pushed = state.history[1:] + [post]
    T_pushed = torch.cat([state.T_hist[:, 1:], T_k[:, None]], 1)
    history = [BodyGaussian.where(restart, post, BodyGaussian.where(keep, pushed[j], state.history[j])) for j in range(M)]
    T_hist = torch.where(
        restart[:, None, None, None],
        T_k[:, None].expand(B, M, 4, 4),
        torch.where(keep[:, None, None, None], T_pushed, state.T_hist),
    )
    new = FilterState(
        history=history,
        T_hist=T_hist,
        has_history=valid,
        misses=torch.where(observed, torch.zeros_like(state.misses), state.misses + 1),
        root=root,
    )
    return post, valid, new


def _accumulate_shape(post, prev: BodyGaussian, xi_I, fuse: torch.Tensor, hold: torch.Tensor) -> BodyGaussian:
    """β of one person over its track: where ``fuse``, the Kalman product of the last posterior's
    β (no growth: the shape does not change) and the image prior's; where ``hold`` (predicted
    rows), the last posterior's β unchanged. So β's variance only shrinks over a track."""
    S = ErrSlices.betas
    beta, lv = prev.mean.betas, prev.logvar[:, S]
    if xi_I is not None and fuse.any():
        gain = torch.sigmoid(lv - xi_I.logvar[:, S])
        fb = beta + gain * (xi_I.mean.betas - beta)
        flv = lv + torch.log1p(-gain.clamp(max=1 - 1e-7))
    else:
        fb, flv = beta, lv
    betas = torch.where(fuse[:, None], fb, torch.where(hold[:, None], beta, post.mean.betas))
    logvar = post.logvar.clone()
    logvar[:, S] = torch.where(fuse[:, None], flv, torch.where(hold[:, None], lv, post.logvar[:, S]))
    m = post.mean
    return BodyGaussian(BodyState(betas, m.theta, m.r_CH, m.q_CH), logvar)


def _world_root(model, state, xi_I, xi_M, observed, valid, T_k, post, cfg: FilterConfig, world: WorldContext):
    """The root position of the posteriors from the world root filter: predict every belief,
    update it with the motion model's displacement and, where observed, the image prior's root
    (a new person starts from it), then with the ground for every row with an estimate."""
    from ..body.joints import FOOT_IDS
    from ..body.lbs import joints45, pose_chain
    from ..geometry.rotations import quat_to_rotmat

    rc = cfg.root if world.depth_bias else dataclasses.replace(cfg.root, white_fraction=1.0, bias_drift=0.0)
    B = state.batch
    use_world = model.cfg.motion.use_world
    T = T_k if use_world else torch.eye(4, dtype=T_k.dtype).expand(B, 4, 4)
    has = state.has_history
    prev = state.root if state.root is not None else RootBelief.empty(B)
    b = RF.predict(prev, rc, ~observed & has, T[:, :3, 3])
    if xi_M is not None and rc.motion_velocity_sigma > 0:
        # the motion model's displacement from the last posterior's root, in W
        last_W = (state.T_hist[:, -1, :3, :3] @ state.history[-1].mean.r_CH[..., None])[..., 0] + state.T_hist[:, -1, :3, 3]
        if not use_world:
            last_W = state.history[-1].mean.r_CH
        m_W = (T[:, :3, :3] @ xi_M.mean.r_CH[..., None])[..., 0] + T[:, :3, 3]
        use = has & (observed | torch.tensor(rc.motion_velocity_in_gaps))
        b, _ = RF.velocity_measurement(b, (m_W - last_W).to(b.x.dtype), use, rc)
    if xi_I is not None and observed.any():
        rI, vI = xi_I.mean.r_CH, RF.root_var_C(xi_I.logvar)
        # no gate: the association already decided that the detection is this person's
        upd, _ = RF.image_measurement(b, rI, vI, T, observed & has, rc, float("inf"))
        b = RootBelief.where(observed & ~has, RF.birth(rI, vI, T, rc), upd)
    # the feet: offsets from the pelvis in W, from the posterior's posture and orientation
    m = post.mean
    j = joints45(world.body, pose_chain(world.body, m))
    R = T[:, :3, :3]
    off_W = (j[:, list(FOOT_IDS)] - j[:, :1]) @ R.transpose(1, 2)  # (B,6,3)
    world.foot_offsets = off_W
    up_W = (R @ quat_to_rotmat(m.q_CH))[:, :, 1]  # the body's y axis
    ground = world.ground if use_world else None
    normal = ground.normal.to(off_W.dtype).expand_as(up_W) if ground is not None else up_W
    low = off_W[torch.arange(B), (off_W * normal[:, None]).sum(-1).argmin(1)]  # the lowest sole point
    world.evidence = None
    if use_world and xi_I is not None:
        # the ground's evidence is the image's alone (the belief already leans on the ground:
        # fed back, the estimate would only confirm itself)
        rows = torch.nonzero(observed).flatten()
        img_W = (R @ xi_I.mean.r_CH[..., None])[..., 0] + T[:, :3, 3]
        # the true sole lies ``sole_clearance`` below the posture's (along the body's up axis)
        feet = img_W[rows] + low[rows] - rc.sole_clearance * up_W[rows]
        world.evidence = (rows, up_W[rows].double().numpy(), feet.double().numpy())
    if ground is not None:
        b, _ = RF.ground_measurement(b, low, world.ground, valid, rc)
    r_C, cov_C = RF.in_camera(b, T)
    world.root_cov = cov_C
    logvar = post.logvar.clone()
    S = ErrSlices.r_CH
    logvar[:, S] = torch.where(valid[:, None], torch.log(torch.diagonal(cov_C, dim1=1, dim2=2).clamp_min(1e-12)), logvar[:, S])
    r = torch.where(valid[:, None], r_C.to(m.r_CH.dtype), m.r_CH)
    return BodyGaussian(BodyState(m.betas, m.theta, r, m.q_CH), logvar), RootBelief.where(valid, b, prev)
