"""CPU seconds to lower, compile and run the tiny PrefPPO and tiny PEBBLE trains
(tests/conftest.py's configs) and an MJX arm task's 3-step rollout, under the XLA_FLAGS it runs
with (persistent caches off): how the suite's FAST_XLA_FLAGS were chosen.

    for f in "" --xla_cpu_use_fusion_emitters=false; do
      PBRL_JAX_CACHE_DIR=off XLA_FLAGS="--xla_backend_optimization_level=0 \
        --xla_llvm_disable_expensive_passes=true $f" python benchmarks/suite_time/xla_flags.py
    done
"""

import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_platforms", "cpu")

from conftest import tiny_config, tiny_pebble_config  # noqa: E402

import envs  # noqa: E402
import pbrl_jax  # noqa: E402
from pbrl_jax.config import hparams_from_config  # noqa: E402


def timed(fn, *args):
    c0 = time.process_time()
    lowered = jax.jit(fn).lower(*args)
    c1 = time.process_time()
    exe = lowered.compile()
    c2 = time.process_time()
    jax.block_until_ready(exe(*args))
    c3 = time.process_time()
    return {"lower_cpu_s": round(c1 - c0, 1), "compile_cpu_s": round(c2 - c1, 1),
            "run_cpu_s": round(c3 - c2, 1)}


def main():
    out = {"xla_flags": os.environ.get("XLA_FLAGS", ""), "jax": jax.__version__}
    for name, config in (("tiny_prefppo_train", tiny_config()), ("tiny_pebble_train", tiny_pebble_config())):
        program = pbrl_jax.make_train(config)
        out[name] = timed(program.train, jax.random.PRNGKey(0), hparams_from_config(config))
    env = envs.make("arm_push")

    def rollout(key):
        s = jax.vmap(env.reset)(jax.random.split(key, 2))
        def step(s, _):
            s = jax.vmap(env.step)(s, jnp.zeros((2, env.action_size)))
            return s, s.reward

        return jax.lax.scan(step, s, None, length=3)[1]

    out["arm_push_rollout"] = timed(rollout, jax.random.PRNGKey(0))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
