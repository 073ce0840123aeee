"""What every offline learner's program shares, its config, and the table of offline learners.

An offline learner learns from a fixed dataset, not from the env, so it is no
``learners.base.Program``: that contract (``init(key, hp)``, ``iteration(state, hp, it)``) has
each run own its data, in its train state, which for a dataset shared by every run of a
``vmap`` would copy it once per run (or bake it into the program as constants). Here the
dataset is an argument of its own, ``train(key, hp, data)``, vmapped over ``key`` and ``hp``
and broadcast over ``data``: seeds × traced hyperparameters train as one program on one copy.
The env is only evaluated in (``learners.rollout.evaluate``, as the online learners).

    program = learner_class("iql")(config, env)          # config: offline_config(env_name, "iql")
    hp = program.hparams(config)                        # traced: IQLHParams
    state, metrics = jax.jit(jax.vmap(program.train, in_axes=(0, 0, None)))(keys, hps, data)

A subclass defines ``init(key, hp)``, ``update(state, hp, batch, key) -> (state, metrics)`` and
``mean_action(state, obs)``; registered with ``register_offline_learner(name)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import struct

from pbrl_jax.learners import rollout

_OFFLINE: dict[str, type] = {}  # offline learner name -> OfflineProgram subclass


def register_offline_learner(name: str):
    def register(cls: type) -> type:
        if not (isinstance(cls, type) and issubclass(cls, OfflineProgram)):
            raise TypeError(f"register_offline_learner({name!r}) expects an OfflineProgram subclass")
        _OFFLINE[name] = cls
        return cls

    return register


def learner_class(name: str) -> type:
    try:
        return _OFFLINE[name]
    except KeyError:
        raise KeyError(f"no offline learner {name!r}; registered: {sorted(_OFFLINE)}") from None


def registered_offline_learners() -> list[str]:
    return sorted(_OFFLINE)


@struct.dataclass
class Prefs:
    """Labelled segment pairs on the device (``prefs.pairs_of``): steps ``[Q, 2, H, ...]``."""

    obs: jax.Array
    action: jax.Array
    next_obs: jax.Array
    terminal: jax.Array  # [Q, 2, H]
    reward: jax.Array  # [Q, 2, H] true rewards: diagnostics only, never trained on
    y: jax.Array  # [Q] P(σ¹ ≻ σ⁰)
    labelled: jax.Array  # [Q] 1.0 where the teacher answered


@struct.dataclass
class Data:
    """Transitions on the device, ``[N, ...]`` (``dataset.transitions`` of a dataset), and the
    labelled pairs of a preference learner (``prefs``; None for IQL and BC)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array  # 1.0 where the env ended the episode
    episode: jax.Array  # int32 episode index of every step
    prefs: Prefs | None = None


TRANSITION_FIELDS = ("obs", "action", "reward", "next_obs", "terminal", "episode")


def device_data(tr, pairs: dict | None = None) -> Data:
    """A ``dataset.Transitions`` (and ``prefs.pairs_of``'s pairs) as device ``Data`` (float32)."""
    f = lambda x: jnp.asarray(x, jnp.float32)
    episode = jnp.asarray(tr.episode if tr.episode is not None else np.zeros(len(tr.reward)), jnp.int32)
    prefs = None if pairs is None else Prefs(**{k: f(pairs[k]) for k in (
        "obs", "action", "next_obs", "terminal", "reward", "y", "labelled")})
    return Data(obs=f(tr.obs), action=f(tr.action), reward=f(tr.reward), next_obs=f(tr.next_obs),
                terminal=f(tr.terminal), episode=episode, prefs=prefs)


def usable_pairs(prefs: Prefs, num_labels: jax.Array) -> jax.Array:
    """``[Q]`` 1.0 for the pairs a run learns from: answered by the teacher and among the first
    ``num_labels`` (traced; ≤ 0: all of them), so one program runs several label budgets."""
    q = jnp.arange(prefs.y.shape[0])
    return prefs.labelled * ((q < num_labels) | (num_labels <= 0))


def sample_pairs(prefs: Prefs, usable: jax.Array, key: jax.Array, shape: tuple[int, ...]) -> Prefs:
    """Pairs drawn uniformly, with replacement, from the ``usable`` ones: every leaf ``shape + […]``."""
    p = usable / jnp.maximum(usable.sum(), 1.0)
    p = jnp.where(usable.sum() > 0, p, 1.0 / usable.shape[0])  # none usable: any (their weight is 0)
    idx = jax.random.choice(key, usable.shape[0], shape, p=p)
    return jax.tree.map(lambda x: x[idx], prefs).replace(labelled=usable[idx])


