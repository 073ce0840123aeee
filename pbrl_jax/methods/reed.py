"""REED (Metcalf et al., CoRL 2023): reward learning with self-predictive, dynamics-aware
representations learned from unlabelled transitions.

The reward model takes the fusion architecture (``reward_model.architecture = "fusion"``,
``pbrl_jax.feedback.reward_model``): state and action encoders — one per member, as REED's ensemble
has (``reward_model.shared_encoder = False``, the preset's), or one shared by every member — feed
each member's trunk and tanh head. Before every ``train_interval``-th reward session (sessions 0,
k, 2k, … for k = ``train_interval``), ``epochs`` passes of the self-predictive objective train the
encoders and every member's trunk (with heads of REED's own, kept across sessions in the
hook's state) on ``transitions`` (s, a, s′) drawn from the learner's unlabelled data — PEBBLE's
replay buffer (uniform over its written rows), PrefPPO's rollout pool (uniform over the pool's
valid segments and their steps) — a ``holdout`` share of them kept out for a validation loss.
Then the session fits on preferences as usual (nothing frozen). Per member m and transition:

- prediction p = g_m(P_m(N_m(h_m(s, a)))), with h_m the member's trunk on the shared embedding
  of (s, a), N_m a linear next-state predictor (trunk width → ``reward_model.state_embed``), P_m
  a linear projector (→ ``projection_size``) and g_m (``distill`` only) a predictor head
  Linear(no bias) → batch norm → ReLU → Linear;
- target z = stop_gradient(P_m(φ(s′))), φ the shared state encoder (SimSiam style: the same
  encoder and projector, no momentum copy);
- ``distill``: −mean cos(p, z); ``contrast``: SimCLR's NT-Xent over the batch's 2B vectors
  {p} ∪ {z} at ``temperature`` (no predictor head);

summed over the members, each on its own shuffle of the transitions, one plain-SGD step per
minibatch at the traced ``learning_rate`` (REED's DMC setting: SGD, lr 1e-3).

The training runs in the learner's ``after_update`` hook of the iteration *before* the session
(``pbrl_jax.learners.hooks``): the reward model then reaches the session as it would right before
it; the data lack only that one iteration's rollout. The first training also sets the reward
model's input statistics from its transitions, and the hook declares the model
``reward_arrives_trained``, so the first session's re-standardisation preserves what was learned.

Differences from the reference (apple/ml-reed) are listed in docs/methods.md ("REED").
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from pbrl_jax.config import num_sessions
from pbrl_jax.config.components import Block, block, static, switched_on, traced
from pbrl_jax.feedback.buffers import ReplayBuffer
from pbrl_jax.feedback.reward_model import step_features
from pbrl_jax.learners.hooks import LearnerHook, register_learner_hook

VARIANTS = ("distill", "contrast")
OPTIMIZERS = ("sgd", "adam")  # reed.optimizer: REED's DMC scripts take SGD, its Meta-World ones Adam
_EPS = 1e-8  # torch.nn.CosineSimilarity's
_BN_EPS = 1e-5  # torch.nn.BatchNorm1d's


def _check(c, v) -> None:
    v.choice("reed.variant", VARIANTS)
    v.choice("reed.optimizer", OPTIMIZERS)
    v.positive("reed.projection_size", "reed.epochs", "reed.train_interval", "reed.batch_size",
               "reed.transitions", "reed.learning_rate", "reed.temperature")
    v.rule("reed.holdout", lambda h: 0.0 <= h < 1.0, "{name} must be in [0, 1), got {v!r}")
    if not switched_on(c, "reed"):
        return
    v.rel(("reed.enabled", "reward_model.architecture"), lambda: c.reward_model.architecture != "fusion",
          lambda: "reed.enabled needs reward_model.architecture = 'fusion' (the shared state and action "
                  f"encoders it trains), got {c.reward_model.architecture!r} (the 'reed' preset sets it)")
    r = c.reed
    train = lambda: r.transitions - round(r.transitions * r.holdout)
    v.rel(("reed.transitions", "reed.holdout", "reed.batch_size"), lambda: train() < r.batch_size,
          lambda: f"reed.transitions ({r.transitions}) less the held-out share ({r.holdout}) leaves "
                  f"{train()} training transitions, fewer than one reed.batch_size ({r.batch_size})")


@block("reed", learners=("ppo", "sac"), order=77, check=_check)
class REEDConfig(Block):
    """The ``reed`` block; its traced fields reach the hook as ``hp.extra["reed"]``."""

    enabled: bool = static(False)
    variant: str = static("distill")  # "distill" (SimSiam-style, REED's default) | "contrast" (SimCLR)
    # width of the space p and z are compared in (REED's state-vector models: 256)
    projection_size: int = static(256)
    epochs: int = static(20)  # passes over the training transitions per REED update (REED, walker: 20)
    train_interval: int = static(1)  # REED before every k-th session (REED's sfc_train_interval: 1)
    batch_size: int = static(64)  # transitions per member per SGD step (REED's walker scripts: 12)
    # transitions drawn per REED update (REED: the whole replay buffer; a fixed-size draw here)
    transitions: int = static(2048)
    holdout: float = static(0.2)  # share kept out for the validation loss (REED: 1 − training_split_size 0.8)
    learning_rate: float = traced(1e-3)  # plain SGD (REED's DMC scripts: SGD, 1e-3)
    # "sgd" (REED's DMC scripts) | "adam" (its Meta-World scripts: Adam at 5e-5 to 1e-4, a fresh
    # optimiser state every update, as REED builds a new trainer each time)
    optimizer: str = static("sgd")
    temperature: float = traced(0.5)  # contrast: the NT-Xent temperature (REED: 0.5 DMC, 0.1 door-open)


REEDHParams = REEDConfig.HParams  # learning_rate, temperature: float32 scalars


# --- the two objectives ---------------------------------------------------------------------------
def _safe_norm(x: jax.Array, floor: float) -> jax.Array:
    """max(‖x‖, floor) over the last axis, with a finite gradient at x = 0 (``jnp.linalg.norm``'s
    is NaN there)."""
    return jnp.sqrt(jnp.maximum(jnp.sum(x * x, axis=-1), floor**2))


def negative_cosine(p: jax.Array, z: jax.Array) -> jax.Array:
    """−mean over rows of cos(p, z) for ``[B, D]`` arrays (the distill loss; ``z`` the target)."""
    return -jnp.mean(jnp.sum(p * z, axis=-1) / (_safe_norm(p, _EPS) * _safe_norm(z, _EPS)))


def nt_xent(p: jax.Array, z: jax.Array, temperature: jax.Array) -> jax.Array:
    """SimCLR's NT-Xent of the pairs (p_i, z_i), ``[B, D]`` each: the 2B unit vectors
    f = normalise(p ⊕ z); row i's positive is its partner (i ± B), its negatives the other 2B − 2;
    cross-entropy of the positive against all 2B − 1 others at ``temperature``, mean over the 2B
    rows."""
    b = p.shape[0]
    f = jnp.concatenate([p, z], 0)
    f = f / _safe_norm(f, 1e-12)[:, None]  # torch.nn.functional.normalize's floor
    logits = (f @ f.T) / temperature
    logits = jnp.where(jnp.eye(2 * b, dtype=bool), -jnp.inf, logits)  # a row is not its own candidate
    partner = jnp.concatenate([jnp.arange(b) + b, jnp.arange(b)])
    log_p = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.mean(jnp.take_along_axis(log_p, partner[:, None], axis=-1))


class SPRHead(nn.Module):
    """REED's heads on one member: ``predict(h)`` = g(P(N(h))) (g only with ``predictor``),
    ``project(e)`` = P(e) for a state embedding ``e``."""

    state_embed: int
    projection: int
    predictor: bool

    def setup(self):
        self.next_state = nn.Dense(self.state_embed)  # N: trunk output → a state embedding
        self.projector = nn.Dense(self.projection)  # P
        if self.predictor:
            hidden = self.projection // 8 if self.projection > 16 else self.projection  # REED's rule
            self.pred_in = nn.Dense(hidden, use_bias=False)
            self.bn_scale = self.param("bn_scale", nn.initializers.ones, (hidden,))
            self.bn_bias = self.param("bn_bias", nn.initializers.zeros, (hidden,))
            self.pred_out = nn.Dense(self.projection)

    def project(self, e: jax.Array) -> jax.Array:
        return self.projector(e)

    def predict(self, h: jax.Array) -> jax.Array:
        q = self.projector(self.next_state(h))
        if not self.predictor:
            return q
        u = self.pred_in(q)  # batch norm with the batch's statistics (torch's training mode)
        u = (u - u.mean(0)) / jnp.sqrt(u.var(0) + _BN_EPS) * self.bn_scale + self.bn_bias
        return self.pred_out(nn.relu(u))

    def __call__(self, h: jax.Array, e: jax.Array):
        return self.predict(h), self.project(e)


@struct.dataclass
class REEDState:
    """REED's heads of every member (leaves ``[E, ...]``) and its updates so far."""

    heads: Any
    updates: jax.Array


