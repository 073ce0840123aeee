"""MRN (``pbrl_jax.methods.mrn``): the pseudo-updated critic and the outer-loss gradient against a
plain-numpy reference (analytic inner gradient, finite differences for the outer one), its
schedule, the step on a state, and a tiny PEBBLE run with two values of every traced coefficient
(and the step off) in one trace."""

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest
from conftest import tiny_pebble_config

import pbrl_jax
from pbrl_jax import methods
from pbrl_jax.agents.sac import SAC, Batch, SACHParams
from pbrl_jax.config import hparams_from_config, traced_fields
from pbrl_jax.feedback.buffers import PreferenceBuffer
from pbrl_jax.feedback.reward_model import INPUT_CLIP, RewardModel
from pbrl_jax.methods import mrn

OBS, A, B, P = 2, 1, 5, 4  # obs and action dims, SAC batch, labelled pairs
GAMMA, LR = 0.9, 0.05


# --- plain-numpy reference ----------------------------------------------------------------------
def _np(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tree)


def _mlp(p, x, act):
    """One hidden layer: act(x W₀ + b₀) W₁ + b₁ → [N] (flax Dense names)."""
    h = act(x @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"])
    return (h @ p["Dense_1"]["kernel"] + p["Dense_1"]["bias"])[:, 0]


def _relu(z):
    return np.maximum(z, 0.0)


def _q(critic, head, x):
    return _mlp(jax.tree.map(lambda v: v[head], critic)["params"], x, _relu)


def _r_hat(phi, mu, sigma, x):
    z = np.clip((x - mu) / sigma, -INPUT_CLIP, INPUT_CLIP)
    members = [np.tanh(_mlp(jax.tree.map(lambda v, e=e: v[e], phi)["params"]["layers_0"], z, np.tanh))
               for e in range(phi["params"]["layers_0"]["Dense_0"]["bias"].shape[0])]
    return np.mean(members, axis=0)


def _pseudo_critic_np(critic, x, y, lr):
    """θ − η ∇_θ Σ_h mean_B (Q_h(x) − y)², the gradient written out by hand (one ReLU layer)."""
    out = jax.tree.map(np.copy, critic)
    for h in range(2):
        p = jax.tree.map(lambda v, h=h: v[h], critic)["params"]
        (w0, b0), (w1, b1) = ((p[d]["kernel"], p[d]["bias"]) for d in ("Dense_0", "Dense_1"))
        z = x @ w0 + b0
        hid = _relu(z)
        g = 2.0 * (hid @ w1 + b1 - y[:, None]) / len(y)  # dL/dQ [B, 1]
        dz = (g @ w1.T) * (z > 0)
        grads = {"Dense_0": {"kernel": x.T @ dz, "bias": dz.sum(0)},
                 "Dense_1": {"kernel": hid.T @ g, "bias": g.sum(0)}}
        for layer in grads:
            for name in grads[layer]:
                out["params"][layer][name][h] = p[layer][name] - lr * grads[layer][name]
    return out


def _bt_ce(logit, label):
    return -(label * np.log(1 / (1 + np.exp(-logit))) + (1 - label) * np.log(1 / (1 + np.exp(logit))))


def _outer_np(phi, case):
    c = case
    y = _r_hat(phi, c["mu"], c["sigma"], c["x"]) + GAMMA * c["discount"] * c["next_v"]
    critic = _pseudo_critic_np(c["critic"], c["x"], y, LR)
    total = 0.0
    for h in range(2):
        logit = _q(critic, h, c["x0"][:, 1]) - _q(critic, h, c["x0"][:, 0])
        total += (_bt_ce(logit, c["labels"]) * c["weights"]).sum() / c["weights"].sum()
    return total


@pytest.fixture(scope="module")
def case():
    """A hand-sized SAC (one ReLU layer of 4) and a 2-member reward model (one tanh layer of 3)
    with non-trivial input statistics; a batch of 5 transitions and 4 pairs, one unlabelled."""
    sac = SAC(OBS, A, hidden=(4,), activation="relu")
    rm = RewardModel(OBS + A, ensemble_size=2, hidden=(3,), activation="tanh")
    k = jax.random.split(jax.random.PRNGKey(3), 8)
    agent = sac.init(k[0], SACHParams())
    reward = rm.init(k[1], jnp.float32(1e-2))
    reward = reward._replace(x_mean=jnp.array([0.3, -0.2, 0.1]), x_std=jnp.array([1.5, 0.7, 1.0]))
    obs, next_obs = jax.random.normal(k[2], (B, OBS)), jax.random.normal(k[3], (B, OBS))
    action = jax.random.uniform(k[4], (B, A), minval=-1, maxval=1)
    batch = Batch(obs=obs, action=action, reward=jax.random.normal(k[7], (B,)), next_obs=next_obs,
                  discount=jnp.array([1.0, 1.0, 0.0, 1.0, 1.0]))
    next_v = mrn.next_value(sac, agent, next_obs, k[5])
    x0 = jax.random.normal(k[6], (P, 2, OBS + A))
    labels, weights = jnp.array([1.0, 0.0, 0.5, 1.0]), jnp.array([1.0, 1.0, 1.0, 0.0])
    x = np.concatenate([np.asarray(obs), np.asarray(action)], -1).astype(np.float64)
    return dict(sac=sac, rm=rm, agent=agent, reward=reward, batch=batch, next_v=next_v, x0j=x0,
                labels_j=labels, weights_j=weights, key=k[5],
                critic=_np(agent.critic), x=x, mu=np.asarray(reward.x_mean, np.float64),
                sigma=np.asarray(reward.x_std, np.float64), discount=np.asarray(batch.discount, np.float64),
                next_v_np=np.asarray(next_v, np.float64), x0=np.asarray(x0, np.float64),
                labels=np.asarray(labels, np.float64), weights=np.asarray(weights, np.float64))


def test_the_inner_loss_on_the_batch_reward_is_sacs_critic_loss(case):
    """With r = the batch's reward, L(θ) and its next-state value are SAC's own critic loss (same key)."""
    c, sac = case, case["sac"]
    ours = mrn.inner_loss(sac, c["agent"].critic, c["batch"].obs, c["batch"].action, c["batch"].reward,
                          c["batch"].discount, c["next_v"], GAMMA)
    theirs = sac.critic_loss(c["agent"].critic, c["agent"], SACHParams(gamma=GAMMA), c["batch"], c["key"])[0]
    np.testing.assert_allclose(float(ours), float(theirs), rtol=1e-6)
    # the stopped part: min over the target heads of Q(s′, a′) − α log π(a′ | s′), a′ from the same key
    a_next, logp = sac.sample_with_log_prob(c["agent"].actor, c["key"], c["batch"].next_obs)
    tq = np.asarray(sac.q_values(c["agent"].target_critic, c["batch"].next_obs, a_next), np.float64)
    want = tq.min(0) - np.exp(float(c["agent"].log_alpha)) * np.asarray(logp, np.float64)
    np.testing.assert_allclose(np.asarray(c["next_v"]), want, rtol=1e-5, atol=1e-6)


def test_the_pseudo_updated_critic_is_one_sgd_step_of_the_critic_loss_on_r_hat(case):
    c = dict(case, next_v=case["next_v_np"])
    r_hat = c["rm"].apply(c["reward"], mrn.step_features(c["batch"].obs, c["batch"].action)).mean(0)
    want_r = _r_hat(_np(c["reward"].params), c["mu"], c["sigma"], c["x"])
    np.testing.assert_allclose(np.asarray(r_hat), want_r, rtol=1e-5, atol=1e-6)
    ours = mrn.pseudo_critic(c["sac"], c["agent"].critic, c["batch"].obs, c["batch"].action, r_hat,
                             c["batch"].discount, case["next_v"], GAMMA, LR)
    y = np.asarray(r_hat, np.float64) + GAMMA * c["discount"] * c["next_v"]
    want = _pseudo_critic_np(c["critic"], c["x"], y, LR)
    moved = 0.0
    for o, w, before in zip(jax.tree.leaves(ours), jax.tree.leaves(want), jax.tree.leaves(c["critic"]),
                            strict=True):
        np.testing.assert_allclose(np.asarray(o), w, rtol=1e-5, atol=1e-6)
        moved = max(moved, np.abs(w - before).max())
    assert moved > 1e-3  # the step moved the critic (not a vacuous comparison)


def test_the_outer_gradient_matches_finite_differences_through_the_pseudo_step(case):
    """∂/∂φ of the outer loss, with the pseudo step in between, against central differences of
    the plain-numpy outer loss in float64 over every reward parameter."""
    c = dict(case, next_v=case["next_v_np"])
    objective = lambda p: mrn.meta_objective(c["rm"], c["sac"], p, c["reward"], c["agent"], c["batch"],
                                             case["next_v"], c["x0j"], c["labels_j"], c["weights_j"],
                                             GAMMA, LR, OBS)
    loss, grads = jax.value_and_grad(objective)(c["reward"].params)
    phi = _np(c["reward"].params)
    np.testing.assert_allclose(float(loss), _outer_np(phi, c), rtol=1e-5)
    leaves, tree = jax.tree.flatten(phi)
    eps, fd = 1e-5, []
    for i, leaf in enumerate(leaves):
        g = np.zeros_like(leaf)
        for idx in np.ndindex(leaf.shape):
            hi, lo = [x.copy() for x in leaves], [x.copy() for x in leaves]
            hi[i][idx] += eps
            lo[i][idx] -= eps
            g[idx] = (_outer_np(jax.tree.unflatten(tree, hi), c)
                      - _outer_np(jax.tree.unflatten(tree, lo), c)) / (2 * eps)
        fd.append(g)
    ours = np.concatenate([np.asarray(x, np.float64).ravel() for x in jax.tree.leaves(grads)])
    want = np.concatenate([x.ravel() for x in fd])
    assert np.abs(want).max() > 1e-4  # the critic passes a real gradient to the reward
    np.testing.assert_allclose(ours, want, rtol=1e-3, atol=1e-4 * np.abs(want).max())
    # no gradient without the pseudo step: at η = 0 the critic does not depend on φ
    still = jax.grad(lambda p: mrn.meta_objective(c["rm"], c["sac"], p, c["reward"], c["agent"], c["batch"],
                                                  case["next_v"], c["x0j"], c["labels_j"], c["weights_j"],
                                                  GAMMA, 0.0, OBS))(c["reward"].params)
    assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree.leaves(still))


