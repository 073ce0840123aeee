"""Does REED's reward model fit its own (oracle) labels? A unit-level replay of a run's reward side.

    JAX_PLATFORMS=cpu python benchmarks/reed_fit_diagnostic.py --env arm_button_press --sessions 20 \\
        --out benchmarks/results/methods_cpu/reed_fit/diag.json

For each variant, the same data: a fixed set of ``--pairs`` oracle-labelled pairs of random-policy
segments of ``--env`` (labels: the sign of the true return difference) and a replay buffer of
``--buffer`` random-policy transitions. ``--sessions`` times: REED's update (``REED.train``, the
learner hook's, on the buffer; ``reed`` variants only), the session's re-standardisation on a
fresh pool of segments (``reward_model.renormalize = refit``, as ``Feedback.fit``; the first
preserves when REED trained before it), then ``--steps`` Adam steps of the Bradley–Terry fit on
the labelled pairs (``RewardModel.update``, batches of ``--batch`` pairs per member). After each
fit: the ensemble-mean accuracy on the labels (``Feedback.reward_accuracy``'s measure), the loss,
and the network's magnitudes on the labelled steps — the tanh head's pre-activation |u|, the
share of steps with |u| > ``SATURATED`` (tanh' < 1e-7: the Bradley–Terry gradient is gone), the
trunk output's norm ‖h‖ and the leaky units' share of negative pre-activations.

Variants: ``pebble`` (the mlp), ``fusion`` (REED's network, no self-predictive training),
``reed`` (the preset) and any ``--extra name=key=value,...`` (``reed.*`` / ``reward_model.*``
overrides of the preset).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import method_reward_quality as mrq  # noqa: E402

import envs  # noqa: E402
import pbrl_jax  # noqa: E402
from pbrl_jax.config import hparams_from_config  # noqa: E402
from pbrl_jax.feedback.reward_model import RewardModel  # noqa: E402
from pbrl_jax.learners.hooks import LearnerContext  # noqa: E402
from pbrl_jax.methods import reed as reed_lib  # noqa: E402
from pbrl_jax.report.outputs import write_json  # noqa: E402

SATURATED = 8.0  # |u| above this: 1 − tanh(u)² < 5e-7


def config(args, name: str, overrides: dict) -> ml_collections.ConfigDict:
    c = pbrl_jax.default_config("sac")
    c.env = args.env
    c.reward_model.hidden = tuple(args.hidden)
    c.reward_model.batch_size = args.batch
    if name != "pebble":
        c = pbrl_jax.methods.apply(c, "reed")
        if name == "fusion":
            c.reed.enabled = False
    for k, v in overrides.items():
        block, field = k.split(".")
        old = c[block][field]
        c[block][field] = type(old)(v) if not isinstance(old, bool) else v in ("1", "true", "True")
    return c


def spread(a: jax.Array) -> jax.Array:
    """How much rows of ``a [N, k]`` differ, relative to their size: RMS over units of the std
    over rows, over the RMS of the rows' values (0: every row the same, a collapsed representation)."""
    return jnp.sqrt(jnp.mean(jnp.var(a, axis=0)) / jnp.maximum(jnp.mean(a * a), 1e-30))


def probes(rm: RewardModel, reward, x: jax.Array) -> dict[str, float]:
    """Magnitudes of the network on raw features ``x [N, d]`` (every member)."""
    xn = rm.normalize(reward, x)

    def member(p):
        if rm.fusion:
            e = rm.encoder.apply(p["shared"], xn)
            _, h = rm.member.apply(p["member"], e)
            dense = p["member"]["params"]
            last = dense[f"Dense_{len(rm.member.hidden)}"]
            pre = []
            a = e
            for i in range(len(rm.member.hidden)):
                z = a @ dense[f"Dense_{i}"]["kernel"] + dense[f"Dense_{i}"]["bias"]
                pre.append(z)
                a = jax.nn.leaky_relu(z)
            enc = p["shared"]["params"]
            o = rm.obs_dim
            pre_enc = jnp.concatenate([xn[:, :o] @ enc["state"]["kernel"] + enc["state"]["bias"],
                                       xn[:, o:] @ enc["action"]["kernel"] + enc["action"]["bias"]], -1)
        else:
            layers = p["params"]["layers_0"]
            a, pre = xn, []
            n = len([k for k in layers if k.startswith("Dense_")])
            for i in range(n - 1):
                z = a @ layers[f"Dense_{i}"]["kernel"] + layers[f"Dense_{i}"]["bias"]
                pre.append(z)
                a = jax.nn.leaky_relu(z)
            h, last, pre_enc, e = a, layers[f"Dense_{n - 1}"], pre[0], a
        u = (h @ last["kernel"] + last["bias"])[..., 0]
        neg = jnp.mean(jnp.stack([jnp.mean(z < 0) for z in pre]))
        return {"u_abs_mean": jnp.mean(jnp.abs(u)), "u_abs_max": jnp.max(jnp.abs(u)),
                "saturated": jnp.mean(jnp.abs(u) > SATURATED),
                "h_norm": jnp.mean(jnp.linalg.norm(h, axis=-1)),
                "embed_norm": jnp.mean(jnp.linalg.norm(e, axis=-1)), "neg_share": neg,
                "enc_pre_abs": jnp.mean(jnp.abs(pre_enc)),
                "head_w_norm": jnp.linalg.norm(last["kernel"]), "u_std": jnp.std(u),
                "h_spread": spread(h), "embed_spread": spread(e)}

    out = rm.map_members(member, reward.params)
    return {k: float(jnp.mean(v)) for k, v in out.items()} | {
        "saturated_max_member": float(jnp.max(out["saturated"]))}