def member_loss(rm, head: SPRHead, variant: str, params, head_params, x: jax.Array, next_obs: jax.Array,
                temperature: jax.Array) -> jax.Array:
    """One member's self-predictive loss on normalised ``x = s ⊕ a [B, d]`` and normalised next
    observations ``[B, o]`` (``params``: the member's reward params, ``{"shared", "member"}``)."""
    _, h = rm.member_features(params, x)
    p = head.apply(head_params, h, method=SPRHead.predict)
    target = head.apply(head_params, rm.encode_state(params, next_obs), method=SPRHead.project)
    z = jax.lax.stop_gradient(target)
    if variant == "distill":
        return negative_cosine(p, z)
    return nt_xent(p, z, temperature)


def total_loss(rm, head: SPRHead, variant: str, params, heads, x: jax.Array, next_obs: jax.Array,
               temperature: jax.Array) -> jax.Array:
    """Σ over members of ``member_loss``, member m on its own batch ``x[m] [B, d]``,
    ``next_obs[m] [B, o]``; ``params``: the reward model's, ``heads``: leaves ``[E, ...]``."""
    per = rm.map_members(lambda p, hp_, xm, nm: member_loss(rm, head, variant, p, hp_, xm, nm, temperature),
                         params, heads, x, next_obs)
    return per.sum()


