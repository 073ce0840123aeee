"""REED (``pbrl_jax.methods.reed``) and the reward model's fusion architecture: both losses against
plain numpy, the stop-gradient on the target, one shared encoder whose gradient sums every
member's, the schedule, the transitions it draws, two values of each traced coefficient in one
trace, and tiny PEBBLE / PrefPPO runs with REED on."""

import math

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest
from conftest import tiny_config, tiny_pebble_config

import pbrl_jax
from pbrl_jax import methods
from pbrl_jax.config import ConfigError, hparams_from_config, traced_fields
from pbrl_jax.feedback.buffers import ReplayBuffer, SegmentPool
from pbrl_jax.feedback.reward_model import RewardModel
from pbrl_jax.learners.hooks import LearnerContext
from pbrl_jax.methods import reed

OBS, A = 3, 2  # obs and action dims of the hand-sized cases
E = 3


def _fusion(**kw):
    return RewardModel(OBS + A, ensemble_size=E, hidden=(8, 6), batch_size=4, architecture="fusion",
                       obs_dim=OBS, state_embed=4, action_embed=2, **kw)


# --- the two objectives against numpy -------------------------------------------------------------
def _np_neg_cos(p, z):
    return -np.mean([p[i] @ z[i] / (np.linalg.norm(p[i]) * np.linalg.norm(z[i])) for i in range(len(p))])


def _np_nt_xent(p, z, t):
    """SimCLR's loss written out: 2B rows, row i's positive its partner, the rest (not i) negatives."""
    f = np.concatenate([p, z]).astype(np.float64)
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    n, b = len(f), len(p)
    total = 0.0
    for i in range(n):
        j = (i + b) % n
        others = [k for k in range(n) if k != i]
        denom = sum(math.exp(f[i] @ f[k] / t) for k in others)
        total += -math.log(math.exp(f[i] @ f[j] / t) / denom)
    return total / n


@pytest.mark.parametrize("seed", [0, 1])
def test_both_losses_match_numpy(seed):
    rng = np.random.default_rng(seed)
    p, z = rng.normal(size=(4, 3)).astype(np.float32), rng.normal(size=(4, 3)).astype(np.float32)
    np.testing.assert_allclose(float(reed.negative_cosine(p, z)), _np_neg_cos(p, z), rtol=1e-5)
    for t in (0.5, 0.1):
        np.testing.assert_allclose(float(reed.nt_xent(p, z, jnp.float32(t))), _np_nt_xent(p, z, t), rtol=1e-5)


def test_the_losses_have_finite_gradients_at_a_zero_vector():
    zero, z = jnp.zeros((2, 3)), jnp.ones((2, 3))
    assert np.isfinite(jax.grad(lambda p: reed.negative_cosine(p, z))(zero)).all()
    assert np.isfinite(jax.grad(lambda p: reed.nt_xent(p, z, jnp.float32(0.5)))(zero)).all()


def test_losses_on_a_hand_computed_case():
    # p ∥ z row by row: cosine 1 → loss −1; p ⟂ z: 0
    p = np.array([[1.0, 0.0], [0.0, 2.0]], np.float32)
    assert float(reed.negative_cosine(p, 3 * p)) == pytest.approx(-1.0)
    assert float(reed.negative_cosine(p, p[::-1])) == pytest.approx(0.0, abs=1e-7)
    # B = 1: the two rows are each other's only candidate, so NT-Xent is −log 1 = 0 whatever they are
    assert float(reed.nt_xent(p[:1], p[1:], jnp.float32(0.5))) == pytest.approx(0.0, abs=1e-6)
    # B = 2, f = (e1, e2, e1, e2): row 0's positive (row 2) has sim 1, its negatives (rows 1, 3) 0:
    # loss = −log(e^{1/t} / (e^{1/t} + 2)) for every row
    t = 0.5
    want = -math.log(math.exp(1 / t) / (math.exp(1 / t) + 2.0))
    assert float(reed.nt_xent(p, p, jnp.float32(t))) == pytest.approx(want, rel=1e-6)