def accuracy(rm: RewardModel, reward, pairs, labels) -> tuple[float, list[float]]:
    logits = rm.pair_logits(reward, pairs)  # [E, P]
    hard = labels != 0.5
    mean_ok = ((logits.mean(0) > 0) == (labels > 0.5)) & hard
    per = (((logits > 0) == (labels > 0.5)) & hard).sum(-1) / hard.sum()
    return float(mean_ok.sum() / hard.sum()), [float(v) for v in per]


def run_variant(args, name: str, overrides: dict, data, seed: int) -> list[dict]:
    pools, pairs, labels, buf = data
    c = config(args, name, overrides)
    pbrl_jax.validate(c)
    env = envs.make(args.env)
    d = env.observation_size + env.action_size
    rm = RewardModel.from_config(d, c.reward_model, obs_dim=env.observation_size)
    hp = hparams_from_config(c)
    key = jax.random.PRNGKey(seed)
    key_init, key_heads, key_sessions = jax.random.split(key, 3)
    reward = rm.init(key_init, hp.reward_lr)
    if args.from_state and args.warm and name != "pebble":  # the loop's own final reward model
        reward = data_reward(args)
    fixed = bool(args.from_state and (args.loop_stats or args.warm))
    if fixed:  # the loop's last input statistics, kept throughout
        loop = data_reward(args)
        reward = reward._replace(x_mean=loop.x_mean, x_std=loop.x_std)
    reed_on = c.reed.enabled
    if reed_on:
        hook = reed_lib.REED(LearnerContext(config=c, learner="sac", learned=True, rm=rm, pretrain_end=1))
        reed_train = jax.jit(lambda r, h, k, first: hook.train(r, h, buf, hp.extra["reed"], k, first))
        heads = hook._init_heads(key_heads)
        if args.from_state and args.warm:  # the loop's own self-predictive heads
            hs = _state(args)["hook_states"][0]
            heads = jax.tree.map(lambda a: jnp.asarray(a[args.state_seed]), hs.heads)
    e, b = rm.ensemble_size, rm.batch_size

    @jax.jit
    def fit(reward, k):
        def step(st, kk):
            idx = jax.random.randint(kk, (e, b), 0, pairs.shape[0])
            st, m = rm.update(st, rm_pairs[idx], labels[idx], jnp.ones((e, b)))
            return st, m["reward_loss"]

        return jax.lax.scan(step, reward, jax.random.split(k, args.steps))

    rm_pairs = pairs
    flat = pairs.reshape(-1, d)
    rows = []
    for s in range(args.sessions):
        ks = jax.random.fold_in(key_sessions, s)
        row = {"session": s}
        t0 = time.time()
        if reed_on:
            first = s == 0 and not fixed
            reward, heads, loss, valid = reed_train(reward, heads, jax.random.fold_in(ks, 7), first)
            row |= {"reed_loss": float(loss), "reed_valid_loss": float(valid)}
            row |= {f"post_reed_{k}": v for k, v in probes(rm, reward, flat).items()
                    if k in ("u_abs_mean", "saturated", "h_norm")}
            row["post_reed_acc"] = accuracy(rm, reward, pairs, labels)[0]
        if pools is None:  # --from-state: standardise once on the labelled steps, then keep the statistics
            if s == 0 and not (args.warm and name != "pebble") and not fixed:
                reward = rm.set_normalizer(reward, pairs.reshape(-1, d), jnp.ones(flat.shape[0]),
                                           preserve=jnp.bool_(reed_on))
        else:
            pool = pools[s % len(pools)]
            reward = rm.set_normalizer(reward, pool.x, pool.valid, preserve=jnp.bool_(reed_on and s == 0))
        reward, losses = fit(reward, jax.random.fold_in(ks, 1))
        acc, per = accuracy(rm, reward, pairs, labels)
        row |= {"acc": acc, "acc_members": per, "fit_loss_last": float(losses[-10:].mean())}
        row |= probes(rm, reward, flat)
        row["wall_s"] = round(time.time() - t0, 2)
        rows.append(row)
        print(f"  {name} seed={seed} s={s}: " + " ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
            if k != "acc_members"), flush=True)
    return rows


