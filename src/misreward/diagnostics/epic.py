"""EPIC distance (Gleave et al. 2020, "Quantifying differences in reward functions").

A reward here is a transition reward R(s, a, s') : (obs (B, S), act (B, A), next_obs (B, S)) -> (B,).
EPIC canonicalises each reward to remove potential shaping,

    C(R)(s, a, s') = R(s, a, s') + γ E[R(s', A, S')] − E[R(s, A, S')] − γ E[R(S, A, S')],

with A and S' drawn *independently* from the coverage set's action and next-state marginals (and S
from the same state samples as S', which makes the shaping cancel exactly on the sample), then takes
the Pearson distance sqrt((1 − ρ)/2) of C(R_a) and C(R_b) over the coverage transitions. The result
lies in [0, 1], is 0 for rewards equal up to positive scaling and shaping, and 1 for R vs −R.

Our tasks' per-step features of step t already describe (s_{t+1}, a_t), so a feature reward becomes
R(s, a, s') = r(features(s', a)) (``feature_reward``); such a reward ignores s, its expectations are
the same for every state, and EPIC reduces to the Pearson distance of the per-step rewards over the
coverage distribution (computed without the per-state loop).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import stats

from misreward.diagnostics._util import as_finite, pearson, valid_steps
from misreward.errors import check

TransitionReward = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class EpicResult:
    distance: float
    low: float  # bootstrap percentile interval of the distance
    high: float
    ci: float
    n_transitions: int
    n_mean_samples: int
    gamma: float
    bootstrap: int

    def to_dict(self) -> dict:
        return asdict(self)

    def __getitem__(self, key):  # dict-style access: result["distance"]
        return getattr(self, key)


def _reward(reward: TransitionReward, obs, act, next_obs, name: str) -> np.ndarray:
    out = np.asarray(reward(obs, act, next_obs), dtype=np.float64).reshape(-1)
    check(out.shape == (len(obs),), f"{name} must map B transitions to (B,) rewards; got {out.size} values for B={len(obs)}")
    check(bool(np.isfinite(out).all()), f"{name} returned NaN or inf on {int((~np.isfinite(out)).sum())} transitions")
    return out


def _mean_over_samples(reward, states, mean_act, mean_next, name, chunk=1 << 18) -> np.ndarray:
    """E_{A, S'}[R(x, A, S')] for every row x of ``states``, over the fixed (A, S') samples."""
    m = len(mean_act)
    out = np.empty(len(states))
    per = max(1, chunk // m)
    for s in range(0, len(states), per):
        xs = states[s:s + per]
        r = _reward(reward, np.repeat(xs, m, axis=0), np.tile(mean_act, (len(xs), 1)),
                    np.tile(mean_next, (len(xs), 1)), name)
        out[s:s + len(xs)] = r.reshape(len(xs), m).mean(1)
    return out


def canonicalize(reward: TransitionReward, obs, act, next_obs, mean_act, mean_next, gamma: float,
                 name: str = "reward") -> np.ndarray:
    """Sample-based canonical reward C(R) on the coverage transitions (see the module docstring)."""
    r = _reward(reward, obs, act, next_obs, name)
    if getattr(reward, "ignores_obs", False):
        # E[R(x, A, S')] does not depend on x: the three terms collapse to one constant.
        c = _reward(reward, mean_next, mean_act, mean_next, name).mean()
        return r + gamma * c - c - gamma * c
    states = np.concatenate([obs, next_obs, mean_next])
    uniq, inverse = np.unique(states, axis=0, return_inverse=True)  # rollouts repeat states (s' of t = s of t+1)
    means = _mean_over_samples(reward, uniq, mean_act, mean_next, name)[inverse.reshape(-1)]
    n = len(obs)
    m_obs, m_next, m_s = means[:n], means[n:2 * n], means[2 * n:]
    return r + gamma * m_next - m_obs - gamma * m_s.mean()


def pearson_distance(a: np.ndarray, b: np.ndarray) -> float:
    """sqrt((1 − ρ)/2); two constant rewards are equivalent (0), one constant one is uncorrelated."""
    const_a, const_b = np.ptp(a) <= 1e-12 * max(1.0, np.abs(a).max()), np.ptp(b) <= 1e-12 * max(1.0, np.abs(b).max())
    if const_a and const_b:
        return 0.0
    rho = min(1.0, max(-1.0, pearson(a, b)))
    return float(np.sqrt(max(0.0, (1.0 - rho) / 2.0)))


def epic_distance(reward_a: TransitionReward, reward_b: TransitionReward, obs, act, next_obs, gamma: float = 0.99,
                  n_samples: int | None = 4096, n_mean_samples: int = 256, bootstrap: int = 1000, ci: float = 0.95,
                  seed: int = 0) -> EpicResult:
    """EPIC distance of two transition rewards on the coverage transitions (obs, act, next_obs).

    ``n_samples``: coverage transitions used (a seeded subsample; None: all). ``n_mean_samples``:
    independent (A, S') draws for the expectations. ``bootstrap``: resamples of the coverage
    transitions for the ``ci`` percentile interval (0: no interval, low = high = distance).
    """
    obs = as_finite(obs, "obs", ndim=(1, 2))
    act = as_finite(act, "act", ndim=(1, 2))
    next_obs = as_finite(next_obs, "next_obs", ndim=(1, 2))
    obs, act, next_obs = (a.reshape(len(a), -1) for a in (obs, act, next_obs))
    n = len(obs)
    check(len(act) == n and len(next_obs) == n, f"obs, act and next_obs must hold the same number of transitions; got {n}, {len(act)}, {len(next_obs)}")
    check(obs.shape[1] == next_obs.shape[1], f"obs and next_obs must have the same width; got {obs.shape[1]} and {next_obs.shape[1]}")
    check(n >= 3, f"EPIC needs at least 3 coverage transitions; got {n}")
    check(0.0 <= gamma <= 1.0, f"gamma must be in [0, 1]; got {gamma}")
    check(n_mean_samples >= 1 and bootstrap >= 0 and 0 < ci < 1, "need n_mean_samples >= 1, bootstrap >= 0 and 0 < ci < 1")
    rng = np.random.default_rng(seed)
    if n_samples is not None and n > n_samples:
        keep = rng.choice(n, n_samples, replace=False)
        obs, act, next_obs, n = obs[keep], act[keep], next_obs[keep], n_samples
    # Independent draws: actions and next states from their own marginals, not paired.
    mean_act = act[rng.integers(0, n, n_mean_samples)]
    mean_next = next_obs[rng.integers(0, n, n_mean_samples)]
    ca = canonicalize(reward_a, obs, act, next_obs, mean_act, mean_next, gamma, "reward_a")
    cb = canonicalize(reward_b, obs, act, next_obs, mean_act, mean_next, gamma, "reward_b")
    d = pearson_distance(ca, cb)
    low = high = d
    if bootstrap:  # resampling transitions, the pairs of canonical rewards kept together
        interval = stats.bootstrap((ca, cb), pearson_distance, n_resamples=bootstrap, paired=True, vectorized=False,
                                   batch=64, confidence_level=ci, method="percentile", rng=rng).confidence_interval
        low, high = float(interval.low), float(interval.high)
    return EpicResult(d, low, high, ci, n, n_mean_samples, gamma, bootstrap)


# -- our per-step feature rewards ------------------------------------------------------------
def feature_reward(reward: Callable[[np.ndarray], np.ndarray], action_columns: Sequence[int], dim: int) -> TransitionReward:
    """R(s, a, s') = reward(features) where step features hold s' in the non-action columns and a in
    ``action_columns`` (in the positions of the full ``dim``-wide vector); s is ignored."""
    action_columns = np.asarray(action_columns, dtype=np.int64)
    state_columns = np.setdiff1d(np.arange(dim), action_columns)

    def transition_reward(obs, act, next_obs):
        f = np.empty((len(next_obs), dim), dtype=np.float32)
        f[:, state_columns] = next_obs
        f[:, action_columns] = act
        return np.asarray(reward(f), dtype=np.float64).reshape(-1)

    transition_reward.ignores_obs = True
    return transition_reward


def transitions(features, lengths=None, action_columns: Sequence[int] = ()):
    """(obs, act, next_obs) from per-step features (N, T, D): step t gives a_t and s_{t+1}; s_t comes
    from step t−1, so each trajectory's first step (whose s_0 is not recorded) is dropped."""
    x = as_finite(features, "features", ndim=3)
    n, t, d = x.shape
    check(t >= 2, f"need trajectories of at least 2 steps to form transitions; got {t}")
    action_columns = np.asarray(action_columns, dtype=np.int64)
    check(bool(((action_columns >= 0) & (action_columns < d)).all()), f"action columns {action_columns.tolist()} out of range for {d} features")
    state_columns = np.setdiff1d(np.arange(d), action_columns)
    lens = np.full(n, t) if lengths is None else np.asarray(lengths)
    prev, cur = valid_steps(x[:, :-1], lens - 1), valid_steps(x[:, 1:], lens - 1)
    return prev[:, state_columns], cur[:, action_columns], cur[:, state_columns]
