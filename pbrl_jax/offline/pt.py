"""PT-style offline PbRL: a Bradley–Terry reward model fitted on the offline labels, then IQL on
its rewards over the whole dataset (Kim et al. 2023, "Preference Transformer", with its
Markovian reward model "MR" rather than the transformer, which is ``ptx``), in one pure program.

    train(key, hp, data):
      1. the reward ensemble (``feedback.reward_model.RewardModel``, the online learners' own:
         E members on obs ⊕ action, tanh head, inputs standardised) is fitted for
         ``reward_updates`` Adam steps of the Bradley–Terry loss on the usable labelled pairs
         (``base.usable_pairs``: answered, and among the first ``num_labels``), every member on
         its own minibatch of ``reward_batch`` pairs; the input statistics are the dataset's;
      2. every transition is relabelled with the ensemble mean r̂(s, a);
      3. IQL (``iql.IQL``, unchanged) trains on the relabelled data, which its
         ``normalize_returns`` (on by default) rescales as Preference Transformer's code rescales a
         learned reward: r̂ · T / (max R̂ − min R̂), R̂ an episode's return under r̂ and T the
         episode length (``iql.returns_rescale``: the dataset's returns span T).

The reward-fit metrics (``reward_loss``, ``reward_acc``: the ensemble mean's accuracy on the
usable pairs, ``reward_corr``: Pearson correlation of r̂ with the true reward over the dataset,
a diagnostic the learner never sees) are repeated in every chunk's metrics.

Traced: IQL's fields, ``reward_lr`` and ``num_labels``. Static: the ensemble's size and widths
(the ``reward_model`` block's defaults: 3 × (128, 128, 128), leaky ReLU), ``reward_batch``,
``reward_updates``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax.feedback.reward_model import RewardModel, pearson, step_features
from pbrl_jax.offline.base import Data, register_offline_learner, sample_pairs, usable_pairs
from pbrl_jax.offline.iql import IQL, IQLHParams
from pbrl_jax.offline.prefs import pair_accuracy


@struct.dataclass
class PTHParams(IQLHParams):
    reward_lr: jax.Array | float = 3e-4
    num_labels: jax.Array | float = 0.0  # ≤ 0: every labelled pair of the labels file


@register_offline_learner("pt")
class PT(IQL):
    hparams_type = PTHParams
    NAME = "pt"
    needs_labels = True

    @classmethod
    def defaults(cls, env_name: str) -> ml_collections.ConfigDict:
        from pbrl_jax.feedback.reward_model import reward_model_config

        c = super().defaults(env_name)
        rm = reward_model_config("sac")  # the online reward_model block's defaults
        c.reward_lr = float(rm.learning_rate)
        c.num_labels = 0
        c.reward_ensemble = int(rm.ensemble_size)
        c.reward_hidden = tuple(rm.hidden)
        c.reward_activation = rm.activation
        c.reward_batch = int(rm.batch_size)  # pairs per member per step
        c.reward_updates = 2_000
        return c

    def __init__(self, config: ml_collections.ConfigDict, env):
        super().__init__(config, env)
        c = config
        self.reward_model = RewardModel(self.obs_dim + self.act_dim, ensemble_size=c.reward_ensemble,
                                        hidden=tuple(c.reward_hidden), activation=c.reward_activation,
                                        batch_size=c.reward_batch)

    def reward_batch(self, data: Data, hp: PTHParams, key: jax.Array):
        """Every member's minibatch: (pairs ``[E, B, 2, H, d]``, labels ``[E, B]``, weights ``[E, B]``)."""
        rm = self.reward_model
        fb = sample_pairs(data.prefs, usable_pairs(data.prefs, hp.num_labels), key,
                          (rm.ensemble_size, self.config.reward_batch))
        return step_features(fb.obs, fb.action), fb.y, fb.labelled

    def fit_reward(self, key: jax.Array, hp: PTHParams, data: Data):
        """Step 1: the fitted ensemble's state and the fit's final metrics."""
        rm = self.reward_model
        k_init, k_fit = jax.random.split(key)
        x = step_features(data.obs, data.action)
        state = rm.init(k_init, hp.reward_lr)
        state = rm.set_normalizer(state, x, jnp.ones(x.shape[0]), preserve=False)

        def step(s, k):
            s, m = rm.update(s, *self.reward_batch(data, hp, k))
            return s, m["reward_loss"]

        state, losses = jax.lax.scan(step, state, jax.random.split(k_fit, self.config.reward_updates))
        return state, losses

    def relabel(self, rm_state, data: Data) -> jax.Array:
        """Step 2: r̂ of every transition (the ensemble mean; IQL's ``train`` rescales it)."""
        return self.reward_model.predict(rm_state, step_features(data.obs, data.action))[0]

    def train(self, key: jax.Array, hp: PTHParams, data: Data):
        k_fit, key = jax.random.split(key)
        rm_state, losses = self.fit_reward(k_fit, hp, data)
        reward = self.relabel(rm_state, data)
        fb = data.prefs
        usable = usable_pairs(fb, hp.num_labels)
        pair_r = self.reward_model.predict(rm_state, step_features(fb.obs, fb.action))[0].sum(-1)  # [Q, 2]
        info = {"reward_loss": losses[-1], "reward_acc": pair_accuracy(pair_r, fb.y, usable),
                "reward_corr": pearson(reward, data.reward)}
        state, metrics = super().train(key, hp, data.replace(reward=reward, prefs=None))
        metrics.update({k: jnp.broadcast_to(v, (self.num_chunks,)) for k, v in info.items()})
        return state, metrics
