"""The reward models that RIME, SURF and REED learn, against plain PEBBLE's, on the same data and labels.

    python benchmarks/method_reward_quality.py --experiment rime   # mistake ε = 0.3, 400 labels
    python benchmarks/method_reward_quality.py --experiment surf   # oracle, 100 and 200 labels
    python benchmarks/method_reward_quality.py --experiment reed --queries 10   # oracle, 50 and 100

Data: segments of ``--env`` (default arm_reach) under a uniform-random policy, the same for every
variant of a seed (PEBBLE's first sessions see exactly such data; a random arm reaches the goal in
~30 % of its episodes, so the true reward varies). Each feedback session draws a fresh pool of
segments, asks ``--queries`` uniform queries of the scripted teacher and re-fits the ensemble
through ``pbrl_jax.feedback.session.Feedback.session`` — the code path of a training run, methods
included (SURF's unlabelled pairs come from the session's pool). Segments are stored with
``crop.window`` steps of context on each side for every variant; the teacher, the query scores
and the plain model see the H core steps, so every variant gets the same queries and the same
labels.

Measured on held-out random-policy segments: the accuracy of the ensemble-mean preference on
random pairs against the *true* preference (ties left out), and the per-step Pearson
correlation of the ensemble-mean r̂ with the true reward. Mean ± sample std over ``--seeds``.

- ``rime``: teacher = mistake with ε = 0.3, PEBBLE's B-Pref fit (epochs, ≤ 50 per session);
  plain vs ``rime.enabled``; with ``--warm-start`` also ``rime_warm``: RIME with its warm start
  (``rime.warm_start_step``, the learner's step) on ``--pretrain-steps`` random-policy transitions
  of the env standing in for PEBBLE's pre-training buffer (PEBBLE's are an exploring SAC's), for
  ``rime.warm_start_steps`` × the SAC updates of PEBBLE's default pre-training (9,000 env steps,
  57 iterations × 40 updates = 2,280; RIME: 5 per update = 11,400 MSE steps), then the same
  sessions.
- ``surf``: oracle teacher, few labels (``--budgets``); plain vs SURF's preset (``surf`` +
  ``crop``), the default steps fit.
- ``surf_schedule``: oracle teacher, few labels; the DMC configs' reward fits at batch 128 (the
  references'): ``pebble`` B-Pref's (≤ ``--reward-update`` 50 epochs, stop above 0.97),
  ``surf_passes`` SURF as ``configs/dmc/walker_walk_surf.py`` had it before 2026-12-25
  (``--surf-update`` passes a session, no stop: as many steps while labels ≤ 128) and ``surf``
  SURF's own schedule (``fit = "iterations"``: ceil(``--surf-update`` × labels / 128) steps).
- ``reed``: oracle teacher, few labels (``--budgets``, default 50 and 100, ``--queries`` 10);
  plain vs ``fusion`` (REED's reward network, no self-predictive training: the architecture
  alone) vs REED's preset (``reed``: before every session, ``REED.train`` — the learner hook's
  update — on a replay buffer of ``--pretrain-steps`` random-policy transitions of the env, the
  buffer PEBBLE's first session sees), the default steps fit.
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

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
import pbrl_jax  # noqa: E402
from pbrl_jax.config import hparams_from_config  # noqa: E402
from pbrl_jax.feedback.buffers import ReplayBuffer  # noqa: E402
from pbrl_jax.feedback.reward_model import RewardModel  # noqa: E402
from pbrl_jax.feedback.session import Feedback, FeedbackState, Segments  # noqa: E402
from pbrl_jax.learners import (
    exploration,  # noqa: E402
    rollout,
)
from pbrl_jax.learners.prefppo import cut_segments  # noqa: E402
from pbrl_jax.methods import reed as reed_lib  # noqa: E402
from pbrl_jax.methods import rime as rime_lib  # noqa: E402
from pbrl_jax.report.outputs import write_json  # noqa: E402


def base_config(args, budget: int, teacher: str) -> ml_collections.ConfigDict:
    c = pbrl_jax.default_config("sac")
    c.env = args.env
    c.feedback.budget, c.feedback.queries_per_session = budget, args.queries
    c.feedback.query_method = "uniform"
    c.feedback.session_every = 1  # the sessions here are back to back (no learner between them)
    c.teacher = pbrl_jax.feedback.teachers.teacher_config(teacher)
    if teacher == "mistake":
        c.teacher.eps_mistake = args.eps_mistake
    return c


def variants(args, experiment: str, budget: int) -> dict[str, ml_collections.ConfigDict]:
    if experiment == "rime":
        plain = base_config(args, budget, "mistake")
        plain.reward_model.fit = "epochs"  # PEBBLE's (B-Pref's) schedule, which RIME modifies
        rime = ml_collections.ConfigDict(plain.to_dict())
        rime.rime.enabled = True
        out = {"pebble": plain, "rime": rime}
        if args.warm_start:
            warm = ml_collections.ConfigDict(rime.to_dict())
            warm.rime.warm_start = True
            out["rime_warm"] = warm
        return out
    plain = base_config(args, budget, "oracle")
    if experiment == "surf_schedule":
        plain.reward_model.batch_size = 128
        plain.feedback.segment_length = args.segment_length
        plain.reward_model.fit, plain.reward_model.max_epochs = "epochs", args.reward_update
        old = pbrl_jax.methods.apply(plain, "surf")
        old.reward_model.max_epochs = old.reward_model.min_epochs = args.surf_update
        new = pbrl_jax.methods.apply(plain, "surf")
        new.reward_model.fit, new.reward_model.max_epochs = "iterations", args.surf_update
        return {"pebble": plain, "surf_passes": old, "surf": new}
    if experiment == "reed":
        fusion = ml_collections.ConfigDict(plain.to_dict())
        fusion.reward_model.architecture = "fusion"
        return {"pebble": plain, "fusion": fusion, "reed": pbrl_jax.methods.apply(plain, "reed")}
    surf = ml_collections.ConfigDict(plain.to_dict())
    surf.surf.enabled = surf.crop.enabled = True
    return {"pebble": plain, "surf": surf}


def segment_pools(env, key, num_pools: int, num_envs: int, length: int, per_pool: int, stored: int):
    """``num_pools`` pools of ``per_pool`` random-policy segments of ``stored`` steps."""
    a = env.action_size
    policy = lambda k, o: jax.random.uniform(k, o.shape[:-1] + (a,), minval=-1.0, maxval=1.0)

    @jax.jit
    def pool(k):
        k_reset, k_roll, k_cut = jax.random.split(k, 3)
        carry = rollout.reset(env, k_reset, num_envs, length, stagger=True)
        _, tr = rollout.unroll(env, policy, carry, k_roll, length, length)
        x, gt, valid = cut_segments(k_cut, tr, per_pool, stored)
        return Segments(x=x, gt=gt, valid=valid, count=jnp.int32(per_pool))

    return [pool(k) for k in jax.random.split(key, num_pools)]


def pretrain_updates(c) -> int:
    """SAC updates of PEBBLE's pre-training phase under config ``c`` (``pebble_phases``)."""
    from pbrl_jax.learners.pebble import pebble_phases, updates_per_iter

    random_iters, pretrain_end = pebble_phases(c)
    return (pretrain_end - random_iters) * updates_per_iter(c)