def _state(args):
    import pickle

    with open(args.from_state, "rb") as f:
        return pickle.load(f)


def data_reward(args):
    st = _state(args)
    return jax.tree.map(lambda a: jnp.asarray(a[args.state_seed]), st["reward"])


def state_data(args):
    """(None, labelled pairs, labels, replay buffer) of seed ``--state-seed`` of a pickled train
    state (``reed_in_loop.py --state``)."""
    st = _state(args)
    pick = lambda t: jax.tree.map(lambda a: jnp.asarray(a[args.state_seed]), t)
    prefs, buf = pick(st["prefs"]), pick(st["buffer"])
    n = int(prefs.mask.sum())
    return None, prefs.pairs[:n], prefs.label[:n], buf


def make_data(args, seed: int):
    env = envs.make(args.env)
    key = jax.random.PRNGKey(1000 + seed)
    k_pools, k_lab, k_pairs, k_buf = jax.random.split(key, 4)
    h = 25
    pools = mrq.segment_pools(env, k_pools, args.pools, args.num_envs, 100, args.pool, h)
    lab = mrq.segment_pools(env, k_lab, 1, args.num_envs, 100, 4 * args.pool, h)[0]
    n = int(lab.count)
    i = jax.random.randint(k_pairs, (args.pairs,), 0, n)
    j = (i + jax.random.randint(jax.random.fold_in(k_pairs, 1), (args.pairs,), 1, n)) % n
    pairs = jnp.stack([lab.x[i], lab.x[j]], 1)
    ret = lab.gt.sum(-1)
    labels = (ret[j] > ret[i]).astype(jnp.float32)
    keep = np.asarray(jnp.abs(ret[j] - ret[i]) > 1e-6)
    buf = mrq.replay_buffer(env, k_buf, args.num_envs, 100, args.buffer)
    return pools, pairs[keep], labels[keep], buf


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="arm_button_press")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--sessions", type=int, default=20)
    p.add_argument("--steps", type=int, default=100, help="Adam steps of the fit per session")
    p.add_argument("--batch", type=int, default=64, help="labelled pairs per member per step")
    p.add_argument("--pairs", type=int, default=200)
    p.add_argument("--pool", type=int, default=200)
    p.add_argument("--pools", type=int, default=4)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--buffer", type=int, default=10_000)
    p.add_argument("--hidden", type=int, nargs="+", default=[128, 128, 128])
    p.add_argument("--variants", nargs="+", default=["pebble", "fusion", "reed"])
    p.add_argument("--extra", nargs="*", default=[], help="name=reed.learning_rate=1e-2,reed.epochs=5")
    p.add_argument("--from-state", default="", help="a reed_in_loop.py --state pickle: its labels and buffer")
    p.add_argument("--state-seed", type=int, default=0)
    p.add_argument("--loop-stats", action="store_true", help="--from-state: the loop's input statistics")
    p.add_argument("--warm", action="store_true", help="--from-state: start from the loop's reward model")
    p.add_argument("--out", default="")
    args = p.parse_args()
    variants = {v: {} for v in args.variants}
    for spec in args.extra:
        name, _, rest = spec.partition("=")
        variants[name] = dict(kv.split("=", 1) for kv in rest.split(","))
    result = {"command": " ".join(["python"] + sys.argv), "device": jax.devices()[0].device_kind,
              "jax": jax.__version__, "runs": {}}
    for seed in range(args.seeds):
        data = state_data(args) if args.from_state else make_data(args, seed)
        print(f"seed {seed}: {data[1].shape[0]} labelled pairs, label mean {float(data[2].mean()):.2f}",
              flush=True)
        for name, ov in variants.items():
            result["runs"].setdefault(name, {"overrides": ov, "seeds": []})["seeds"].append(
                run_variant(args, name, ov, data, seed))
            if args.out:
                os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
                write_json(args.out, result)
    print(json.dumps({n: [r["acc"] for r in v["seeds"][0]] for n, v in result["runs"].items()}))


if __name__ == "__main__":
    main()
