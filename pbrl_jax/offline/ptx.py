"""Preference Transformer proper (Kim et al. 2023, ICLR): a transformer reward fitted on the
offline labels, every transition relabelled by it as PT's code relabels, then IQL, in one pure
program. Registered as its own offline learner ``ptx`` beside ``pt`` (the Markovian "MR" model),
not as a switch on ``pt``: the two share only IQL and the traced fields (``pt.PTHParams``); the
model, its optimiser and above all the relabelling (a window of past steps per transition, not
one step) differ, and a switch would make every ``pt`` field mean two things.

The model (``PreferenceTransformerNet``), per step t of a segment of H steps:

    token embeddings   eₐ = W_a aₜ + E[τₜ],  eₛ = W_s sₜ + E[τₜ]   (τₜ ∈ 1..H the step in the window,
                       0 a padded step; E a learned timestep embedding, no positional one)
    tokens             (a₀, s₀, a₁, s₁, …): 2H tokens, LayerNorm, dropout
    causal transformer ``reward_layers`` GPT-2 blocks, pre-LN (LN → causal self-attention → +,
                       LN → 4d ReLU MLP → +), a final LN; padded steps masked as keys
    xₜ                 the output at sₜ's token: it has seen a₀, s₀, …, aₜ, sₜ
    preference attn.   (qₜ, kₜ, r̂ₜ) = W xₜ + b  (q, k of ``reward_pref_dim``, r̂ a scalar);
                       zᵢ = Σⱼ softmax_j(qᵢ · kⱼ) r̂ⱼ  (bidirectional, over unpadded j; no 1/√d:
                       PT's code scales by √(value dim) = 1)
    segment score      S = (1/H) Σᵢ zᵢ = Σⱼ wⱼ r̂ⱼ,  wⱼ = (1/H) Σᵢ softmax_j(qᵢ · kⱼ)

(PT's ``use_weighted_sum`` path with ``train_type="mean"``, the paper's model.) Loss: the
Bradley–Terry cross-entropy of (S⁰, S¹) against y (``prefs.bradley_terry_loss``), over minibatches
of ``reward_batch`` usable pairs drawn with replacement, each segment's timesteps 1..H as in PT's
label loader. Optimiser: AdamW (weight decay 1e-4, optax's default, which PT's code takes) with
PT's schedule — linear warm-up from lr to 10 lr over the first 10 % of the steps, cosine decay
back to lr at the end (``optax.warmup_cosine_decay_schedule``) — with lr = ``reward_lr`` traced.

Relabelling (PT's ``reward_from_preference_transformer``, ``label_mode="last"``): transition i at
step s of its episode (``Data.episode``) gets r̂ at the last position of the window of the L =
``relabel_len`` steps ending at s (0: the label horizon H). A window that would start before the
episode does is left-padded: L − 1 − s padded steps (zero inputs, timestep 0, masked), then the
episode's steps 0..s with timesteps 1..s + 1 (``relabel_windows``). Windows never cross episodes.
The relabelled rewards then go through IQL's ``normalize_returns`` (``iql.returns_rescale``, the
rescale ``pt`` gets: PT's ``normalize``).

Metrics, repeated in every chunk as ``pt``'s: ``reward_loss`` (the last fit step's),
``reward_acc`` (the scores' accuracy on the usable pairs), ``reward_corr`` (Pearson correlation
of the relabelled r̂ with the true reward over the dataset; a diagnostic the learner never sees).

Traced: IQL's fields, ``reward_lr`` and ``num_labels``. Static: the model's sizes, dropout,
``reward_batch``, ``reward_updates``, ``relabel_len``, ``eval_batch`` (windows per relabelling
step: memory only).

Defaults are the reference's (its README command: embed 256, 1 layer, 4 heads, preference-
attention dim 256, batch 256; its config: lr 1e-4, dropout 0.1 on embeddings, attention and
residuals) except the number of fit steps: PT trains 10,000 epochs over the query set (~20k steps
at 500 queries, batch 256) with early stopping on held-out pairs; here ``reward_updates`` = 2,000
fixed steps (CPU-sized, as ``pt``'s), no validation split. Other differences from the reference
code: inputs are standardised by the dataset's mean and std (as ``pt``'s ensemble; PT feeds D4RL's
raw observations); PT clips dataset actions to ±0.999 for the reward model, not here; no
locomotion +0.5 / AntMaze −1 reward shift after the rescale.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import linen as nn

from pbrl_jax.feedback.reward_model import pearson
from pbrl_jax.offline.base import Data, register_offline_learner, sample_pairs, usable_pairs
from pbrl_jax.offline.iql import IQL
from pbrl_jax.offline.prefs import bradley_terry_loss, pair_accuracy
from pbrl_jax.offline.pt import PTHParams

MASKED = -1e9  # attention logit of a masked key
LN_EPS = 1e-5  # GPT-2's layer_norm_epsilon
WARMUP_FRACTION, PEAK_FACTOR = 0.1, 10.0  # PT's schedule: warm-up over 10 % of the steps to 10 lr
WEIGHT_DECAY = 1e-4  # optax.adamw's default, PT's


# --- the model ---------------------------------------------------------------------------------------
class PreferenceAttention(nn.Module):
    """PT's preference attention on hidden states ``[B, T, d]``: one Dense to (q, k, r̂), then
    z = softmax(q kᵀ, over unmasked keys) r̂. Returns (r̂ ``[B, T]``, z ``[B, T]``)."""

    dim: int

    @nn.compact
    def __call__(self, x: jax.Array, mask: jax.Array):
        qkv = nn.Dense(2 * self.dim + 1)(x)
        q, k, r = qkv[..., :self.dim], qkv[..., self.dim:2 * self.dim], qkv[..., 2 * self.dim]
        logits = jnp.einsum("bid,bjd->bij", q, k)
        logits = jnp.where(mask[:, None, :] > 0, logits, MASKED)
        z = jnp.einsum("bij,bj->bi", jax.nn.softmax(logits, axis=-1), r)
        return r, z


def preference_score(z: jax.Array) -> jax.Array:
    """A segment's score from its ``z`` ``[..., T]``: the mean over query positions (PT's "mean")."""
    return z.mean(-1)


class Block(nn.Module):
    """A GPT-2 block, pre-LN: x + attn(LN(x)), then + MLP(LN(·)) (4d, ReLU), dropout on both."""

    dim: int
    heads: int
    dropout: float

    @nn.compact
    def __call__(self, x: jax.Array, attn_mask: jax.Array, deterministic: bool):
        h = nn.LayerNorm(epsilon=LN_EPS)(x)
        attn = nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.dim,
                                               out_features=self.dim, dropout_rate=self.dropout)
        h = attn(h, h, mask=attn_mask, deterministic=deterministic)
        x = x + nn.Dropout(self.dropout)(h, deterministic=deterministic)
        h = nn.LayerNorm(epsilon=LN_EPS)(x)
        h = nn.Dense(self.dim)(nn.relu(nn.Dense(4 * self.dim)(h)))
        return x + nn.Dropout(self.dropout)(h, deterministic=deterministic)


class PreferenceTransformerNet(nn.Module):
    """Segments (obs ``[B, T, o]``, action ``[B, T, a]``, timestep ``[B, T]`` int in 0..max_timestep,
    mask ``[B, T]``: 1 a real step) -> (r̂ ``[B, T]``, z ``[B, T]``). r̂ₜ depends on steps ≤ t only."""

    dim: int = 256
    layers: int = 1
    heads: int = 4
    pref_dim: int = 256
    dropout: float = 0.1
    max_timestep: int = 1000

    @nn.compact
    def __call__(self, obs, action, timestep, mask, deterministic: bool = True):
        b, t = mask.shape
        e_t = nn.Embed(self.max_timestep + 1, self.dim)(timestep)
        e_s = nn.Dense(self.dim)(obs) + e_t
        e_a = nn.Dense(self.dim)(action) + e_t
        x = jnp.stack([e_a, e_s], axis=2).reshape(b, 2 * t, self.dim)  # a₀, s₀, a₁, s₁, …
        x = nn.LayerNorm(epsilon=LN_EPS)(x)
        x = nn.Dropout(self.dropout)(x, deterministic=deterministic)
        tokens = jnp.repeat(mask, 2, axis=1)  # [B, 2T]
        attn_mask = nn.combine_masks(nn.make_causal_mask(tokens), (tokens[:, None, None, :] > 0))
        for _ in range(self.layers):
            x = Block(self.dim, self.heads, self.dropout)(x, attn_mask, deterministic)
        x = nn.LayerNorm(epsilon=LN_EPS)(x)
        hidden = x.reshape(b, t, 2, self.dim)[:, :, 1]  # the sₜ tokens
        return PreferenceAttention(self.pref_dim)(hidden, mask)


# --- relabelling windows -------------------------------------------------------------------------------
def episode_steps(episode: jax.Array) -> jax.Array:
    """``[N]`` the step of every transition within its episode (episodes contiguous, in order, as
    ``dataset.transitions`` lays them out; ids < N)."""
    n = episode.shape[0]
    first = jax.ops.segment_min(jnp.arange(n), episode, num_segments=n)
    return jnp.arange(n) - first[episode]


def relabel_windows(episode: jax.Array, length: int):
    """PT's relabelling window of every transition: (index ``[N, L]`` into the transitions,
    valid ``[N, L]`` bool, timestep ``[N, L]`` int32). The window ends at the transition; one that
    would start before its episode is left-padded (invalid, timestep 0, index clipped to 0) and
    its real steps carry timesteps 1..s + 1; a full window carries 1..L."""
    step = episode_steps(episode)[:, None]  # [N, 1]
    k = jnp.arange(length)[None, :]
    pad = jnp.maximum(length - 1 - step, 0)
    valid = k >= pad
    index = jnp.where(valid, jnp.arange(episode.shape[0])[:, None] - (length - 1) + k, 0)
    timestep = jnp.where(valid, k - pad + 1, 0).astype(jnp.int32)
    return index, valid, timestep


# --- the learner ---------------------------------------------------------------------------------------
@register_offline_learner("ptx")
class PTX(IQL):
    hparams_type = PTHParams
    NAME = "ptx"
    needs_labels = True

    @classmethod
    def defaults(cls, env_name: str) -> ml_collections.ConfigDict:
        c = super().defaults(env_name)
        c.reward_lr = 1e-4  # PT's trans_lr (the schedule peaks at 10×)
        c.num_labels = 0
        c.reward_embed = 256
        c.reward_layers = 1
        c.reward_heads = 4
        c.reward_pref_dim = 256
        c.reward_dropout = 0.1
        c.reward_batch = 256  # pairs per step
        c.reward_updates = 2_000  # PT: 10,000 epochs over the queries (CPU-sized here, as pt's)
        c.relabel_len = 0  # window per relabelled transition; 0: the label horizon H
        c.eval_batch = 256  # windows (or segments) per relabelling / scoring step
        return c

    def net(self, max_timestep: int) -> PreferenceTransformerNet:
        c = self.config
        return PreferenceTransformerNet(dim=c.reward_embed, layers=c.reward_layers, heads=c.reward_heads,
                                        pref_dim=c.reward_pref_dim, dropout=c.reward_dropout,
                                        max_timestep=max_timestep)

    def _sizes(self, data: Data) -> tuple[int, int]:
        """(the label horizon H, the relabelling window L), static from the shapes."""
        h = data.prefs.obs.shape[2]
        return h, int(self.config.relabel_len) or h

    def reward_net(self, data: Data) -> PreferenceTransformerNet:
        """The model for ``data``'s labels: timesteps up to max(H, L, episode_length)."""
        h, length = self._sizes(data)
        return self.net(max(h, length, self.config.episode_length))

    def optimizer(self) -> optax.GradientTransformation:
        """AdamW with PT's warm-up / cosine schedule as a multiplier of the traced lr (``fit_reward``)."""
        n = self.config.reward_updates
        shape = optax.warmup_cosine_decay_schedule(1.0, PEAK_FACTOR, int(WARMUP_FRACTION * n), n, 1.0)
        return optax.chain(optax.scale_by_adam(), optax.add_decayed_weights(WEIGHT_DECAY),
                           optax.scale_by_schedule(lambda step: -shape(step)))

    @staticmethod
    def input_stats(data: Data):
        """Mean and std (floored) of obs and action over the dataset: the model's input scaling."""
        std = lambda x: jnp.maximum(x.std(0), 1e-3)
        return data.obs.mean(0), std(data.obs), data.action.mean(0), std(data.action)

    def forward(self, net, params, stats, obs, action, timestep, mask, key=None):
        """r̂, z of segments; dropout on if ``key`` is given. Inputs standardised by ``stats``."""
        om, os_, am, as_ = stats
        obs, action = (obs - om) / os_ * mask[..., None], (action - am) / as_ * mask[..., None]
        rngs = None if key is None else {"dropout": key}
        return net.apply(params, obs, action, timestep, mask, deterministic=key is None, rngs=rngs)

    def pair_scores(self, net, params, stats, prefs, key=None) -> jax.Array:
        """Scores ``[B, 2]`` of pairs (every leaf ``[B, 2, H, ...]``), timesteps 1..H."""
        b, _, h = prefs.obs.shape[:3]
        timestep = jnp.broadcast_to(jnp.arange(1, h + 1, dtype=jnp.int32), (b * 2, h))
        mask = jnp.ones((b * 2, h))
        flat = lambda x: x.reshape(b * 2, h, -1)
        _, z = self.forward(net, params, stats, flat(prefs.obs), flat(prefs.action), timestep, mask, key)
        return preference_score(z).reshape(b, 2)

    def fit_reward(self, key: jax.Array, hp: PTHParams, data: Data):
        """The fitted model (params, input stats) and the loss of every step ``[reward_updates]``."""
        c = self.config
        h, _ = self._sizes(data)
        net = self.reward_net(data)
        stats = self.input_stats(data)
        k_init, k_fit = jax.random.split(key)
        o, a = data.obs.shape[-1], data.action.shape[-1]
        params = net.init(k_init, jnp.zeros((1, h, o)), jnp.zeros((1, h, a)), jnp.ones((1, h), jnp.int32),
                          jnp.ones((1, h)))
        tx = self.optimizer()
        usable = usable_pairs(data.prefs, hp.num_labels)

        def loss_fn(p, fb, k):
            return bradley_terry_loss(self.pair_scores(net, p, stats, fb, k), fb.y, fb.labelled)

        def step(carry, k):
            p, opt = carry
            k_batch, k_drop = jax.random.split(k)
            fb = sample_pairs(data.prefs, usable, k_batch, (c.reward_batch,))
            loss, g = jax.value_and_grad(loss_fn)(p, fb, k_drop)
            updates, opt = tx.update(g, opt, p)
            p = optax.apply_updates(p, jax.tree.map(lambda u: hp.reward_lr * u, updates))
            return (p, opt), loss

        keys = jax.random.split(k_fit, c.reward_updates)
        (params, _), losses = jax.lax.scan(step, (params, tx.init(params)), keys)
        return (params, stats), losses

    def relabel(self, model, data: Data) -> jax.Array:
        """r̂ ``[N]`` of every transition: the last position of its window (``relabel_windows``)."""
        net, (params, stats) = self.reward_net(data), model
        _, length = self._sizes(data)
        index, valid, timestep = relabel_windows(data.episode, length)

        def one(i):
            m = valid[i].astype(jnp.float32)[None]
            r, _ = self.forward(net, params, stats, data.obs[index[i]][None], data.action[index[i]][None],
                              timestep[i][None], m)
            return r[0, -1]

        return jax.lax.map(one, jnp.arange(data.obs.shape[0]), batch_size=self.config.eval_batch)

    def train(self, key: jax.Array, hp: PTHParams, data: Data):
        k_fit, key = jax.random.split(key)
        model, losses = self.fit_reward(k_fit, hp, data)
        reward = self.relabel(model, data)
        fb = data.prefs
        net, (params, stats) = self.reward_net(data), model
        one = lambda p: self.pair_scores(net, params, stats, jax.tree.map(lambda x: x[None], p))[0]
        scores = jax.lax.map(one, fb, batch_size=self.config.eval_batch)  # [Q, 2]
        info = {"reward_loss": losses[-1], "reward_corr": pearson(reward, data.reward),
                "reward_acc": pair_accuracy(scores, fb.y, usable_pairs(fb, hp.num_labels))}
        state, metrics = super().train(key, hp, data.replace(reward=reward, prefs=None))
        metrics.update({k: jnp.broadcast_to(v, (self.num_chunks,)) for k, v in info.items()})
        return state, metrics
