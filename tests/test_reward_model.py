import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pbrl_jax.reward_model import RewardModel, bradley_terry_loss


def test_bradley_terry_hand_computed():
    # logit 0: P = 1/2 → loss ln 2 whatever the label.
    # logit ln 3: P(σ¹ ≻ σ⁰) = 3/4 → y=1: −ln(3/4); y=0: −ln(1/4); y=0.5: −(ln(3/4)+ln(1/4))/2.
    logits = jnp.array([0.0, np.log(3.0), np.log(3.0), np.log(3.0), -np.log(3.0)])
    labels = jnp.array([1.0, 1.0, 0.0, 0.5, 1.0])
    expected = [np.log(2), -np.log(0.75), -np.log(0.25), -(np.log(0.75) + np.log(0.25)) / 2,
                -np.log(0.25)]
    np.testing.assert_allclose(bradley_terry_loss(logits, labels), expected, rtol=1e-6)


@pytest.fixture(scope="module")
def rm():
    model = RewardModel(input_dim=3, ensemble_size=3, hidden=(8, 8), batch_size=4)
    return model, model.init(jax.random.PRNGKey(0), 1e-2)


def test_predict_is_member_mean_and_std(rm):
    model, state = rm
    x = jax.random.normal(jax.random.PRNGKey(1), (5, 7, 3))
    per_member = np.asarray(model.apply(state, x))
    assert per_member.shape == (3, 5, 7)
    assert np.all(np.abs(per_member) < 1)  # tanh head
    # members differ (independent initialisations)
    assert np.abs(per_member[0] - per_member[1]).max() > 1e-3
    mean, std = model.predict(state, x)
    np.testing.assert_allclose(mean, per_member.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, per_member.std(0), rtol=1e-5, atol=1e-6)


def test_loss_matches_numpy_on_segment_sums(rm):
    model, state = rm
    pairs = jax.random.normal(jax.random.PRNGKey(2), (3, 4, 2, 6, 3))  # [E, B, 2, H, d]
    labels = jnp.array([[1.0, 0.0, 0.5, 1.0]] * 3)
    weights = jnp.array([[1.0, 1.0, 1.0, 0.0]] * 3)  # last pair is padding
    loss, _ = model.loss(state.params, pairs, labels, weights)
    expected = 0.0
    for e in range(3):
        member = jax.tree.map(lambda p, e=e: p[e], state.params)
        r = np.asarray(model.net.apply(member, pairs[e]))[..., 0].sum(-1)  # [B, 2]
        p1 = 1 / (1 + np.exp(-(r[:, 1] - r[:, 0])))
        y = np.asarray(labels[e])
        ce = -(y * np.log(p1) + (1 - y) * np.log(1 - p1))
        expected += (ce * np.asarray(weights[e])).sum() / 3.0
    np.testing.assert_allclose(loss, expected, rtol=1e-5)


def test_normalizer_standardises_weighted_inputs(rm):
    model, state = rm
    x = jnp.concatenate([jax.random.normal(jax.random.PRNGKey(5), (20, 4, 3)) * 5 + 2,
                         jnp.full((10, 4, 3), 1e6)])  # the last 10 are masked out
    st = model.set_normalizer(state, x, jnp.arange(30) < 20)
    xn = np.asarray(model.normalize(st, x[:20])).reshape(-1, 3)
    np.testing.assert_allclose(xn.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(xn.std(0), 1, atol=1e-3)
    # apply normalises: shifting the stats with the data leaves the output unchanged
    shifted = st._replace(x_mean=st.x_mean + 3.0)
    np.testing.assert_allclose(model.apply(shifted, x[:20] + 3.0), model.apply(st, x[:20]), atol=1e-5)


def test_update_learns_a_separable_preference(rm):
    """Segments whose summed first feature is larger are preferred; after training every
    member ranks held-out pairs with a clear gap correctly."""
    model, state = rm

    def batch(key, n):
        x = jax.random.normal(key, (n, 2, 6, 3))
        y = (x[:, 1, :, 0].sum(-1) > x[:, 0, :, 0].sum(-1)).astype(jnp.float32)
        return x, y

    x, y = batch(jax.random.PRNGKey(3), 512)
    step = jax.jit(model.update)
    for i in range(300):
        idx = jax.random.randint(jax.random.PRNGKey(100 + i), (3, 32), 0, 512)
        state, _ = step(state, x[idx], y[idx], jnp.ones((3, 32)))
    xt, yt = batch(jax.random.PRNGKey(4), 400)
    gap = np.abs(np.asarray(xt[:, 1, :, 0].sum(-1) - xt[:, 0, :, 0].sum(-1)))
    clear = gap > 1.0  # pairs whose true returns differ by more than 1 (about 70% of them)
    logits = np.asarray(model.pair_logits(state, xt))[:, clear]  # [E, n_clear]
    acc = ((logits > 0) == (np.asarray(yt)[clear] > 0.5)).mean(-1)
    # Not 1.0: the tanh head bounds each step's reward, so a sum of squashed per-step rewards
    # cannot order every pair exactly as the linear sum does; an untrained member is at ~0.5.
    assert np.all(acc > 0.9), acc