def _random_rollout(env, key, num_envs: int, length: int, steps: int):
    """``ceil(steps / num_envs)`` uniform-random steps of ``num_envs`` envs: (steps per env, the
    rollout's transitions ``[T, N, ...]``)."""
    a = env.action_size
    policy = lambda k, o: jax.random.uniform(k, o.shape[:-1] + (a,), minval=-1.0, maxval=1.0)
    per = -(-steps // num_envs)
    k_reset, k_roll = jax.random.split(key)
    carry = rollout.reset(env, k_reset, num_envs, length, stagger=True)
    _, tr = jax.jit(lambda c, k: rollout.unroll(env, policy, c, k, per, length))(carry, k_roll)
    return per, tr


def transitions(env, key, num_envs: int, length: int, steps: int) -> tuple[jax.Array, jax.Array]:
    """(obs ``[N, o]``, step features ``[N, o + a]``) of ``steps`` random-policy transitions."""
    _, tr = _random_rollout(env, key, num_envs, length, steps)
    obs = tr.obs.reshape(-1, tr.obs.shape[-1])[:steps]
    return obs, jnp.concatenate([tr.obs, tr.action], -1).reshape(-1, obs.shape[-1] + env.action_size)[:steps]


def replay_buffer(env, key, num_envs: int, length: int, steps: int) -> ReplayBuffer:
    """A replay buffer of ``steps`` random-policy transitions (``num_envs`` columns)."""
    per, tr = _random_rollout(env, key, num_envs, length, steps)
    buf = ReplayBuffer.create(per, num_envs, env.observation_size, env.action_size)
    return buf.add(tr.obs, tr.action, tr.next_obs, tr.gt_reward, tr.done, tr.done & ~tr.truncated)


def jitted_reed_update(hook, buf: ReplayBuffer, hp):
    """``hook.train`` (one REED update) on ``buf``, jitted: (reward, heads, key, first) -> its outputs."""
    return jax.jit(lambda r, h, k, first: hook.train(r, h, buf, hp.extra["reed"], k, first))


def warm_start(rm: RewardModel, reward, c, hp, obs, x, key, num_steps: int):
    """RIME's warm start on a fixed set of transitions, as ``pebble.PEBBLE.warm_start_reward`` on
    its replay buffer: each step a batch of ``sac.batch_size`` of them, the k-NN bonus of its obs
    among ``pebble.knn_samples`` of the obs, one ``rime.warm_start_step``."""
    n = obs.shape[0]

    def step(carry, k):
        reward, st = carry
        k_idx, k_ref = jax.random.split(k)
        idx = jax.random.randint(k_idx, (c.sac.batch_size,), 0, n)
        ref = jax.random.randint(k_ref, (c.pebble.knn_samples,), 0, n)
        bonus = exploration.knn_distance(obs[idx], obs[ref], c.pebble.knn_k)
        lr = hp.extra["rime"].warm_start_lr
        reward, st, loss = rime_lib.warm_start_step(rm, reward, st, x[idx], bonus, lr)
        return (reward, st), loss

    run = jax.jit(lambda r, k: jax.lax.scan(step, (r, rime_lib.WarmStartState.create()),
                                            jax.random.split(k, num_steps)))
    (reward, _), losses = run(reward, key)
    return reward, np.asarray(losses)


def quality(rm: RewardModel, fb: Feedback, state, held: Segments, key) -> dict[str, float]:
    """Held-out pair accuracy against the true preference and per-step correlation with the truth."""
    x, gt = fb.core(held.x), fb.core(held.gt, axis=-1)
    n = x.shape[0]
    i = jax.random.randint(key, (4000,), 0, n)
    j = (i + jax.random.randint(jax.random.fold_in(key, 1), (4000,), 1, n)) % n
    pairs = jnp.stack([x[i], x[j]], 1)
    true = gt[j].sum(-1) - gt[i].sum(-1)
    ok = held.valid[i] & held.valid[j] & (jnp.abs(true) > 1e-6)
    logits = rm.pair_logits(state, pairs).mean(0)
    acc = float(jnp.sum(((logits > 0) == (true > 0)) & ok) / jnp.sum(ok))
    r_hat = np.asarray(rm.predict(state, x)[0])[np.asarray(held.valid)].ravel()
    r_true = np.asarray(gt)[np.asarray(held.valid)].ravel()
    return {"pair_acc_true": acc, "step_corr": float(np.corrcoef(r_hat, r_true)[0, 1])}


def run_seed(args, experiment: str, budget: int, seed: int) -> dict[str, dict]:
    configs = variants(args, experiment, budget)
    window = max(c.crop.window for c in configs.values())
    if args.only:  # the others' numbers are those of an earlier run (same seeds, same data)
        configs = {k: v for k, v in configs.items() if k in args.only}
    for c in configs.values():
        c.crop.window = window  # the same stored segments (and so the same labels) for every variant
        pbrl_jax.validate(c)
    env = envs.make(args.env)
    h = args.segment_length
    stored = h + 2 * window
    sessions = -(-budget // args.queries)
    key = jax.random.PRNGKey(seed)
    key_data, key_held, key_init, key_sessions, key_eval = jax.random.split(key, 5)
    pools = segment_pools(env, key_data, sessions, args.num_envs, args.episode_length, args.pool, stored)
    held = segment_pools(env, key_held, 1, args.num_envs, args.episode_length, 4 * args.pool, stored)[0]
    out = {}
    for name, c in configs.items():
        d = env.observation_size + env.action_size
        rm = RewardModel.from_config(d, c.reward_model, obs_dim=env.observation_size)
        warm = rime_lib.warm_starts(c)
        reed_on = c.reed.enabled
        fb = Feedback(rm, c.feedback, c.reward_model, config=c, warm_started=warm or reed_on)
        hp = hparams_from_config(c)
        reward, extra = rm.init(key_init, hp.reward_lr), {}
        if warm:  # the same pre-training transitions for every seed's variant
            t0 = time.time()
            obs, x = transitions(env, jax.random.fold_in(key_data, 1), args.num_envs, args.episode_length,
                                 args.pretrain_steps)
            n_steps = args.warm_steps or c.rime.warm_start_steps * pretrain_updates(c)
            reward, losses = warm_start(rm, reward, c, hp, obs, x, jax.random.fold_in(key_init, 1), n_steps)
            extra = {"warm_start_steps": n_steps, "warm_start_loss_first": float(losses[:100].mean()),
                     "warm_start_loss_last": float(losses[-100:].mean()),
                     "warm_start_s": round(time.time() - t0, 1)}
        st = FeedbackState(reward=reward, prefs=fb.create_prefs(d),
                           labels_used=jnp.int32(0), hooks=fb.init_hook_states())
        if fb.context != window:  # the plain model sees the core steps of the same segments
            cut = lambda s: s._replace(x=s.x[:, window:window + h], gt=s.gt[:, window:window + h])
            run_pools, run_held = [cut(p) for p in pools], cut(held)
        else:
            run_pools, run_held = pools, held
        session = jax.jit(fb.session)
        if reed_on:  # REED's learner hook, as PEBBLE builds it, on the stand-in pre-training buffer
            from pbrl_jax.learners.hooks import LearnerContext

            hook = reed_lib.REED(LearnerContext(config=c, learner="sac", learned=True, rm=rm, pretrain_end=1))
            buf = replay_buffer(env, jax.random.fold_in(key_data, 2), args.num_envs, args.episode_length,
                                args.pretrain_steps)
            reed_train = jitted_reed_update(hook, buf, hp)
            heads, reed_losses = hook._init_heads(jax.random.fold_in(key_init, 2)), []
        t0 = time.time()
        for k, (pool, ks) in enumerate(zip(run_pools, jax.random.split(key_sessions, sessions), strict=True)):
            if reed_on and k % c.reed.train_interval == 0:
                reward, heads, loss, valid = reed_train(st.reward, heads, jax.random.fold_in(ks, 7), k == 0)
                st = st._replace(reward=reward)
                reed_losses.append((float(loss), float(valid)))
            st, m = session(st, pool, hp, ks, jnp.int32(k))
        if reed_on:
            extra = {**extra, "reed_loss_first": reed_losses[0][0], "reed_loss_last": reed_losses[-1][0],
                     "reed_valid_loss_first": reed_losses[0][1], "reed_valid_loss_last": reed_losses[-1][1]}
        jax.block_until_ready(st)
        out[name] = {**quality(rm, fb, st.reward, run_held, key_eval), "labels": int(st.labels_used),
                     "train_acc_noisy_labels": float(m["reward_acc"]), "wall_s": round(time.time() - t0, 1),
                     **{k: float(v) for k, v in m.items() if k.startswith(("rime_",))}, **extra}
        print(f"  {experiment} budget={budget} seed={seed} {name}: {out[name]}", flush=True)
    return out


def summarise(records: list[dict]) -> dict:
    names = records[0].keys()
    summary = {}
    for name in names:
        for metric in ("pair_acc_true", "step_corr"):
            v = np.array([r[name][metric] for r in records])
            summary[f"{name}_{metric}_mean"] = float(v.mean())
            summary[f"{name}_{metric}_std"] = float(v.std(ddof=1)) if len(v) > 1 else 0.0
    return summary


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", choices=["rime", "surf", "surf_schedule", "reed"], required=True)
    p.add_argument("--reward-update", type=int, default=50, help="surf_schedule: PEBBLE's epochs a session")
    p.add_argument("--surf-update", type=int, default=1000, help="surf_schedule: SURF's reward_update")
    p.add_argument("--env", default="arm_reach")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--budgets", type=int, nargs="+", default=None,
                   help="label budgets (default: rime 400; surf 100 200)")
    p.add_argument("--queries", type=int, default=40)
    p.add_argument("--eps-mistake", type=float, default=0.3)
    p.add_argument("--segment-length", type=int, default=25)
    p.add_argument("--episode-length", type=int, default=100)
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--pool", type=int, default=400, help="segments per session's pool")
    p.add_argument("--warm-start", action="store_true", help="rime: add RIME with its warm start")
    p.add_argument("--pretrain-steps", type=int, default=10_000,
                   help="random-policy transitions the warm start regresses on (PEBBLE's buffer at the "
                        "end of its default pre-training: 1,000 random + 9,000 pre-training steps)")
    p.add_argument("--warm-steps", type=int, default=0,
                   help="warm-start MSE steps (0: rime.warm_start_steps × PEBBLE's pre-training updates)")
    p.add_argument("--only", nargs="+", default=None, help="run only these variants (e.g. rime_warm)")
    p.add_argument("--out", default="")
    args = p.parse_args()
    budgets = args.budgets or {"rime": [400], "surf": [100, 200], "surf_schedule": [30],
                              "reed": [50, 100]}[args.experiment]
    result = {"experiment": args.experiment, "env": args.env, "device": jax.devices()[0].device_kind,
              "jax": jax.__version__, "command": " ".join(["python"] + sys.argv), "runs": {}}
    for budget in budgets:
        records = [run_seed(args, args.experiment, budget, s) for s in range(args.seeds)]
        result["runs"][str(budget)] = {"seeds": records, "summary": summarise(records)}
        print(json.dumps({budget: result["runs"][str(budget)]["summary"]}, indent=1), flush=True)
        if args.out:  # after every budget, so a long run leaves what it has measured
            os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
            write_json(args.out, result)


if __name__ == "__main__":
    main()