def base_config(env_name: str, learner: str) -> ml_collections.ConfigDict:
    """The static fields every offline learner has (a subclass's ``defaults`` adds its own)."""
    import envs

    c = ml_collections.ConfigDict()
    c.learner = learner
    c.env = env_name
    c.seed = 0
    c.num_seeds = 2
    c.hidden = (256, 256)  # IQL: 2 × 256
    c.activation = "relu"
    c.log_std_min, c.log_std_max = -5.0, 2.0
    c.batch_size = 256  # IQL: 256
    c.num_updates = 20_000  # IQL: 1M gradient steps (a CPU-sized default)
    c.eval_every = 2_000  # gradient steps per evaluation
    c.num_eval_envs = 32
    c.episode_length = int(envs.default_config(env_name)["episode_length"])
    return c


class OfflineProgram:
    """The training loop of an offline learner: uniform minibatches of the dataset, ``eval_every``
    updates per chunk, an evaluation of the deterministic policy after each chunk."""

    hparams_type: type = None  # a flax struct of the traced fields

    def __init__(self, config: ml_collections.ConfigDict, env):
        if config.num_updates % config.eval_every:
            raise ValueError(f"num_updates ({config.num_updates}) must be a multiple of eval_every "
                             f"({config.eval_every})")
        self.config, self.env = config, env
        self.obs_dim, self.act_dim = env.observation_size, env.action_size
        self.num_chunks = config.num_updates // config.eval_every

    @classmethod
    def defaults(cls, env_name: str) -> ml_collections.ConfigDict:
        raise NotImplementedError

    def hparams(self, config: ml_collections.ConfigDict):
        """The config's traced fields as float32 scalars (``hparams_type``)."""
        import dataclasses

        names = [f.name for f in dataclasses.fields(self.hparams_type)]
        return self.hparams_type(**{n: jnp.float32(config[n]) for n in names})

    needs_labels = False  # the preference learners train on ``Data.prefs``
    pairs_per_update = False  # each update's minibatch holds ``pair_batch`` pairs too (IPL, CPL)
    has_critic = True  # its state has SAC's twin critics (an expert bundle needs a Q)

    def sample(self, data: Data, key: jax.Array, hp=None) -> Data:
        """A uniform minibatch of ``batch_size`` transitions; a preference learner's also holds
        ``pair_batch`` pairs drawn from its usable ones (``usable_pairs``) as ``prefs``."""
        k_pairs = None
        if self.pairs_per_update:  # (the transitions' key stays IQL's and BC's own without pairs)
            key, k_pairs = jax.random.split(key)
        idx = jax.random.randint(key, (self.config.batch_size,), 0, data.obs.shape[0])
        batch = Data(**{k: getattr(data, k)[idx] for k in TRANSITION_FIELDS})
        if not self.pairs_per_update:
            return batch
        usable = usable_pairs(data.prefs, hp.num_labels)
        return batch.replace(prefs=sample_pairs(data.prefs, usable, k_pairs, (self.config.pair_batch,)))

    def evaluate(self, state, key: jax.Array) -> dict[str, jax.Array]:
        c = self.config
        return rollout.evaluate(self.env, lambda k, o: self.mean_action(state, o), key, c.num_eval_envs,
                                c.episode_length)

    def chunk(self, carry, hp, data: Data):
        state, key = carry

        def one(s, k):
            k_batch, k_update = jax.random.split(k)
            return self.update(s, hp, self.sample(data, k_batch, hp), k_update)

        key, k_updates, k_eval = jax.random.split(key, 3)
        state, m = jax.lax.scan(one, state, jax.random.split(k_updates, self.config.eval_every))
        out = {k: v.mean() for k, v in m.items()}
        out.update({f"eval_{k}": v for k, v in self.evaluate(state, k_eval).items()})
        return (state, key), out

    def train(self, key: jax.Array, hp, data: Data):
        """The whole run, pure: the final state and per-chunk metrics ``[num_chunks]``."""
        key_init, key = jax.random.split(key)
        carry = (self.init(key_init, hp), key)
        (state, _), metrics = jax.lax.scan(lambda c, _: self.chunk(c, hp, data), carry, None, self.num_chunks)
        return state, metrics

    # --- a subclass defines these --------------------------------------------------------------
    def init(self, key: jax.Array, hp):
        raise NotImplementedError

    def update(self, state, hp, batch: Data, key: jax.Array):
        raise NotImplementedError

    def mean_action(self, state, obs: jax.Array) -> jax.Array:
        raise NotImplementedError