# --- the fusion model: one shared encoder, stop-gradient ---------------------------------------------
def _setup(variant="distill"):
    rm = _fusion()
    state = rm.init(jax.random.PRNGKey(0), 3e-4)
    head = reed.SPRHead(4, 8, predictor=variant == "distill")
    init = lambda k: head.init(k, jnp.zeros((2, 6)), jnp.zeros((2, 4)))
    heads = jax.vmap(init)(jax.random.split(jax.random.PRNGKey(1), E))
    key_x, key_n = jax.random.split(jax.random.PRNGKey(2))
    x = jax.random.normal(key_x, (E, 5, OBS + A))
    nxt = jax.random.normal(key_n, (E, 5, OBS))
    return rm, state, head, heads, x, nxt


def _member(params, m):
    return {"shared": params["shared"], "member": jax.tree.map(lambda a: a[m], params["members"])}


def test_the_members_share_one_encoder_and_its_gradient_sums_every_members():
    rm, state, head, heads, x, nxt = _setup()
    shapes = jax.tree.map(lambda a: a.shape, state.params)
    assert shapes["shared"]["params"]["state"]["kernel"] == (OBS, 4)  # one copy: no member axis
    assert shapes["shared"]["params"]["action"]["kernel"] == (A, 2)
    assert shapes["members"]["params"]["Dense_0"]["kernel"] == (E, 6, 8)  # each member its trunk
    t = jnp.float32(0.5)
    total = lambda p: reed.total_loss(rm, head, "distill", p, heads, x, nxt, t)
    g_total = jax.jit(jax.grad(total))(state.params)["shared"]

    def member_grad(m):
        hm = jax.tree.map(lambda a: a[m], heads)
        def f(shared):
            params = {**_member(state.params, m), "shared": shared}
            return reed.member_loss(rm, head, "distill", params, hm, x[m], nxt[m], t)

        return jax.jit(jax.grad(f))(state.params["shared"])

    per = [member_grad(m) for m in range(E)]
    for g in per:  # every member's loss reaches the shared encoder
        assert all(float(jnp.abs(leaf).sum()) > 0 for leaf in jax.tree.leaves(g))
    summed = jax.tree.map(lambda *g: sum(g), *per)
    for a, b in zip(jax.tree.leaves(g_total), jax.tree.leaves(summed), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    # the total is the sum of the members' losses, each on its own batch
    head_of = lambda m: jax.tree.map(lambda a: a[m], heads)
    member = lambda m: reed.member_loss(rm, head, "distill", _member(state.params, m), head_of(m), x[m],
                                        nxt[m], t)
    want = sum(float(member(m)) for m in range(E))
    assert float(total(state.params)) == pytest.approx(want, rel=1e-6)


def test_the_fusion_rewards_are_the_shared_encoder_then_each_members_trunk():
    rm, state, *_ = _setup()
    x = jax.random.normal(jax.random.PRNGKey(5), (7, OBS + A)) * 2.0
    p = jax.tree.map(np.asarray, state.params)
    leaky = lambda v: np.where(v > 0, v, 0.01 * v)
    enc = p["shared"]["params"]
    xn = np.clip(np.asarray(x), -10, 10)  # the initial normaliser: mean 0, std 1
    e = np.concatenate([leaky(xn[:, :OBS] @ enc["state"]["kernel"] + enc["state"]["bias"]),
                        leaky(xn[:, OBS:] @ enc["action"]["kernel"] + enc["action"]["bias"])], -1)
    out = []
    for m in range(E):
        layers = p["members"]["params"]
        h = e
        for i in range(2):
            h = leaky(h @ layers[f"Dense_{i}"]["kernel"][m] + layers[f"Dense_{i}"]["bias"][m])
        out.append(np.tanh(h @ layers["Dense_2"]["kernel"][m] + layers["Dense_2"]["bias"][m])[:, 0])
    np.testing.assert_allclose(rm.apply(state, x), np.stack(out), rtol=1e-5, atol=1e-6)


def test_preserving_renormalisation_keeps_the_fusion_rewards():
    rm, state, *_ = _setup()
    x = jax.random.normal(jax.random.PRNGKey(6), (50, OBS + A)) * jnp.array([0.1, 2.0, 5.0, 1.0, 0.5]) + 1.0
    a = rm.set_normalizer(state, x, jnp.ones(50), preserve=False)
    moved = x * 1.3 - 0.2
    b = rm.set_normalizer(a, moved, jnp.ones(50), preserve=True)
    assert not np.allclose(a.x_std, b.x_std)
    np.testing.assert_allclose(rm.apply(b, x[:10]), rm.apply(a, x[:10]), rtol=1e-5, atol=1e-5)


def test_per_member_encoders_each_feed_only_their_own_member():
    """``shared_encoder=False`` (REED's layout): an encoder per member. Member m's rewards are its
    own encoder then its own trunk (numpy); its REED loss reaches only encoder m; the preserving
    renormalisation keeps the rewards."""
    rm = _fusion(shared_encoder=False)
    state = rm.init(jax.random.PRNGKey(0), 3e-4)
    shapes = jax.tree.map(lambda a: a.shape, state.params)
    assert shapes["shared"]["params"]["state"]["kernel"] == (E, OBS, 4)  # a member axis now
    assert shapes["shared"]["params"]["action"]["kernel"] == (E, A, 2)
    p = jax.tree.map(np.asarray, state.params)
    kernels = p["shared"]["params"]["state"]["kernel"]
    assert not np.allclose(kernels[0], kernels[1])  # drawn apart
    x = jax.random.normal(jax.random.PRNGKey(5), (7, OBS + A)) * 2.0
    leaky = lambda v: np.where(v > 0, v, 0.01 * v)
    xn = np.clip(np.asarray(x), -10, 10)
    out = []
    for m in range(E):
        enc = jax.tree.map(lambda a, m=m: a[m], p["shared"]["params"])
        h = np.concatenate([leaky(xn[:, :OBS] @ enc["state"]["kernel"] + enc["state"]["bias"]),
                            leaky(xn[:, OBS:] @ enc["action"]["kernel"] + enc["action"]["bias"])], -1)
        layers = p["members"]["params"]
        for i in range(2):
            h = leaky(h @ layers[f"Dense_{i}"]["kernel"][m] + layers[f"Dense_{i}"]["bias"][m])
        out.append(np.tanh(h @ layers["Dense_2"]["kernel"][m] + layers["Dense_2"]["bias"][m])[:, 0])
    np.testing.assert_allclose(rm.apply(state, x), np.stack(out), rtol=1e-5, atol=1e-6)

    _, _, head, heads, xs, nxt = _setup()
    t = jnp.float32(0.5)
    for m in range(E):  # member m's loss alone: a gradient on encoder m, none on the others
        def f(params, m=m):
            one = {"shared": jax.tree.map(lambda a: a[m], params["shared"]),
                   "member": jax.tree.map(lambda a: a[m], params["members"])}
            return reed.member_loss(rm, head, "distill", one, jax.tree.map(lambda a: a[m], heads), xs[m],
                                    nxt[m], t)
        g = jax.grad(f)(state.params)["shared"]
        for leaf in jax.tree.leaves(g):
            assert float(jnp.abs(leaf[m]).sum()) > 0
            assert all(float(jnp.abs(leaf[o]).sum()) == 0 for o in range(E) if o != m)
    total = float(reed.total_loss(rm, head, "distill", state.params, heads, xs, nxt, t))
    assert np.isfinite(total)

    scales = jnp.array([0.1, 2.0, 5.0, 1.0, 0.5])
    data = jax.random.normal(jax.random.PRNGKey(6), (50, OBS + A)) * scales + 1.0
    a = rm.set_normalizer(state, data, jnp.ones(50), preserve=False)
    b = rm.set_normalizer(a, data * 1.3 - 0.2, jnp.ones(50), preserve=True)
    assert not np.allclose(a.x_std, b.x_std)
    np.testing.assert_allclose(rm.apply(b, data[:10]), rm.apply(a, data[:10]), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("variant", reed.VARIANTS)
def test_the_target_branch_gets_no_gradient(variant):
    rm, state, head, heads, x, nxt = _setup(variant)
    m, t = 1, jnp.float32(0.5)
    params, hm = _member(state.params, m), jax.tree.map(lambda a: a[m], heads)
    loss = lambda p, h, n: reed.member_loss(rm, head, variant, p, h, x[m], n, t)
    # no gradient reaches the next state at all …
    assert float(jnp.abs(jax.grad(loss, argnums=2)(params, hm, nxt[m])).max()) == 0.0

    # … and the parameters' gradient is that of the loss with the target as a constant
    z = head.apply(hm, rm.encode_state(params, nxt[m]), method=reed.SPRHead.project)

    def const_target(p, h):
        _, feats = rm.member_features(p, x[m])
        pred = head.apply(h, feats, method=reed.SPRHead.predict)
        return reed.negative_cosine(pred, z) if variant == "distill" else reed.nt_xent(pred, z, t)

    def through_target(p, h):  # the same loss without the stop-gradient: it would differ
        _, feats = rm.member_features(p, x[m])
        pred = head.apply(h, feats, method=reed.SPRHead.predict)
        zz = head.apply(h, rm.encode_state(p, nxt[m]), method=reed.SPRHead.project)
        return reed.negative_cosine(pred, zz) if variant == "distill" else reed.nt_xent(pred, zz, t)

    got = jax.grad(loss, argnums=(0, 1))(params, hm, nxt[m])
    want = jax.grad(const_target, argnums=(0, 1))(params, hm)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(a, b)
    open_grad = jax.grad(through_target)(params, hm)["shared"]["params"]["state"]["kernel"]
    assert not np.allclose(open_grad, got[0]["shared"]["params"]["state"]["kernel"])
    # the state encoder still learns, through the prediction branch's s (not s')
    assert float(jnp.abs(got[0]["shared"]["params"]["state"]["kernel"]).sum()) > 0


def test_the_contrast_variant_has_no_predictor_head():
    d = reed.SPRHead(4, 32, predictor=True).init(jax.random.PRNGKey(0), jnp.zeros((2, 6)), jnp.zeros((2, 4)))
    c = reed.SPRHead(4, 32, predictor=False).init(jax.random.PRNGKey(0), jnp.zeros((2, 6)), jnp.zeros((2, 4)))
    assert set(d["params"]) == {"next_state", "projector", "pred_in", "bn_scale", "bn_bias", "pred_out"}
    assert set(c["params"]) == {"next_state", "projector"}
    assert d["params"]["pred_in"]["kernel"].shape == (32, 4)  # REED's hidden width: 32 / 8


# --- schedule and data ---------------------------------------------------------------------------------
def _hook(config, learner="sac", pretrain_end=5):
    rm = RewardModel.from_config(OBS + A, config.reward_model, obs_dim=OBS)
    return reed.REED(LearnerContext(config=config, learner=learner, learned=True, rm=rm,
                                    pretrain_end=pretrain_end))


def _reed_config(**kw):
    c = methods.apply(tiny_pebble_config(), "reed")
    c.reward_model.hidden = (8,)
    for k, v in kw.items():
        c.reed[k] = v
    return c


def test_reed_trains_in_the_iteration_before_every_interval_th_session():
    c = _reed_config(train_interval=2, transitions=16, batch_size=4, epochs=1)
    c.feedback.session_every, c.feedback.budget, c.feedback.queries_per_session = 3, 50, 10  # 5 sessions
    hook = _hook(c, pretrain_end=5)  # sessions at iterations 5, 8, 11, 14, 17
    buf = ReplayBuffer.create(20, 2, OBS, A)
    data = (jax.random.normal(jax.random.PRNGKey(n), (20, 2, d)) for n, d in enumerate((OBS, A, OBS)))
    buf = buf.add(*data, jnp.zeros((20, 2)), jnp.zeros((20, 2), bool), jnp.zeros((20, 2), bool))
    hp = hparams_from_config(c)
    reward = hook.rm.init(jax.random.PRNGKey(0), 3e-4)
    step = jax.jit(lambda st, r, it: hook.after_update(st, r, buf, hp, jax.random.PRNGKey(1), it))
    st, ran = hook.init(), []
    for it in range(22):
        st, reward, m = step(st, reward, jnp.int32(it))
        if np.isfinite(float(m["reed_loss"])):
            ran.append(it)
    assert ran == [4, 10, 16]  # before sessions 0, 2, 4
    assert int(st.updates) == 3


def test_a_run_whose_first_session_is_at_iteration_0_is_rejected():
    c = _reed_config()
    with pytest.raises(ValueError, match="iteration 0"):
        _hook(c, pretrain_end=0)


def test_transitions_come_from_the_buffer_and_from_consecutive_steps_of_valid_pool_segments():
    c = _reed_config(transitions=64)
    hook = _hook(c, learner="ppo")
    # pool: 6 slots of 4 steps, step features encode (slot, t); slots 1 and 4 invalid, 5 unused
    x = np.zeros((6, 4, OBS + A), np.float32)
    for s in range(6):
        for t in range(4):
            x[s, t] = [s, t, 100 * s + t, -s, -t]
    pool = SegmentPool.create(6, 4, OBS + A).add(jnp.asarray(x[:5]), jnp.zeros((5, 4)),
                                              jnp.array([True, False, True, True, False]))
    sa, nxt = hook.transitions(pool, jax.random.PRNGKey(0))
    sa, nxt = np.asarray(sa), np.asarray(nxt)
    assert set(sa[:, 0].astype(int)) <= {0, 2, 3} and len(set(sa[:, 0].astype(int))) == 3
    assert set(sa[:, 1].astype(int)) == {0, 1, 2}  # t ≤ S − 2: the next step is in the segment
    np.testing.assert_array_equal(nxt, x[sa[:, 0].astype(int), sa[:, 1].astype(int) + 1, :OBS])
    # replay buffer: (obs, action, next_obs) of one row
    buf = ReplayBuffer.create(8, 2, OBS, A)
    obs = jnp.arange(8 * 2 * OBS, dtype=jnp.float32).reshape(8, 2, OBS)
    buf = buf.add(obs, obs[..., :A] + 0.5, obs + 1000.0, jnp.zeros((8, 2)), jnp.zeros((8, 2), bool),
                  jnp.zeros((8, 2), bool))
    sa, nxt = _hook(c).transitions(buf, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(nxt, sa[:, :OBS] + 1000.0)
    np.testing.assert_array_equal(sa[:, OBS:], sa[:, :A] + 0.5)


def test_reed_needs_the_fusion_model_and_validates():
    c = tiny_pebble_config()
    c.reed.enabled = True
    with pytest.raises(ConfigError, match="fusion"):
        pbrl_jax.validate(c)
    c = _reed_config(variant="simclr")
    with pytest.raises(ConfigError, match="reed.variant"):
        pbrl_jax.validate(c)
    c = _reed_config(transitions=10, holdout=0.5, batch_size=8)
    with pytest.raises(ConfigError, match="reed.batch_size"):
        pbrl_jax.validate(c)
    assert {"reed.learning_rate", "reed.temperature"} <= set(traced_fields(_reed_config()))


# --- in the loop ----------------------------------------------------------------------------------------
def test_pebble_with_reed_trains_finite_and_sweeps_both_coefficients_in_one_trace():
    """The contrastive variant on a shrunk tiny PEBBLE: two values of REED's learning rate and
    temperature as one vmapped program (one trace); both runs finite, with different REED losses."""
    c = _reed_config(variant="contrast", transitions=96, batch_size=16, epochs=2)
    c.sac.hidden, c.sac.batch_size, c.reward_model.hidden = (16, 16), 32, (16, 16)
    c.reward_model.updates_per_session, c.pebble.knn_samples = 20, 64
    c.total_env_steps, c.eval_every, c.feedback.session_every = 6400, 40, 10  # sessions at 25, 35, …
    pbrl_jax.validate(c)
    program = pbrl_jax.make_train(c)
    traces = []

    def train(key, hp):
        traces.append(1)
        return program.train(key, hp)

    c2 = ml_collections.ConfigDict(c.to_dict())
    c2.reed.learning_rate, c2.reed.temperature = 3e-2, 0.1
    hp = jax.tree.map(lambda *x: jnp.stack(x), hparams_from_config(c), hparams_from_config(c2))
    _, m = jax.jit(jax.vmap(train))(jax.random.split(jax.random.PRNGKey(0), 2), hp)
    assert len(traces) == 1
    loss, valid = np.asarray(m["reed_loss"]), np.asarray(m["reed_valid_loss"])
    assert np.isfinite(loss[:, 0]).all() and np.isfinite(valid[:, 0]).all()  # sessions 0 (at 25) and 1 (35)
    assert loss[0, 0] != loss[1, 0]
    assert np.isfinite(np.asarray(m["eval_gt_return"])).all()
    assert np.isfinite(np.asarray(m["reward_loss"])[:, 0]).all()
    assert int(np.asarray(m["labels_used"])[:, -1].max()) == c.feedback.budget


def test_prefppo_with_reed_on_its_pool_trains_finite():
    c = methods.apply(tiny_config(), "reed")
    c.reed.transitions, c.reed.batch_size, c.reed.epochs = 64, 8, 2
    pbrl_jax.validate(c)
    program = pbrl_jax.make_train(c)
    _, m = jax.jit(program.train)(jax.random.PRNGKey(0), hparams_from_config(c))
    loss = np.asarray(m["reed_loss"])  # sessions at 1, 3, 5: REED at 0, 2, 4 (chunks of 4)
    assert np.isfinite(loss).all()
    assert np.isfinite(np.asarray(m["eval_gt_return"])).all()
    assert np.isfinite(np.asarray(m["reward_acc"])).all()


@pytest.mark.parametrize("variant", ["distill", "contrast"])
def test_adam_takes_torch_adams_first_step_on_the_sgd_steps_gradient(variant):
    """One REED update of one step (12 training transitions, batch 12, one epoch), SGD and Adam
    on the same keys: SGD moves every weight by −lr·g, so the SGD step gives g; Adam's first step
    from a fresh state is −lr·g/(|g| + 1e-8) (bias-corrected moments m̂ = g, v̂ = g²), for the
    reward params and the heads alike; the tanh head, which the objective does not reach, stays put."""
    kw = dict(variant=variant, transitions=16, holdout=0.25, batch_size=12, epochs=1)
    buf = ReplayBuffer.create(20, 2, OBS, A)
    data = (jax.random.normal(jax.random.PRNGKey(n), (20, 2, d)) for n, d in enumerate((OBS, A, OBS)))
    buf = buf.add(*data, jnp.zeros((20, 2)), jnp.zeros((20, 2), bool), jnp.zeros((20, 2), bool))
    out = {}
    for opt, lr in (("sgd", 1.0), ("adam", 5e-5)):  # SGD at lr 1: its step is −g
        c = _reed_config(optimizer=opt, learning_rate=lr, **kw)
        pbrl_jax.validate(c)
        hook, hp = _hook(c), hparams_from_config(c)
        reward = hook.rm.init(jax.random.PRNGKey(0), 3e-4)
        heads = hook._init_heads(jax.random.PRNGKey(3))
        new, new_heads, _, _ = hook.train(reward, heads, buf, hp.extra["reed"], jax.random.PRNGKey(4),
                                          jnp.bool_(False))
        out[opt] = (reward.params, heads), (new.params, new_heads), lr
    (before, sgd_after, _), (before_a, adam_after, adam_lr) = out["sgd"], out["adam"]
    jax.tree.map(np.testing.assert_array_equal, before, before_a)  # the same start
    grads = jax.tree.map(lambda a, b: np.asarray(a, np.float64) - np.asarray(b), before, sgd_after)

    def check(w, g, a):  # where g is read to better than 1 % (|g| > 1e-4): the step; elsewhere |step| ≤ lr
        w, a, clear = np.asarray(w), np.asarray(a), np.abs(g) > 1e-4
        step = a - w
        np.testing.assert_allclose(step[clear], -adam_lr * np.sign(g[clear]), rtol=2e-2)
        assert (np.abs(step) <= adam_lr * 1.001).all()

    jax.tree.map(check, before, grads, adam_after)
    assert sum(int((np.abs(g) > 1e-4).sum()) for g in jax.tree.leaves(grads)) > 50  # the check has teeth
    head = f"Dense_{len(_reed_config().reward_model.hidden)}"
    np.testing.assert_array_equal(adam_after[0]["members"]["params"][head]["kernel"],
                                  before[0]["members"]["params"][head]["kernel"])
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(b) - np.asarray(a)).max()), before, adam_after)
    assert max(jax.tree.leaves(moved)) == pytest.approx(adam_lr, rel=1e-3)  # |step| = lr where g ≠ 0


def test_reed_optimizer_is_validated():
    with pytest.raises(ConfigError, match="reed.optimizer"):
        pbrl_jax.validate(_reed_config(optimizer="rmsprop"))
