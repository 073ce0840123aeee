"""The methods table on one GPU: PEBBLE, SURF, RUNE, QPA and RIME × teachers {oracle, mistake}
× 4 seeds on ``arm_button_press`` (a manipulation task), one compile per method:

    pbrl sweep --config configs/methods_table_gpu.py \\
        --grid method=pebble,surf,rune,qpa,rime teacher=oracle,mistake --seeds 4 --out runs/methods_table

(``benchmarks/gpu_all.sh OUT --full 4`` and ``--full 5`` run it, a method per step.) Sizes as
``configs/arm_reach_pebble_gpu.py`` (32 envs per run, SAC 256 × 256, batch 512, reference-sized
ensemble), 512k env steps and 1,000 labels per seed in sessions of 50 (PEBBLE's Meta-World runs
take 1M steps and 10k labels: scale ``total_env_steps`` and ``feedback.budget`` for those). Each
method's preset (``pbrl_jax.methods.PRESETS``) is applied on top; QPA's window is one episode of
every env per session interval. ``--set env=arm_push`` for the other manipulation task."""

from pbrl_jax.config import default_config


def get_config():
    c = default_config("sac")
    c.env = "arm_button_press"
    c.num_seeds = 4
    c.num_envs = 32
    c.rollout_length = 10
    c.total_env_steps = 500_000  # rounded up to 32 chunks of 50 iterations = 512,000
    c.eval_every = 50
    c.num_eval_envs = 64
    c.sac.hidden = (256, 256)
    c.sac.batch_size = 512
    c.sac.utd = 4.0
    c.sac.buffer_capacity = 512_000  # the whole run: nothing is evicted
    c.reward_model.hidden = (256, 256, 256)
    c.reward_model.batch_size = 128
    c.reward_model.updates_per_session = 200
    c.feedback.budget = 1000
    c.feedback.queries_per_session = 50
    c.feedback.session_every = 40
    c.feedback.query_window = 400
    c.qpa.window = 400
    return c
