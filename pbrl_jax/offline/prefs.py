"""Offline preference labels and the offline-PbRL losses (IPL, CPL), as pure functions. No
learner uses them yet (docs/offline.md says what is left).

Labels: ``segment_pairs`` draws pairs of H-step segments from a dataset's episodes (host, NumPy;
a segment never crosses an episode end), and ``label_pairs`` has a B-Pref teacher
(``feedback.teachers``, every field traced, as online) label them on their true rewards, with
the margin the online trainer uses: the mean true return of the segments asked.

Losses, with y = P(σ¹ ≻ σ⁰) ∈ [0, 1] per pair and per-step arrays ``[Q, 2, H]``:

- **Bradley–Terry** on segment scores S⁰, S¹: −y log σ(S¹ − S⁰) − (1 − y) log σ(S⁰ − S¹).
- **IPL** (Hejna & Sadigh 2023): no reward model; the reward a Q-function implies by the
  inverse Bellman operator, r̂(s, a) = Q(s, a) − γ (1 − d) V(s'), scored S = Σₜ r̂ₜ and fitted by
  Bradley–Terry, plus λ E[r̂²] (IPL's regulariser on the implied reward); V is fitted by IQL's
  expectile loss and the policy by IQL's weighted regression, as in IPL-IQL.
- **CPL** (Hejna et al. 2024): no RL; the policy's own discounted log-likelihood is the score,
  S = α Σₜ γᵗ log π(aₜ | sₜ), in a Bradley–Terry loss whose disliked segment's score is scaled
  by CPL's conservative bias λ ∈ (0, 1]: −y log σ(S¹ − λ S⁰) − (1 − y) log σ(S⁰ − λ S¹)
  (λ = 1: plain Bradley–Terry); CPL's paper adds a BC term on the data, −E[log π].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pbrl_jax.feedback import teachers
from pbrl_jax.offline.dataset import Dataset


def segment_pairs(data: Dataset, num_pairs: int, horizon: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``num_pairs`` pairs of ``horizon``-step segments, each drawn uniformly over the (episode,
    start) places a whole segment fits: ``obs [Q, 2, H, o]``, ``next_obs``, ``action [Q, 2, H, a]``,
    ``reward [Q, 2, H]`` (true: for the teacher), ``terminal [Q, 2, H]``."""
    places = [(i, t) for i, e in enumerate(data.episodes) for t in range(len(e) - horizon + 1)]
    if not places:
        raise ValueError(f"no episode of the dataset has {horizon} steps")
    pick = np.random.default_rng(seed).integers(0, len(places), size=(num_pairs, 2))
    out = {k: [] for k in ("obs", "next_obs", "action", "reward", "terminal")}
    for i, t in (places[j] for j in pick.ravel()):
        e, s = data.episodes[i], slice(t, t + horizon)
        out["obs"].append(e.observations[s])
        out["next_obs"].append(e.observations[t + 1: t + 1 + horizon])
        out["action"].append(e.actions[s])
        out["reward"].append(e.rewards[s])
        out["terminal"].append(e.terminations[s].astype(np.float32))
    return {k: np.stack(v).reshape((num_pairs, 2) + np.shape(v[0])) for k, v in out.items()}


def label_pairs(key: jax.Array, params: teachers.TeacherParams, reward: jax.Array):
    """A B-Pref teacher's labels of pairs with true rewards ``[Q, 2, H]``: (y ``[Q]``, labelled
    ``[Q]``), the margin being the mean true return of the 2Q segments."""
    margin = reward.sum(-1).mean()
    return teachers.label(key, params, reward[:, 0], reward[:, 1], margin)


def bradley_terry_loss(score: jax.Array, y: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Mean over labelled pairs of the Bradley–Terry loss of segment scores ``[Q, 2]``."""
    return biased_bradley_terry_loss(score, y, 1.0, mask)


def biased_bradley_terry_loss(score: jax.Array, y: jax.Array, bias: jax.Array | float,
                              mask: jax.Array | None = None) -> jax.Array:
    """CPL's form: −y log σ(S¹ − λ S⁰) − (1 − y) log σ(S⁰ − λ S¹), mean over ``mask``."""
    s0, s1 = score[:, 0], score[:, 1]
    loss = y * jax.nn.softplus(-(s1 - bias * s0)) + (1.0 - y) * jax.nn.softplus(-(s0 - bias * s1))
    mask = jnp.ones_like(loss) if mask is None else mask.astype(loss.dtype)
    return (loss * mask).sum() / jnp.maximum(mask.sum(), 1.0)


def ipl_implicit_reward(q: jax.Array, v_next: jax.Array, terminal: jax.Array, gamma: jax.Array) -> jax.Array:
    """r̂ = Q(s, a) − γ (1 − d) V(s'), elementwise."""
    return q - gamma * (1.0 - terminal) * v_next


def ipl_loss(q: jax.Array, v_next: jax.Array, terminal: jax.Array, y: jax.Array, gamma: jax.Array,
             reg: jax.Array | float, mask: jax.Array | None = None) -> jax.Array:
    """IPL's preference loss on ``[Q, 2, H]`` arrays: Bradley–Terry on Σₜ r̂ₜ plus ``reg`` E[r̂²]."""
    r = ipl_implicit_reward(q, v_next, terminal, gamma)
    return bradley_terry_loss(r.sum(-1), y, mask) + reg * (r**2).mean()


def cpl_score(log_prob: jax.Array, alpha: jax.Array | float, gamma: jax.Array | float) -> jax.Array:
    """α Σₜ γᵗ log π(aₜ | sₜ) over the last axis (H steps)."""
    h = log_prob.shape[-1]
    return alpha * (log_prob * gamma ** jnp.arange(h, dtype=log_prob.dtype)).sum(-1)


def cpl_loss(log_prob: jax.Array, y: jax.Array, alpha: jax.Array | float, gamma: jax.Array | float,
             bias: jax.Array | float, mask: jax.Array | None = None) -> jax.Array:
    """CPL's loss on per-step log-likelihoods ``[Q, 2, H]`` of the two segments."""
    return biased_bradley_terry_loss(cpl_score(log_prob, alpha, gamma), y, bias, mask)