@register_learner_hook("reed", enabled_by="reed")
class REED(LearnerHook):
    """The self-predictive updates before the sessions (see the module docstring)."""

    reward_arrives_trained = True  # the first session keeps what REED's first update learned
    sparse_metrics = ("reed_loss", "reed_valid_loss")

    @classmethod
    def applies(cls, ctx) -> bool:
        return ctx.learned

    def __init__(self, ctx):
        super().__init__(ctx)
        c, r = ctx.config, ctx.config.reed
        self.rm, self.variant, self.r = ctx.rm, r.variant, r
        if not self.rm.fusion:
            raise ValueError("REED needs the reward model's fusion architecture (reward_model.architecture)")
        self.head = SPRHead(c.reward_model.state_embed, r.projection_size, predictor=r.variant == "distill")
        # the learner's session schedule: sessions at first + k·every, k < num_sessions
        self.first = ctx.pretrain_end + c.feedback.get("first_session", 0)
        self.every, self.sessions = c.feedback.session_every, num_sessions(c)
        if self.first < 1:
            raise ValueError("REED trains in the iteration before each session, but the first session "
                             "is at iteration 0 (give the run random / pre-training steps, or "
                             "feedback.first_session)")
        self.n_valid = round(r.transitions * r.holdout)
        self.n_train = r.transitions - self.n_valid

    def _init_heads(self, key: jax.Array):
        h = jnp.zeros((2, self.rm.feature_dim))
        e = jnp.zeros((2, self.ctx.config.reward_model.state_embed))
        return jax.vmap(lambda k: self.head.init(k, h, e))(jax.random.split(key, self.rm.ensemble_size))

    def init(self) -> REEDState:
        return REEDState(heads=self._init_heads(jax.random.PRNGKey(0)), updates=jnp.zeros((), jnp.int32))

    def transitions(self, data, key: jax.Array):
        """``transitions`` (s ⊕ a ``[n, d]``, s′ ``[n, o]``) drawn from a replay buffer (PEBBLE) or a
        segment pool (PrefPPO: consecutive steps of its valid segments)."""
        n, o = self.r.transitions, self.rm.obs_dim
        if isinstance(data, ReplayBuffer):
            row, env = data.sample_index(key, n)
            return step_features(data.obs[row, env], data.action[row, env]), data.next_obs[row, env]
        key_seg, key_t = jax.random.split(key)
        slots = jnp.arange(data.capacity)
        usable = data.valid & (slots < data.count)
        seg = jax.random.categorical(key_seg, jnp.where(usable, 0.0, -jnp.inf), shape=(n,))
        t = jax.random.randint(key_t, (n,), 0, data.x.shape[1] - 1)
        return data.x[seg, t], data.x[seg, t + 1, :o]

    def train(self, reward, heads, data, hp: REEDHParams, key: jax.Array, first: jax.Array):
        """One REED update: (reward-model state, heads, train loss of the last epoch, validation
        loss), both losses per member."""
        rm, r, e, b = self.rm, self.r, self.rm.ensemble_size, self.r.batch_size
        key_data, key_split, key_epochs = jax.random.split(key, 3)
        x, next_obs = self.transitions(data, key_data)
        fresh = rm.set_normalizer(reward, x, jnp.ones(x.shape[0]), preserve=False)
        reward = jax.tree.map(lambda a, b_: jnp.where(first, a, b_), fresh, reward)
        xn = rm.normalize(reward, x)
        nn_ = rm.normalize(reward, step_features(next_obs, x[:, rm.obs_dim:]))[:, :rm.obs_dim]
        perm = jax.random.permutation(key_split, x.shape[0])
        train_idx, valid_idx = perm[:self.n_train], perm[self.n_train:]
        loss_fn = lambda p, h, xb, nb: total_loss(rm, self.head, self.variant, p, h, xb, nb, hp.temperature)
        grad_fn = jax.value_and_grad(loss_fn, argnums=(0, 1))
        steps = self.n_train // b

        adam = optax.scale_by_adam()  # torch.optim.Adam's defaults (betas 0.9, 0.999, eps 1e-8)

        def step_update(params, hs, gp, gh, opt):
            """One optimiser step along the gradient (SGD) or Adam's direction (``opt``: its state
            of (params, heads))."""
            grads = (gp, gh)
            direction, opt = (grads, opt) if self.r.optimizer == "sgd" else adam.update(grads, opt)
            params, hs = jax.tree.map(lambda w, d: w - hp.learning_rate * d, (params, hs), direction)
            return params, hs, opt

        def epoch(carry, k):
            order = jnp.argsort(jax.random.uniform(k, (e, self.n_train)), axis=-1)[:, :steps * b]
            batches = train_idx[order].reshape(e, steps, b).transpose(1, 0, 2)  # [steps, E, B]

            def step(carry, idx):
                params, hs, opt = carry
                loss, (gp, gh) = grad_fn(params, hs, xn[idx], nn_[idx])
                return step_update(params, hs, gp, gh, opt), loss

            carry, losses = jax.lax.scan(step, carry, batches)
            return carry, losses.mean()

        epoch_keys = jax.random.split(key_epochs, r.epochs)
        opt = adam.init((reward.params, heads)) if self.r.optimizer == "adam" else ()
        (params, heads, _), losses = jax.lax.scan(epoch, (reward.params, heads, opt), epoch_keys)
        valid_steps = self.n_valid // b
        if valid_steps:
            vb = valid_idx[:valid_steps * b].reshape(valid_steps, 1, b)
            vb = jnp.broadcast_to(vb, (valid_steps, e, b))  # every member on the same held-out batches
            valid = jax.lax.map(lambda idx: loss_fn(params, heads, xn[idx], nn_[idx]), vb).mean() / e
        else:
            valid = jnp.float32(jnp.nan)
        return reward._replace(params=params), heads, losses[-1] / e, valid

    def after_update(self, state: REEDState, reward, data, hp, key, it):
        k = it + 1 - self.first  # the next iteration's session, if it has one
        session = k // self.every
        due = (k >= 0) & (k % self.every == 0) & (session < self.sessions)
        due = due & (session % self.r.train_interval == 0)
        hp_reed = hp.extra["reed"]

        def run(reward, state):
            key_init, key_train = jax.random.split(key)
            first = state.updates == 0
            heads = jax.tree.map(lambda a, b: jnp.where(first, a, b), self._init_heads(key_init), state.heads)
            reward, heads, loss, valid = self.train(reward, heads, data, hp_reed, key_train, session == 0)
            return reward, REEDState(heads=heads, updates=state.updates + 1), loss, valid

        def skip(reward, state):
            return reward, state, jnp.float32(jnp.nan), jnp.float32(jnp.nan)

        reward, state, loss, valid = jax.lax.cond(due, run, skip, reward, state)
        return state, reward, {"reed_loss": loss, "reed_valid_loss": valid}
