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

import math
from dataclasses import dataclass

import torch

from ..geometry import se3
from .gaussian import BodyGaussian


@dataclass
class FilterConfig:
    max_age: int = 45  # frames a person without an observation is predicted before it is lost
    reacquire_gap: int = 2  # unobserved frames after which an observation restarts the history
    prediction_growth: float = 0.02  # the least relative variance growth of a prediction step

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

    @staticmethod
    def empty(batch: int, M: int) -> FilterState:
        """B persons nobody has seen yet (placeholder histories: a neutral body 3 m ahead)."""
        from ..body.state import ERR_DIM, BodyState

        g = BodyGaussian(BodyState.neutral(batch, depth=3.0), torch.zeros(batch, ERR_DIM))
        return FilterState(
            history=[g] * M,
            T_hist=torch.eye(4).expand(batch, M, 4, 4).clone(),
            has_history=torch.zeros(batch, dtype=torch.bool),
            misses=torch.zeros(batch, dtype=torch.long),
        )

    @property
    def batch(self) -> int:
        return int(self.misses.shape[0])

    def rows(self, idx) -> FilterState:
        """The persons ``idx`` (an index list, slice or mask)."""
        return FilterState(
            [g.map(lambda a: a[idx]) for g in self.history], self.T_hist[idx], self.has_history[idx], self.misses[idx]
        )

    @staticmethod
    def cat(states: list[FilterState]) -> FilterState:
        M = len(states[0].history)
        return FilterState(
            [BodyGaussian.cat([s.history[j] for s in states]) for j in range(M)],
            torch.cat([s.T_hist for s in states]),
            torch.cat([s.has_history for s in states]),
            torch.cat([s.misses for s in states]),
        )

    def state_dict(self) -> dict:
        """Tensors only (for ``torch.load(weights_only=True)``)."""
        return {
            "history": [_gaussian_dict(g) for g in self.history],
            "T_hist": self.T_hist,
            "has_history": self.has_history,
            "misses": self.misses,
        }

    @staticmethod
    def from_state_dict(d: dict) -> FilterState:
        return FilterState([_gaussian_from(h) for h in d["history"]], d["T_hist"], d["has_history"], d["misses"])


def _gaussian_dict(g: BodyGaussian) -> dict:
    m = g.mean
    return {"betas": m.betas, "theta": m.theta, "r_CH": m.r_CH, "q_CH": m.q_CH, "logvar": g.logvar}


def _gaussian_from(d: dict) -> BodyGaussian:
    from ..body.state import BodyState

    return BodyGaussian(BodyState(d["betas"], d["theta"], d["r_CH"], d["q_CH"]), d["logvar"])


def motion_prior(model, state: FilterState, T_k: torch.Tensor) -> BodyGaussian:
    """ξ_M (B) in C_k of every person (meaningless where ``state.has_history`` is False);
    T_k (B,4,4) the current camera poses T_WC."""
    return model.motion_model(state.history, state.T_hist, T_k)


def predicted(xi_M: BodyGaussian, state: FilterState, T_k: torch.Tensor, cfg: FilterConfig) -> BodyGaussian:
    """The posterior of a frame without an observation: the motion prior, whose variance cannot
    fall below the previous posterior's (moved into the current camera) grown by
    ``prediction_growth`` — a prediction without a measurement never gains certainty."""
    prev_k = state.history[-1].transformed(se3.inverse(T_k) @ state.T_hist[:, -1])
    floor = prev_k.logvar + math.log1p(cfg.prediction_growth)
    return BodyGaussian(xi_M.mean, torch.maximum(xi_M.logvar, floor))


def step(
    model,
    state: FilterState,
    xi_I: BodyGaussian | None,
    observed: torch.Tensor,
    T_k: torch.Tensor,
    cfg: FilterConfig,
    xi_M: BodyGaussian | None = None,
) -> tuple[BodyGaussian, torch.Tensor, FilterState]:
    """One frame for B persons.

    xi_I: the image priors (B; rows where ``observed`` is False are ignored, None when no row
    is observed); observed (B,) bool; T_k (B,4,4) camera poses T_WC of this frame; xi_M: the
    motion priors if already computed (the tracker needs them for association).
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
    )
    return post, valid, new