def test_meta_steps_fall_on_the_multiples_of_meta_every():
    for per_iter, every in ((80, 160), (80, 100), (50, 1000), (160, 1000), (80, 40)):
        counts = [int(mrn.meta_steps_in(jnp.int32(it), per_iter, every)) for it in range(60)]
        want = [sum(1 for s in range(it * per_iter + 1, (it + 1) * per_iter + 1) if s % every == 0)
                for it in range(60)]
        assert counts == want


def test_the_outer_loss_reads_the_newest_labelled_pairs_and_each_segments_first_core_step():
    prefs = PreferenceBuffer.create(8, 7, 3)  # stored length 7 = H 5 + 2 × context 1
    pairs = jnp.arange(8 * 2 * 7 * 3, dtype=jnp.float32).reshape(8, 2, 7, 3)
    prefs = prefs.replace(pairs=pairs, label=jnp.arange(8) / 10.0,
                          mask=jnp.array([1, 1, 1, 0, 1, 1, 0, 0], bool), size=jnp.int32(5))
    got, labels, weights = mrn.newest_pairs(prefs, 3)  # slots 2, 3, 4
    np.testing.assert_array_equal(np.asarray(got), np.asarray(pairs[2:5]))
    np.testing.assert_allclose(np.asarray(labels), [0.2, 0.3, 0.4])
    np.testing.assert_array_equal(np.asarray(weights), [1.0, 0.0, 1.0])  # slot 3 was skipped
    _, _, w = mrn.newest_pairs(prefs.replace(size=jnp.int32(2)), 3)  # fewer than 3 so far
    np.testing.assert_array_equal(np.asarray(w), [0.0, 1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(mrn.first_steps(pairs, 5)), np.asarray(pairs[:, :, 1]))


# --- in PEBBLE ----------------------------------------------------------------------------------
def _mrn_config():
    """A tiny PEBBLE on point_mass with MRN: 80 env steps an iteration, a meta step every 2
    iterations, sessions of 10 labels at iterations 10, 20, 30 (30 labels): the step runs from
    iteration 10 until the third session spends the budget."""
    c = tiny_pebble_config()
    c.sac.hidden, c.sac.batch_size, c.reward_model.hidden = (16, 16), 32, (16, 16)
    c.reward_model.updates_per_session, c.pebble.knn_samples = 20, 64
    c.pebble.random_steps, c.pebble.pretrain_steps = 160, 640
    c.total_env_steps, c.eval_every, c.feedback.session_every = 3200, 10, 10
    c.feedback.budget, c.feedback.queries_per_session, c.feedback.query_window = 30, 10, 100
    c = methods.apply(c, "mrn")
    c.mrn.meta_every = 160
    pbrl_jax.validate(c)
    return c


def test_mrn_preset_switches_the_hook_on_for_pebble_only():
    c = _mrn_config()
    assert c.mrn.reward_batch == 10 and {"mrn.outer_weight", "mrn.inner_lr"} <= set(traced_fields(c))
    assert "mrn.outer_weight" not in traced_fields(tiny_pebble_config())  # off: not in the program
    program = pbrl_jax.make_train(c)
    assert [type(h) for h in program.hooks] == [mrn.MetaRewardStep]
    assert "mrn_outer_loss" in program.nan_metrics
    with pytest.raises(ValueError, match="PEBBLE"):
        methods.apply(pbrl_jax.default_config("ppo"), "mrn")
    bad = ml_collections.ConfigDict(c.to_dict())
    bad.mrn.reward_batch, bad.mrn.outer_weight = 31, -1.0
    with pytest.raises(pbrl_jax.ConfigError, match="mrn.reward_batch.*mrn.outer_weight|mrn.outer_weight"):
        pbrl_jax.validate(bad)


def test_a_tiny_pebble_run_with_mrn_sweeps_its_coefficients_in_one_trace_and_the_step_moves_the_reward():
    """Three arms in one vmapped program (one trace): MRN at (outer_weight, inner_lr) = (0.1, the
    critic's lr) and (0.5, 1e-3), and outer_weight 0 (the step off, same keys): the metrics are
    finite, the outer loss is reported exactly in the chunks with meta steps while labels remain,
    and the reward models of the runs with the step differ from the one without it."""
    c = _mrn_config()
    program = pbrl_jax.make_train(c)
    traces = []

    def train(key, hp):
        traces.append(1)
        return program.train(key, hp)

    arms = [(0.1, 0.0), (0.0, 0.0), (0.5, 1e-3)]
    hps = []
    for weight, lr in arms:
        ci = ml_collections.ConfigDict(c.to_dict())
        ci.mrn.outer_weight, ci.mrn.inner_lr = weight, lr
        hps.append(hparams_from_config(ci))
    hp = jax.tree.map(lambda *x: jnp.stack(x), *hps)
    # one seed for all: the arms differ by the step only
    key = jnp.broadcast_to(jax.random.PRNGKey(0), (len(arms), 2))
    ts, m = jax.jit(jax.vmap(train))(key, hp)
    assert len(traces) == 1
    assert np.isfinite(np.asarray(m["eval_gt_return"])).all()
    assert np.isfinite(np.asarray(m["critic_loss"])).all()
    outer = np.asarray(m["mrn_outer_loss"])  # [arm, chunk of 10 iterations]
    # chunk 0: pre-training; chunks 1, 2: sessions at 10 and 20, steps at every 2nd iteration;
    # chunk 3 onwards: the third session (iteration 30) spent the budget
    assert np.isfinite(outer[[0, 2], 1:3]).all()
    assert np.isnan(outer[:, 0]).all() and np.isnan(outer[:, 3:]).all()
    assert (outer[[0, 2], 1:3] > 0).all()
    assert np.isnan(outer[1]).all()  # outer_weight 0: a loss of 0 · … is reported as no step
    params = [jax.tree.map(lambda x, i=i: np.asarray(x[i]), ts.reward.params) for i in range(len(arms))]
    differs = lambda a, b: any(not np.array_equal(x, y)
                               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))
    assert differs(params[0], params[1]) and differs(params[2], params[1]) and differs(params[0], params[2])
