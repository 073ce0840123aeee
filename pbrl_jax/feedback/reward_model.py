"""Reward-model ensemble trained with the Bradley–Terry preference loss.

Each member maps one step's features ``x = obs ⊕ action`` to a reward in (-1, 1) (tanh head,
as in PEBBLE/B-Pref). The E members are one module's parameters stacked on a leading axis and
applied with ``jax.vmap``: ``apply`` on shared inputs ``[..., d]`` returns ``[E, ...]``; the
update gives every member its own minibatch (``[E, B, 2, H, d]``), as B-Pref gives each member its
own shuffle of the data.

Inputs are standardised with a mean/std that ``set_normalizer`` takes from the data (the trainer
calls it with the recent-segment pool before each fit): raw features mix scales (joint velocities
of ~2 next to positions of ~0.05 m), and without it the ensemble generalises far worse from a few
hundred labels. (B-Pref feeds raw features; standardising is our addition, built so that it can
neither blow up nor silently change the learned reward:)

- A feature whose std is below ``std_floor`` is *not scaled* (σ = 1, only centred): features
  that a random policy never moves (a cube's height and orientation, a goal's z) would otherwise
  get σ ≈ 0 and turn the first tipped or lifted cube into z-scores of 10–100, saturating the
  tanh head on exactly the task-relevant states. Standardised inputs are clipped to
  ±``input_clip`` (as the PPO observation normaliser does).
- How each session's re-fitted statistics meet the learned reward is ``reward_model.renormalize``
  (``feedback.RENORMALIZE``): ``refit`` (the default: re-standardise, then fit; the step alone
  moves r̂), ``preserve`` (the first layer's kernel rows and bias of every member are rescaled so
  that r̂ is unchanged by the re-fit alone, ``preserve_function``) or ``freeze`` (the first
  session's statistics are kept). The README's "Methods" section has the measured trade-off.

``compute_dtype`` "bfloat16" runs every member's matmuls and activations in bf16 (parameters,
optimiser state, inputs' standardisation, segment sums and the loss stay float32): mixed
precision for the GPU, where the fit's small sequential Adam steps dominate a PrefPPO session.

``architecture`` "fusion" (REED's, ``pbrl_jax.methods.reed``) splits a step's features into the
observation and the action: a state encoder (one dense layer to ``state_embed`` units) and an
action encoder (to ``action_embed``), both with the model's activation and **shared by every
member** (one copy of their parameters, ``params["shared"]``; with ``shared_encoder=False`` one copy
per member, leaves ``[E, ...]``: REED's layout), feed each member's own trunk and tanh head
(``params["members"]``, leaves ``[E, ...]``). The default "mlp" is the one MLP per
member above, its parameters and outputs unchanged.

Bradley–Terry on segment sums R⁰, R¹:  P(σ¹ ≻ σ⁰) = sigmoid(R¹ − R⁰).
Loss = cross-entropy against a soft label y ∈ [0, 1] (y = 1: σ¹ preferred, 0.5: equal).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from pbrl_jax.agents.networks import ACTIVATIONS, MLP, with_learning_rate
from pbrl_jax.config.components import PBRL_LEARNERS, Block, block, static, traced

STD_FLOOR = 1e-2  # features with a smaller std (in their own units) are centred, not scaled
INPUT_CLIP = 10.0  # standardised inputs are clipped to ± this
COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}  # reward_model.compute_dtype
ARCHITECTURES = ("mlp", "fusion")  # reward_model.architecture
_DENSE_INIT = nn.initializers.variance_scaling(2.0, "fan_in", "uniform")  # as agents.networks.MLP's layers


class StateActionEncoder(nn.Module):
    """The fusion architecture's shared input layer: ``x = obs ⊕ action`` (normalised) →
    act(Dense(obs)) ⊕ act(Dense(action)), ``[..., state_embed + action_embed]``."""

    obs_dim: int
    state_embed: int
    action_embed: int
    activation: Any = nn.leaky_relu
    dtype: Any = None

    def setup(self):
        self.state = nn.Dense(self.state_embed, kernel_init=_DENSE_INIT, dtype=self.dtype)
        self.action = nn.Dense(self.action_embed, kernel_init=_DENSE_INIT, dtype=self.dtype)

    def encode_state(self, obs: jax.Array) -> jax.Array:
        return self.activation(self.state(obs))

    def __call__(self, x: jax.Array) -> jax.Array:
        o = self.obs_dim
        return jnp.concatenate([self.encode_state(x[..., :o]), self.activation(self.action(x[..., o:]))], -1)


class FusionMember(nn.Module):
    """One member of the fusion architecture on an embedding ``e``: the trunk (``hidden`` dense
    layers) and the tanh head. Returns (reward ``[...]``, the trunk's last activation ``h``)."""

    hidden: tuple[int, ...]
    activation: Any = nn.leaky_relu
    dtype: Any = None

    @nn.compact
    def __call__(self, e: jax.Array) -> tuple[jax.Array, jax.Array]:
        for width in self.hidden:
            e = self.activation(nn.Dense(width, kernel_init=_DENSE_INIT, dtype=self.dtype)(e))
        return nn.tanh(nn.Dense(1, kernel_init=_DENSE_INIT, dtype=self.dtype)(e))[..., 0], e


def step_features(obs: jax.Array, action: jax.Array) -> jax.Array:
    """Reward-model input of a step: obs ⊕ action (``[..., o + a]``)."""
    return jnp.concatenate([obs, action], axis=-1)


def pearson(a: jax.Array, b: jax.Array) -> jax.Array:
    """Pearson correlation of two same-shaped arrays over all their elements (float32 scalar;
    NaN if either is constant). The training metrics' measure of how well the reward a learner
    is trained on tracks the true one (``train_reward_corr``, ``batch_reward_corr``): a reward
    model can rank its labelled pairs right and still pay the policy for the wrong states."""
    a = a.ravel().astype(jnp.float32) - a.mean()
    b = b.ravel().astype(jnp.float32) - b.mean()
    return (a * b).sum() / jnp.sqrt((a * a).sum() * (b * b).sum())


class RewardModelState(NamedTuple):
    params: Any  # member params, every leaf [E, ...]
    opt_state: Any  # optax state of the stacked params
    x_mean: jax.Array  # [d] input normalisation (set from the segment pool each session)
    x_std: jax.Array  # [d] (1 for features below the std floor)


class RewardModel:
    """Pure-function ensemble: ``init``, ``apply``, ``predict``, ``loss``, ``update``.

    Static: ensemble size, widths, activation, batch size, std floor, input clip, compute dtype
    (``COMPUTE_DTYPES``; every member's output is float32 whatever it is), architecture
    (``ARCHITECTURES``; "fusion" needs ``obs_dim`` and takes ``state_embed``, ``action_embed``). Traced: the
    learning rate (``update`` takes it as an argument; the optimiser state carries it via
    ``optax.inject_hyperparams``).
    """

    def __init__(self, input_dim: int, ensemble_size: int = 3, hidden: tuple[int, ...] = (256, 256, 256),
                 activation: str = "leaky_relu", batch_size: int = 128, std_floor: float = STD_FLOOR,
                 input_clip: float = INPUT_CLIP, compute_dtype: str = "float32", architecture: str = "mlp",
                 obs_dim: int | None = None, state_embed: int = 20, action_embed: int = 10,
                 shared_encoder: bool = True):
        self.input_dim = input_dim
        self.ensemble_size = ensemble_size
        self.batch_size = batch_size
        self.std_floor, self.input_clip = std_floor, input_clip
        if compute_dtype not in COMPUTE_DTYPES:
            raise ValueError(f"compute_dtype must be one of {sorted(COMPUTE_DTYPES)}, got {compute_dtype!r}")
        if architecture not in ARCHITECTURES:
            raise ValueError(f"architecture must be one of {ARCHITECTURES}, got {architecture!r}")
        self.fusion = architecture == "fusion"
        self.shared_encoder = shared_encoder  # fusion: one encoder for all members, or one each (REED's)
        self.obs_dim = obs_dim
        act, dtype = ACTIVATIONS[activation], COMPUTE_DTYPES[compute_dtype]
        if self.fusion:
            if obs_dim is None or not 0 < obs_dim < input_dim:
                raise ValueError(f"the fusion architecture needs 0 < obs_dim < input_dim ({input_dim}), "
                                 f"got {obs_dim}")
            self.encoder = StateActionEncoder(obs_dim, state_embed, action_embed, activation=act, dtype=dtype)
            self.member = FusionMember(tuple(hidden), activation=act, dtype=dtype)
            self.embed_dim = state_embed + action_embed
            self.feature_dim = hidden[-1] if hidden else self.embed_dim  # the trunk's output width
        else:
            mlp = MLP(hidden=tuple(hidden), out_dim=1, activation=act, dtype=dtype)
            self.net = nn.Sequential([mlp, nn.tanh])
        self.tx = optax.inject_hyperparams(optax.adam)(learning_rate=3e-4)

    @classmethod
    def from_config(cls, input_dim: int, c, obs_dim: int | None = None) -> RewardModel:
        """The model of a config's ``reward_model`` block (``obs_dim``: how many of the
        ``input_dim`` features are the observation; the fusion architecture needs it)."""
        return cls(input_dim, ensemble_size=c.ensemble_size, hidden=tuple(c.hidden), activation=c.activation,
                   batch_size=c.batch_size, std_floor=c.std_floor, input_clip=c.input_clip,
                   compute_dtype=c.compute_dtype, architecture=c.get("architecture", "mlp"), obs_dim=obs_dim,
                   state_embed=c.get("state_embed", 20), action_embed=c.get("action_embed", 10),
                   shared_encoder=c.get("shared_encoder", True))

    def rewards(self, params: Any, x: jax.Array) -> jax.Array:
        """One member's per-step rewards (float32) of normalised features ``x [N, d]`` → ``[N]``
        (``params``: one member's, as ``map_members`` passes them)."""
        if self.fusion:
            return self.member_features(params, x)[0]
        return self.net.apply(params, x)[..., 0].astype(jnp.float32)

    def member_features(self, params: Any, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Fusion only: one member's (rewards ``[N]`` float32, trunk output ``[N, feature_dim]``)
        of normalised features ``x [N, d]``."""
        r, h = self.member.apply(params["member"], self.encoder.apply(params["shared"], x))
        return r.astype(jnp.float32), h

    def encode_state(self, params: Any, obs: jax.Array) -> jax.Array:
        """Fusion only: the shared state encoder on normalised observations ``[N, o]``."""
        return self.encoder.apply(params["shared"], obs, method=StateActionEncoder.encode_state)

    def map_members(self, fn, params: Any, *args):
        """``fn(member params, *args)`` of every member, ``jax.vmap``-ed over the member axis of
        ``params`` and of ``args`` (their leading axis). With the fusion architecture a member's
        params are ``{"shared": …, "member": …}``: the shared encoder is one copy, broadcast (its
        gradient sums every member's), or, with ``shared_encoder=False``, one per member (a member
        axis, vmapped like the trunks: REED's own layout)."""
        if not self.fusion:
            return jax.vmap(fn)(params, *args)
        if not self.shared_encoder:
            return jax.vmap(lambda s, m, *a: fn({"shared": s, "member": m}, *a))(
                params["shared"], params["members"], *args)
        shared = params["shared"]
        return jax.vmap(lambda m, *a: fn({"shared": shared, "member": m}, *a))(params["members"], *args)

    def init(self, key: jax.Array, learning_rate: jax.Array) -> RewardModelState:
        dummy = jnp.zeros((1, self.input_dim))
        if self.fusion:
            key_shared, key = jax.random.split(key)
            members = jax.vmap(lambda k: self.member.init(k, jnp.zeros((1, self.embed_dim))))(
                jax.random.split(key, self.ensemble_size))
            if self.shared_encoder:
                encoder = self.encoder.init(key_shared, dummy)
            else:
                encoder = jax.vmap(lambda k: self.encoder.init(k, dummy))(
                    jax.random.split(key_shared, self.ensemble_size))
            params = {"shared": encoder, "members": members}
        else:
            keys = jax.random.split(key, self.ensemble_size)
            params = jax.vmap(lambda k: self.net.init(k, dummy))(keys)
        opt_state = with_learning_rate(self.tx.init(params), learning_rate)
        return RewardModelState(params=params, opt_state=opt_state,
                                x_mean=jnp.zeros(self.input_dim), x_std=jnp.ones(self.input_dim))

    def set_normalizer(self, state: RewardModelState, x: jax.Array, weights: jax.Array,
                       preserve: jax.Array | bool = True) -> RewardModelState:
        """Standardise inputs by the weighted mean/std of ``x [N, ..., d]`` (``weights [N]``).

        Features with std < ``std_floor`` get σ = 1. With ``preserve`` (traced bool; the trainer
        passes False before the first fit, when there is nothing to preserve) the first layer of
        every member is rescaled so that ``apply`` gives the same rewards as before for inputs
        inside the clip range of both statistics: with z = (x − μ)/σ and z' = (x − μ')/σ',
        ``z W + b = z' W' + b'`` for ``W'ᵢ = Wᵢ σ'ᵢ/σᵢ`` and ``b' = b + Σᵢ Wᵢ (μ'ᵢ − μᵢ)/σᵢ``.
        """
        chex.assert_equal(x.shape[-1], self.input_dim)
        w = jnp.broadcast_to(weights.reshape(weights.shape + (1,) * (x.ndim - weights.ndim)),
                             x.shape[:-1] + (1,)).astype(jnp.float32)
        total = jnp.maximum(w.sum(), 1.0)
        axes = tuple(range(x.ndim - 1))
        mean = (x * w).sum(axes) / total
        std = jnp.sqrt((((x - mean) ** 2) * w).sum(axes) / total)
        std = jnp.where(std < self.std_floor, 1.0, std)
        if self.fusion:
            params = self._preserve_fusion(state, mean, std, preserve)
            return state._replace(params=params, x_mean=mean, x_std=std)
        first = state.params["params"]["layers_0"]["Dense_0"]  # kernel [E, d, h], bias [E, h]
        scale = std / state.x_std  # [d]
        shift = (mean - state.x_mean) / state.x_std  # [d]
        kernel = jnp.where(preserve, first["kernel"] * scale[None, :, None], first["kernel"])
        bias = jnp.where(preserve, first["bias"] + jnp.einsum("d,edh->eh", shift, first["kernel"]),
                         first["bias"])
        layers = {**state.params["params"]["layers_0"], "Dense_0": {"kernel": kernel, "bias": bias}}
        params = {**state.params, "params": {**state.params["params"], "layers_0": layers}}
        return state._replace(params=params, x_mean=mean, x_std=std)

    def _preserve_fusion(self, state: RewardModelState, mean, std, preserve):
        """``set_normalizer``'s rescaling for the fusion architecture: the state and action
        encoders' kernels ``[o, ·]``, ``[a, ·]`` (``[E, o, ·]``, ``[E, a, ·]``, one per member) are
        the first layer."""
        scale, shift, o = std / state.x_std, (mean - state.x_mean) / state.x_std, self.obs_dim
        enc = state.params["shared"]["params"]
        new = {}
        for name, part in (("state", slice(0, o)), ("action", slice(o, None))):
            k, b = enc[name]["kernel"], enc[name]["bias"]
            new[name] = {"kernel": jnp.where(preserve, k * scale[part][:, None], k),
                         "bias": jnp.where(preserve, b + shift[part] @ k, b)}
        return {**state.params, "shared": {**state.params["shared"], "params": {**enc, **new}}}

    def normalize(self, state: RewardModelState, x: jax.Array) -> jax.Array:
        """Standardised, clipped features ``[..., d]``."""
        return jnp.clip((x - state.x_mean) / state.x_std, -self.input_clip, self.input_clip)

    def apply(self, state: RewardModelState, x: jax.Array) -> jax.Array:
        """Per-step rewards of every member. ``x [..., d]`` (raw features) → ``[E, ...]``."""
        flat = self.normalize(state, x.reshape(-1, x.shape[-1]))
        out = self.map_members(lambda p: self.rewards(p, flat), state.params)
        return out.reshape((self.ensemble_size,) + x.shape[:-1])

    def predict(self, state: RewardModelState, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Ensemble mean and std of the per-step reward. ``x [..., d]`` → two ``[...]``."""
        r = self.apply(state, x)
        return r.mean(axis=0), r.std(axis=0)

    def pair_logits(self, state: RewardModelState, pairs: jax.Array) -> jax.Array:
        """``R¹ − R⁰`` of every member for segment pairs ``[Q, 2, H, d]`` → ``[E, Q]``."""
        returns = self.apply(state, pairs).sum(axis=-1)  # [E, Q, 2]
        return returns[..., 1] - returns[..., 0]

    def member_returns(self, params: Any, x: jax.Array, steps: jax.Array | None = None) -> jax.Array:
        """Segment returns of every member on its own segments: ``x [E, ..., H, d]``
        (normalised features) → ``[E, ...]``; ``steps [E, ..., H]`` (optional) weighs each step
        (a temporal crop's mask)."""
        # Each member's steps go through the MLP as one [rows, d] matrix: on the batched
        # [..., B, 2, H, d] shape the weight gradients contract three row dims, which XLA
        # canonicalises with a transposed copy of every layer's activation gradient per step
        # (~20 % of a CPU fit); the flat rows give the same dots on the same data, bit for bit.
        def returns(p, xe, se=None):
            r = self.rewards(p, xe.reshape(-1, xe.shape[-1])).reshape(xe.shape[:-1])
            return (r if se is None else r * se).sum(-1)

        return self.map_members(returns, params, x, steps)  # steps None: an empty pytree, not mapped

    def loss(self, params: Any, pairs: jax.Array, labels: jax.Array, weights: jax.Array,
             steps: jax.Array | None = None):
        """Bradley–Terry loss of every member on its own batch.

        pairs ``[E, B, 2, H, d]`` (normalised features), labels ``[E, B]`` (soft, P(σ¹ ≻ σ⁰)),
        weights ``[E, B]`` (0 for padding), steps ``[E, B, 2, H]`` (optional per-step weights of
        the returns: a crop). Returns (sum over members of the weighted mean loss, metrics).
        """
        chex.assert_rank(pairs, 5)
        returns = self.member_returns(params, pairs, steps)  # [E, B, 2]
        logits = returns[..., 1] - returns[..., 0]
        ce = bradley_terry_loss(logits, labels)
        denom = jnp.maximum(weights.sum(axis=-1), 1.0)
        per_member = (ce * weights).sum(axis=-1) / denom
        hard = (labels != 0.5) * weights
        correct = (((logits > 0) == (labels > 0.5)) * hard).sum()
        # Counts (summed over members) as well as the rate, so a caller can pool an epoch's
        # batches into one accuracy, as B-Pref's early stop does.
        return per_member.sum(), {"reward_loss": per_member.mean(),
                                  "reward_batch_acc": correct / jnp.maximum(hard.sum(), 1.0),
                                  "reward_correct": correct, "reward_hard": hard.sum()}

    def update(self, state: RewardModelState, pairs, labels, weights, extra_losses=(), steps=None):
        """One Adam step on raw-feature pairs ``[E, B, 2, H, d]``. ``extra_losses``: callables
        ``params -> (scalar, metrics)`` added to the Bradley–Terry loss (reward-fit hooks);
        ``steps``: per-step weights ``[E, B, 2, H]`` of the returns (``loss``)."""
        chex.assert_rank(pairs, 5)
        chex.assert_equal_shape([labels, weights])
        if steps is not None:
            chex.assert_shape(steps, pairs.shape[:-1])
        x = self.normalize(state, pairs)

        def total(params):
            loss, metrics = self.loss(params, x, labels, weights, steps)
            for extra in extra_losses:
                term, m = extra(params)
                loss, metrics = loss + term, {**metrics, **m}
            return loss, metrics

        grads, metrics = jax.grad(total, has_aux=True)(state.params)
        updates, opt_state = self.tx.update(grads, state.opt_state, state.params)
        return state._replace(params=optax.apply_updates(state.params, updates),
                              opt_state=opt_state), metrics


    def regression_loss(self, params: Any, x: jax.Array, targets: jax.Array) -> jax.Array:
        """Sum over members of each member's mean squared error onto per-step ``targets [B]``
        on normalised features ``x [B, d]`` (RIME's warm start regresses every member so)."""
        r = self.map_members(lambda p: self.rewards(p, x), params)  # [E, B]
        return jnp.mean((r - targets) ** 2, axis=-1).sum()

    def regress(self, state: RewardModelState, x: jax.Array, targets: jax.Array):
        """One Adam step of ``regression_loss`` on raw features ``x [B, d]`` and ``targets [B]``
        (at the optimiser state's learning rate). Returns (state, loss before the step)."""
        chex.assert_rank([x, targets], [2, 1])
        x = self.normalize(state, x)
        loss, grads = jax.value_and_grad(self.regression_loss)(state.params, x, targets)
        updates, opt_state = self.tx.update(grads, state.opt_state, state.params)
        return state._replace(params=optax.apply_updates(state.params, updates), opt_state=opt_state), loss


def bradley_terry_loss(logits: jax.Array, labels: jax.Array) -> jax.Array:
    """Cross-entropy of P(σ¹ ≻ σ⁰) = sigmoid(logits) against soft labels, elementwise."""
    return -(labels * jax.nn.log_sigmoid(logits) + (1.0 - labels) * jax.nn.log_sigmoid(-logits))


FIT_MODES = ("epochs", "steps", "iterations")
# How each session's input statistics meet the learned reward (reward_model.renormalize):
# refit = re-standardise on the session's segments, then fit (the step alone changes r̂);
# preserve = the same statistics, with the first layer rescaled so r̂ is unchanged by the step;
# freeze = standardise once, at the first session, and keep those statistics.
RENORMALIZE = ("refit", "preserve", "freeze")


def _check(c, v) -> None:
    v.positive(*(f"reward_model.{f}" for f in ("ensemble_size", "batch_size", "updates_per_session",
                                                 "learning_rate", "max_epochs", "std_floor", "input_clip")))
    v.unit("reward_model.stop_accuracy")
    v.non_negative("reward_model.min_epochs")
    v.rel(("reward_model.min_epochs", "reward_model.max_epochs"),
          lambda: c.reward_model.min_epochs > c.reward_model.max_epochs,
          lambda: f"reward_model.min_epochs ({c.reward_model.min_epochs}) exceeds reward_model.max_epochs "
                  f"({c.reward_model.max_epochs})")
    v.choice("reward_model.fit", FIT_MODES)
    v.choice("reward_model.renormalize", RENORMALIZE)
    v.choice("reward_model.compute_dtype", tuple(COMPUTE_DTYPES))
    v.choice("reward_model.architecture", ARCHITECTURES)
    v.positive("reward_model.state_embed", "reward_model.action_embed")
    v.rule("reward_model.activation", lambda a: a in ACTIVATIONS,
           "{name} must be one of " + repr(sorted(ACTIVATIONS)) + ", got {v!r}")
    # reward_model.fit_hooks names entries of feedback.REWARD_FIT_HOOKS: checked by feedback's rules


# hparams=None: the learner's own hparams carry the traced fields (``reward_lr``, ``reward_stop_acc``);
# traced_order: the order ``traced_fields`` (and so a sweep's error, a comparison's points) lists them in.
@block("reward_model", learners=PBRL_LEARNERS, order=40, check=_check, hparams=None)
class RewardModelConfig(Block, traced_order=("learning_rate", "stop_accuracy")):
    """The reward ensemble and its fit schedule (both learners)."""

    ensemble_size: int = static(3)
    hidden: tuple[int, ...] = static((128, 128, 128))  # the reference uses 3 × 256 (the GPU configs do)
    activation: str = static("leaky_relu")
    batch_size: int = static(64)  # pairs per member per step (reference: 128)
    # "epochs": B-Pref's schedule (≤ max_epochs passes over all labels, stop above stop_accuracy;
    # the B-Pref configs use it); "steps": updates_per_session minibatch steps. The CPU defaults
    # take "steps": at their 400 labels the epoch schedule stops at 97 % training accuracy with a
    # 10–30× higher loss, and default PrefPPO reached 73 ± 20 GT return (success 0.67) with it vs
    # 91.5 ± 0.2 (1.00) with steps (README, Methods). "iterations": SURF's and QPA's DMC schedule
    # (Feedback.fit_reward).
    fit: str = static("steps")
    # epochs mode: at most this many passes over all labels per session (B-Pref's reward_update:
    # 50 in its PrefPPO scripts, 10–200 for PEBBLE)
    max_epochs: int = static(50)
    stop_accuracy: float = traced(0.97)  # epochs mode stops once training accuracy exceeds this …
    # … after at least this many passes (RIME's least_reward_update + 2; B-Pref: 0)
    min_epochs: int = static(0)
    # "iterations" mode (SURF's and QPA's DMC fit: ceil(max_epochs × labels / batch_size) steps):
    # stop once the accuracy pooled over the session's steps reaches stop_accuracy (QPA) or never (SURF)
    iteration_stop: bool = static(False)
    updates_per_session: int = static(100)  # steps mode: gradient steps after each feedback session
    fit_hooks: tuple = static(())  # names in feedback.REWARD_FIT_HOOKS applied to every fit step, in order
    # each session's input statistics: "refit" | "preserve" | "freeze" (RENORMALIZE; README
    # "Methods" has the measured trade-off)
    renormalize: str = static("refit")
    std_floor: float = static(0.01)  # input features with a smaller std are centred, not scaled
    input_clip: float = static(10.0)  # standardised inputs are clipped to ± this
    learning_rate: float = traced(3e-4)
    compute_dtype: str = static("float32")  # "bfloat16": mixed-precision matmuls (COMPUTE_DTYPES; for GPUs)
    # "mlp": one MLP per member on obs ⊕ action; "fusion": state and action encoders shared by the
    # members feed each member's trunk (REED's StateActionFusionRewardModel; ARCHITECTURES)
    architecture: str = static("mlp")
    state_embed: int = static(20)  # fusion: the state encoder's width (REED's DMC/Meta-World: 20)
    action_embed: int = static(10)  # fusion: the action encoder's width (REED: 10)
    # fusion: one state/action encoder shared by every member (True), or one per member (False:
    # REED's StateActionFusionRewardModel ensemble, each member its own)
    shared_encoder: bool = static(True)


reward_model_config = RewardModelConfig.defaults  # learner -> the block's defaults
