"""RLIF on arm_reach, CPU-sized: 2 seeds × 16 envs, 60k env steps per seed, SAC 2 × 128 with 4
updates per env step, on the reward −1 at each intervention onset of a value-based expert
teacher (threshold 0.5 in the expert's Q units, 5 expert steps per intervention).

    pbrl train --config configs/arm_reach_rlif.py      # with the committed expert (below)
    pbrl expert --env arm_reach --out runs/arm_reach-expert        # or train your own expert:
    pbrl train --config configs/arm_reach_rlif.py --set intervention.expert=runs/arm_reach-expert/expert
    # random interventions instead (the value trigger off):
    pbrl train --config configs/arm_reach_rlif.py --set intervention.threshold=1e9 \
        intervention.random_prob=0.2
    # HG-DAgger on the same teacher:
    pbrl train --config configs/arm_reach_rlif.py --set learner=hgdagger

Traced fields (sweepable without a recompile): ``sac.*`` learning rates, τ, γ, initial temperature,
``intervention.threshold``, ``intervention.random_prob``, ``intervention.duration``."""

import os

from pbrl_jax.config import default_config

# The expert `pbrl expert --env arm_reach --checkpoints 4` trained on CPU (committed bundle).
EXPERT = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "benchmarks", "results",
                      "cpu_expert_arm_reach", "expert")


def get_config():
    config = default_config("rlif")
    config.intervention.expert = os.path.normpath(EXPERT)
    return config
