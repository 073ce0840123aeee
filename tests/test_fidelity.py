"""Fidelity to the published algorithms (issue 11): success at any step, staggered episodes
(segment starts cover the whole episode), PrefPPO's k-NN pre-training, against hand-built
cases and brute-force Python/numpy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State
from conftest import tiny_config, tiny_pebble_config

import pbrl_jax
from pbrl_jax.agents.ppo import PPO, PPOHParams, _kl_k3, _log_prob
from pbrl_jax.config import hparams_from_config
from pbrl_jax.feedback.buffers import ReplayBuffer
from pbrl_jax.feedback.reward_model import pearson, step_features
from pbrl_jax.learners import rollout
from pbrl_jax.learners.prefppo import cut_segments


class Clock:
    """A brax-style env whose observation is its own clock: obs = [steps since reset]. Success
    after a step depends on the action (a < −0.5: only at k = 3; |a| ≤ 0.5: only at
    k = ``last``; a > 0.5: never); 0.2 < a < 0.3 terminates at k = 2 (after success at k = 1).
    Reward 1 per step; ``traced_resets`` counts how often ``reset`` is traced."""

    observation_size, action_size = 1, 1

    def __init__(self, last: int = 20):
        self.last = last
        self.traced_resets = 0

    def reset(self, rng):
        self.traced_resets += 1
        zero = jnp.zeros(())
        return State(pipeline_state=zero, obs=zero[None], reward=zero, done=zero,
                     metrics={"success": zero}, info={})

    def step(self, state, action):
        k = state.pipeline_state + 1
        a = action[0]
        mid, end, term = a < -0.5, jnp.abs(a) <= 0.5, (a > 0.2) & (a < 0.3)
        success = (mid & (k == 3)) | (end & ~term & (k == self.last)) | (term & (k == 1))
        return state.replace(pipeline_state=k, obs=k[None], reward=jnp.ones(()),
                             done=(term & (k == 2)).astype(jnp.float32),
                             metrics={"success": success.astype(jnp.float32)})


# --- item 3: success at any step ----------------------------------------------------------------
def test_episode_success_on_a_hand_built_trajectory():
    # 5 envs × 5 steps. env 0: success mid-episode only; env 1: at the last step only; env 2:
    # never; env 3: terminates at step 1, "succeeds" at steps 3 and 4 in its next episode (counted
    # in neither); env 4: terminates at step 2 in success (its episode's end, so success at end)
    success = np.zeros((5, 5), np.float32)
    success[2, 0] = success[4, 1] = success[3, 3] = success[4, 3] = success[2, 4] = 1.0
    done = np.zeros((5, 5), bool)
    done[1, 3] = done[2, 4] = done[4, 4] = True
    any_step, at_end = rollout.episode_success(jnp.asarray(success), jnp.asarray(done))
    np.testing.assert_array_equal(any_step, [1, 1, 0, 0, 1])
    np.testing.assert_array_equal(at_end, [0, 1, 0, 0, 1])


def test_evaluate_reports_success_at_any_step_and_at_the_end():
    length = 8
    env = Clock(last=length)
    kinds = jnp.array([-1.0, -1.0, 0.0, 1.0, 1.0, 0.25])  # mid, mid, end, never, never, terminates
    policy = lambda key, obs: jnp.broadcast_to(kinds[:, None], obs.shape)
    evaluate = jax.jit(rollout.evaluate, static_argnums=(0, 1, 3, 4))
    out = evaluate(env, policy, jax.random.PRNGKey(0), 6, length)
    # any step: envs 0, 1 (k = 3), 2 (k = 8) and 5 (k = 1, before its termination at k = 2)
    np.testing.assert_allclose(float(out["success"]), 4 / 6, rtol=1e-6)
    np.testing.assert_allclose(float(out["success_at_end"]), 1 / 6, rtol=1e-6)
    # the return counts the first episode only: 8 steps in envs 0-4, 2 in env 5 (it terminates
    # at k = 2; the steps after count in neither return nor success)
    np.testing.assert_allclose(float(out["gt_return"]), (5 * 8 + 2) / 6, rtol=1e-6)
    # one reset per evaluation: ended envs restart from their own initial state, no second draw
    assert env.traced_resets == 1


# --- item 6: staggered episodes -----------------------------------------------------------------
L, T, H, N = 20, 10, 5, 16  # episode, rollout, segment, envs


def _clock_rollouts(stagger: bool, num: int):
    """``num`` consecutive rollouts of the Clock env; returns the transitions of each."""
    env = Clock(last=L)
    policy = lambda key, obs: jnp.zeros(obs.shape[:-1] + (1,))
    carry = rollout.reset(env, jax.random.PRNGKey(0), N, L, stagger)
    unroll = jax.jit(lambda c, k: rollout.unroll(env, policy, c, k, T, L))
    out = []
    for i in range(num):
        carry, tr = unroll(carry, jax.random.PRNGKey(i + 1))
        out.append(tr)
    return out


def _window_starts(k: np.ndarray, done: np.ndarray, horizon: int) -> set[int]:
    """Brute force: episode times (steps since reset) at which a window of ``horizon`` steps with
    no episode end before its last step can start, over ``[rows, envs]`` arrays."""
    starts = set()
    for e in range(k.shape[1]):
        for s in range(k.shape[0] - horizon + 1):
            if not done[s: s + horizon - 1, e].any():
                starts.add(int(k[s, e]))
    return starts


def test_staggered_reset_draws_uniform_clocks():
    carry = rollout.reset(Clock(), jax.random.PRNGKey(3), 4000, L, True)
    t = np.asarray(carry.t)
    assert t.min() == 0 and t.max() == L - 1
    np.testing.assert_allclose(np.bincount(t, minlength=L) / t.size, 1 / L, atol=0.015)
    assert not np.asarray(rollout.reset(Clock(), jax.random.PRNGKey(3), 8, L, False).t).any()


@pytest.mark.parametrize("stagger", [True, False])
def test_prefppo_segment_starts_cover_the_whole_episode(stagger):
    """cut_segments' starts are exactly the brute-force set of episode-internal windows; with
    staggered clocks (after the first episode) that is every start time 0 … L − H."""
    warmup = L // T  # after L steps every env has been truncated once: clock = steps since reset
    trs = _clock_rollouts(stagger, warmup + 2)[warmup:]
    cut = jax.jit(cut_segments, static_argnums=(2, 3))
    brute, sampled = set(), set()
    for i, tr in enumerate(trs):
        k, done = np.asarray(tr.obs[..., 0]), np.asarray(tr.done)
        brute |= _window_starts(k, done, H)
        x, _, valid = cut(jax.random.PRNGKey(10 + i), tr, 2000, H)
        sampled |= set(np.asarray(x[:, 0, 0])[np.asarray(valid)].astype(int).tolist())
    assert sampled == brute
    if stagger:
        assert brute == set(range(L - H + 1))
    else:  # synchronised envs: rollouts cover episode times 0–9 or 10–19, so 6–9 never start
        assert brute == set(range(0, T - H + 1)) | set(range(T, L - H + 1))


@pytest.mark.parametrize("stagger", [True, False])
def test_pebble_buffer_segment_starts_cover_the_whole_episode(stagger):
    """Replay-buffer segments from a query window shorter than an episode: with staggered
    clocks every start time is reachable (brute force over the window's rows)."""
    window = 12
    trs = _clock_rollouts(stagger, 4)
    buf = ReplayBuffer.create(40, N, 1, 1)
    for tr in trs:
        buf = buf.add(tr.obs, tr.action, tr.next_obs, tr.gt_reward, tr.done, tr.done & ~tr.truncated)
    k = np.concatenate([np.asarray(tr.obs[..., 0]) for tr in trs])[-window:]
    done = np.concatenate([np.asarray(tr.done) for tr in trs])[-window:]
    brute = _window_starts(k, done, H)
    x, _, valid = jax.jit(buf.segments, static_argnums=(1, 2, 3))(jax.random.PRNGKey(5), 2000, H, window)
    sampled = set(np.asarray(x[:, 0, 0])[np.asarray(valid)].astype(int).tolist())
    assert sampled == brute
    assert (brute == set(range(L - H + 1))) == stagger


# --- item 8: PrefPPO's unsupervised pre-training ------------------------------------------------
def test_value_head_reset_keeps_hidden_layers():
    ppo = PPO(3, 2, hidden=(8, 8))
    state = ppo.init(jax.random.PRNGKey(0), PPOHParams())
    new = ppo.reset_value_head(state, jax.random.PRNGKey(7))
    old_p, new_p = state.critic["params"], new.critic["params"]
    for layer in ("Dense_0", "Dense_1"):
        np.testing.assert_array_equal(old_p[layer]["kernel"], new_p[layer]["kernel"])
    assert not np.allclose(old_p["Dense_2"]["kernel"], new_p["Dense_2"]["kernel"])
    assert jax.tree.structure(new.critic) == jax.tree.structure(state.critic)
    np.testing.assert_array_equal(new.actor["params"]["Dense_0"]["kernel"],
                                  state.actor["params"]["Dense_0"]["kernel"])


def test_ppo_reward_scale_is_a_reward_multiplied_before_the_update():
    """``ppo.reward_scale = c`` trains exactly as the reward × c does with scale 1 (GAE and value
    targets see the scaled reward), and changes the update when c ≠ 1."""
    ppo = PPO(3, 2, hidden=(8, 8), num_minibatches=2, epochs=2)
    tenth = PPO(3, 2, hidden=(8, 8), num_minibatches=2, epochs=2, reward_scale=0.1)
    hp = PPOHParams()
    state = ppo.init(jax.random.PRNGKey(0), hp)
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    T, N = 4, 3
    obs, next_obs = jax.random.normal(k[0], (T, N, 3)), jax.random.normal(k[1], (T, N, 3))
    action, reward = jax.random.normal(k[2], (T, N, 2)), jax.random.uniform(k[3], (T, N), maxval=10.0)
    done = jnp.zeros((T, N), bool).at[2, 1].set(True)
    def run(agent, factor=None):  # the by-hand product inside the same program, as the scale's
        update = lambda r: agent.update(state, hp, jax.random.PRNGKey(2), obs, action,
                                        r if factor is None else r * jnp.float32(factor), done, done,
                                        next_obs)
        return jax.jit(update)(reward)

    scaled, m_scaled = run(tenth)
    by_hand, m_hand = run(ppo, 0.1)
    unscaled, m_unscaled = run(ppo)
    for a, b in zip(jax.tree.leaves(scaled), jax.tree.leaves(by_hand), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(float(m_scaled["value_loss"]), float(m_hand["value_loss"]))
    assert float(m_unscaled["value_loss"]) > 10 * float(m_scaled["value_loss"])


def test_ppo_kl_estimate_stays_finite_where_the_ratio_underflows():
    """A narrow policy (σ = e⁻⁸) moved far in one update: some samples' probability ratio
    underflows to 0 in float32 (log-ratio below −103). The update stays finite there (the clipped
    surrogate's gradient is 0), and so must the ``approx_kl`` metric, or the NaN guard stops a
    healthy run (two seeds of the H200 GT-PPO calibration, session 26). The k3 estimate
    ``(r − 1) − log r`` is ``expm1(x) − x ≥ 0`` for a log-ratio x. (XLA's CPU compiler rewrites
    ``log(exp(x))`` to ``x`` inside a jitted update, so there the old ``log(ratio)`` was finite
    too: on CPU the eager check of ``_kl_k3``, each op its own program, is the one with teeth.)"""
    x = jnp.array([-200.0, -104.0, -1.0, 0.0, 3.0], jnp.float32)
    r = jnp.exp(x)  # eager: exp, then log, each its own program
    assert float(r[0]) == 0.0 and np.isinf(float(jnp.log(r)[0]))  # what log(ratio) gives
    np.testing.assert_allclose(_kl_k3(x), np.expm1(np.float64(x)) - np.float64(x), rtol=1e-6)

    ppo = PPO(3, 2, hidden=(8, 8), num_minibatches=2, epochs=2)
    hp = PPOHParams(learning_rate=0.5)
    state = ppo.init(jax.random.PRNGKey(0), hp).replace(log_std=jnp.full((2,), -8.0))
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    T, N = 4, 3
    obs, reward = jax.random.normal(k[0], (T, N, 3)), jax.random.normal(k[1], (T, N))
    action = ppo.sample(state, k[2], obs)
    done = jnp.zeros((T, N), bool)
    new, m = jax.jit(ppo.update)(state, hp, jax.random.PRNGKey(2), obs, action, reward, done, done, obs)
    logp = lambda s: _log_prob(ppo.mean_action(s, obs), s.log_std, action)
    assert float((logp(new) - logp(state)).min()) < -200  # the ratio underflows by the end
    assert all(np.isfinite(np.asarray(leaf)).all() for leaf in jax.tree.leaves(new))
    assert np.isfinite(float(m["approx_kl"])) and float(m["approx_kl"]) > 0


def _bonus_reference(obs, stored, rows, envs, k, scale):
    """Numpy: k-th nearest distance of every obs [T, N, o] among stored[rows, envs], over the
    std of those bonuses (RunningMeanStd from its prior: mean 0, var 1, count 1e-4)."""
    ref = stored[rows, envs].astype(np.float64)
    q = obs.reshape(-1, obs.shape[-1]).astype(np.float64)
    dist = np.sqrt(((q[:, None] - ref[None]) ** 2).sum(-1))
    bonus = np.sort(dist, 1)[:, k - 1]
    n, prior = bonus.size, 1e-4
    total = prior + n
    var = (prior + bonus.var() * n + bonus.mean() ** 2 * prior * n / total) / total
    return scale * bonus.reshape(obs.shape[:2]) / np.sqrt(var)


def test_pretraining_reward_is_the_knn_bonus_and_the_first_session_follows(tiny):
    """Iteration 0 of the tiny run (one pre-training iteration): the PPO reward is the
    normalised k-NN bonus of the rollout's observations (brute-force numpy), linear in the traced
    scale, no labels are asked; iteration 1 runs the first session on the learned reward."""
    p, hp = tiny.program, tiny.hparams
    assert p.pretrain_iters == 1 and p.first_session == 1
    iteration = jax.jit(p.iteration)
    ts0 = p.init(jax.random.PRNGKey(0), hp)
    ts1, m0 = iteration(ts0, hp, jnp.int32(0))
    c = tiny.config
    obs = np.asarray(ts1.pretrain_obs)  # the pre-training rollout, stored
    assert obs.shape == (c.rollout_length, c.num_envs, p.obs_dim) and np.abs(obs).sum() > 0
    key_knn = jax.random.split(ts0.key, 7)[5]  # the iteration's k-NN key (see Train.iteration)
    rows, envs = map(np.asarray, p.reference_index(key_knn, jnp.int32(0)))
    assert rows.max() < c.rollout_length  # neighbours come from pre-training states only
    expected = _bonus_reference(obs, obs, rows, envs, c.prefppo.knn_k, 1.0)
    np.testing.assert_allclose(float(m0["train_reward"]), expected.mean(), rtol=1e-4)
    reward, _ = jax.jit(p.intrinsic_reward)(ts0, hp, key_knn, jnp.int32(0), jnp.asarray(obs))
    np.testing.assert_allclose(np.asarray(reward), expected, rtol=1e-4, atol=1e-5)
    _, m_half = iteration(ts0, hp.replace(entropy_scale=jnp.float32(0.5)), jnp.int32(0))
    np.testing.assert_allclose(float(m_half["train_reward"]), 0.5 * float(m0["train_reward"]), rtol=1e-5)
    assert int(ts1.labels_used) == 0 and np.isnan(float(m0["reward_acc"]))
    ts2, m1 = iteration(ts1, hp, jnp.int32(1))
    assert int(ts2.labels_used) == c.feedback.queries_per_session and np.isfinite(float(m1["reward_acc"]))
    np.testing.assert_array_equal(ts2.pretrain_obs, ts1.pretrain_obs)  # no longer written
    # iteration 1's PPO reward is the refitted model's r̂ on its rollout (replayed here with the
    # iteration's rollout key); train_reward_corr is its Pearson correlation with the true reward
    key_roll = jax.random.split(ts1.key, 7)[1]
    _, tr = jax.jit(lambda: rollout.unroll(p.env, lambda k, o: p.agent.sample(ts1.agent, k, o), ts1.env,
                                           key_roll, c.rollout_length, c.episode_length))()
    r_hat = np.asarray(p.rm.predict(ts2.reward, step_features(tr.obs, tr.action))[0], np.float64)
    np.testing.assert_allclose(float(m1["train_reward"]), r_hat.mean(), rtol=1e-4)
    want = np.corrcoef(r_hat.ravel(), np.asarray(tr.gt_reward, np.float64).ravel())[0, 1]
    np.testing.assert_allclose(float(m1["train_reward_corr"]), want, rtol=1e-4)
    assert abs(want) < 0.999  # a learned reward, not the true one


def test_pearson_matches_numpy_and_is_nan_for_a_constant():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(7, 5)).astype(np.float32)
    b = (0.3 * a + rng.normal(size=(7, 5))).astype(np.float32)
    np.testing.assert_allclose(float(pearson(jnp.asarray(a), jnp.asarray(b))),
                               np.corrcoef(a.ravel(), b.ravel())[0, 1], rtol=1e-5)
    # invariant to a positive affine map of either argument, odd under negation
    np.testing.assert_allclose(float(pearson(jnp.asarray(a), jnp.asarray(4 * b - 2))),
                               float(pearson(jnp.asarray(a), jnp.asarray(b))), rtol=1e-5)
    np.testing.assert_allclose(float(pearson(jnp.asarray(-a), jnp.asarray(b))),
                               -float(pearson(jnp.asarray(a), jnp.asarray(b))), rtol=1e-5)
    assert np.isnan(float(pearson(jnp.asarray(a), jnp.full((7, 5), 2.0))))



# --- reset states kept between unrolls (``fresh_per_episode``) ----------------------------------
class Draws:
    """A brax-style env whose reset state is named by a number drawn from its key: obs = [id, k]
    (k = steps since reset); episodes end only at the time limit."""

    observation_size, action_size = 2, 1

    def reset(self, rng):
        ident, zero = jax.random.uniform(rng), jnp.zeros(())
        return State(pipeline_state=jnp.stack([ident, zero]), obs=jnp.stack([ident, zero]), reward=zero,
                     done=zero, metrics={}, info={})

    def step(self, state, action):
        ps = state.pipeline_state.at[1].add(1.0)
        return state.replace(pipeline_state=ps, obs=ps, reward=jnp.ones(()))


def test_kept_fresh_states_are_redrawn_once_an_episode_and_each_restart_uses_its_own():
    """keep_fresh with episode 12, rollout 4: the carry's states are redrawn exactly at iterations
    0, 3, 6, … (every 12 // 4), from that iteration's reset key as an unroll without kept states
    would draw them; every restart (staggered clocks, so envs end at different iterations) starts
    from the newest draw's state of its own env, and no state starts two episodes."""
    env, n, length, horizon, iters = Draws(), 6, 12, 4, 15
    policy = lambda key, obs: jnp.zeros(obs.shape[:-1] + (1,))
    carry = rollout.reset(env, jax.random.PRNGKey(0), n, length, True, keep_fresh=True)
    assert jax.tree.structure(carry.fresh) == jax.tree.structure(carry.state)
    assert rollout.reset(env, jax.random.PRNGKey(0), n, length, True).fresh is None  # the default
    unroll = jax.jit(lambda c, k, it: rollout.unroll(env, policy, c, k, horizon, length, it=it))
    draw = jax.jit(lambda k: rollout.fresh_states(env, jax.random.split(k)[0], n).obs[:, 0])
    used, obs, done = [], [], []  # per iteration: the states restarts come from; per step: id, done
    for i in range(iters):
        key = jax.random.PRNGKey(100 + i)
        before = np.asarray(carry.fresh.obs[:, 0])
        carry, tr = unroll(carry, key, jnp.int32(i))
        kept = np.asarray(carry.fresh.obs[:, 0])
        # a draw exactly at every third iteration, the same states an unroll without kept ones draws
        np.testing.assert_array_equal(kept, np.asarray(draw(key)) if i % 3 == 0 else before)
        used += [kept] * horizon
        obs.append(np.asarray(tr.obs[:, :, 0]))
        done.append(np.asarray(tr.done))
    obs, done = np.concatenate(obs), np.concatenate(done)
    restarts = []
    for t, e in zip(*np.nonzero(done[:-1]), strict=True):
        assert obs[t + 1, e] == used[t][e]  # restarted from its own env's state of the newest draw
        restarts.append(obs[t + 1, e])
    assert len(restarts) >= n * 2 and len(set(restarts)) == len(restarts)
    with pytest.raises(ValueError, match="needs the iteration"):
        rollout.unroll(env, policy, carry, jax.random.PRNGKey(1), horizon, length)


@pytest.mark.parametrize("make", [tiny_config, tiny_pebble_config], ids=["prefppo", "pebble"])
def test_fresh_per_episode_keeps_the_states_in_the_learners_env_carry(make):
    """The config switch reaches the learners: off (the default), the env carry holds no kept
    states (today's state, checkpoints and goldens); on, it holds one batch of env states, and a
    chunk (whose iterations pass their unbatched iteration to the redraw) traces and keeps it."""
    for on in (False, True):
        c = make()
        c.fresh_per_episode = on
        program, hp = pbrl_jax.make_train(c), hparams_from_config(c)
        ts = jax.eval_shape(program.init, jax.random.PRNGKey(0), hp)
        if not on:
            assert ts.env.fresh is None
            continue
        assert jax.tree.structure(ts.env.fresh) == jax.tree.structure(ts.env.state)
        out, _, _ = jax.eval_shape(program.train_chunk, ts, hp, jnp.int32(0))
        assert jax.tree.map(lambda a: (a.shape, a.dtype), out.env.fresh) == \
            jax.tree.map(lambda a: (a.shape, a.dtype), ts.env.state)
