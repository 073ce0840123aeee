"""Bad input gets a clear error before anything is traced."""

import time

import pytest

import envs  # noqa: F401  (imported once here: the timing below is of validation alone)
import pbrl_jax
from pbrl_jax.cli import main
from pbrl_jax.config import ConfigError, apply_overrides, validate


def bad(**changes):
    c = pbrl_jax.default_config()
    for key, value in changes.items():
        parent = c
        parts = key.split("__")
        for p in parts[:-1]:
            parent = parent[p]
        parent[parts[-1]] = value
    return c


@pytest.mark.parametrize("changes, needle", [
    ({"env": "arm_reech"}, "env 'arm_reech' is not registered; choose one of"),
    ({"feedback__budget": 10}, "feedback.budget (10) is smaller than feedback.queries_per_session"),
    ({"feedback__segment_length": 200, "rollout_length": 250}, "longer than episode_length"),
    ({"num_envs": 0}, "num_envs must be a positive number"),
    ({"rollout_length": -5}, "rollout_length must be a positive number"),
    ({"reward_model__ensemble_size": 0}, "reward_model.ensemble_size must be a positive"),
    ({"teacher__eps_mistake": 1.5}, "teacher.eps_mistake must be in [0, 1]"),
    ({"feedback__query_method": "kmeans"}, "feedback.query_method must be one of"),
    ({"reward_model__ensemble_size": 1}, "'disagreement' needs reward_model.ensemble_size ≥ 2"),
    ({"reward_source": "gt"}, "reward_source must be one of"),
    ({"feedback__budget": 4000}, "sessions"),
    ({"rollout_length": 150}, "rollout_length (150) is longer than episode_length (100)"),
    ({"feedback__first_session": -1}, "feedback.first_session must be an integer ≥ 0"),
    ({"reward_model__fit": "adam"}, "reward_model.fit must be one of ('epochs', 'steps', 'iterations')"),
    ({"reward_model__max_epochs": 0}, "reward_model.max_epochs must be a positive number"),
    ({"reward_model__stop_accuracy": 1.2}, "reward_model.stop_accuracy must be in [0, 1]"),
    ({"reward_model__std_floor": 0.0}, "reward_model.std_floor must be a positive number"),
    ({"reward_model__input_clip": -1.0}, "reward_model.input_clip must be a positive number"),
    ({"reward_model__renormalize": "never"}, "reward_model.renormalize must be one of ('refit', 'preserve'"),
    ({"feedback__source": "human"}, "feedback.source must be one of ('scripted',"),
    ({"reward_model__fit_hooks": ("nope",)}, "reward_model.fit_hooks names unknown hooks ('nope',)"),
])
def test_bad_config_is_rejected_fast(changes, needle):
    t = time.time()
    with pytest.raises(ConfigError) as e:
        pbrl_jax.make_train(bad(**changes))
    assert needle in str(e.value)
    assert time.time() - t < 1.0  # nothing was traced or compiled


def test_all_problems_are_listed_at_once():
    with pytest.raises(ConfigError) as e:
        validate(bad(num_envs=0, num_seeds=-1, teacher__gamma=2.0))
    msg = str(e.value)
    assert "num_envs" in msg and "num_seeds" in msg and "teacher.gamma" in msg


def test_unknown_override_key_suggests_the_right_one():
    with pytest.raises(ConfigError, match="did you mean feedback.budget"):
        apply_overrides(pbrl_jax.default_config(), ["feedback.budgte=100"])
    with pytest.raises(ConfigError, match="expects int"):
        apply_overrides(pbrl_jax.default_config(), ["num_envs=lots"])
    c = apply_overrides(pbrl_jax.default_config(), ["ppo.learning_rate=1e-3", "teacher.beta=inf",
                                                    "ppo.hidden=(32,32)", "env=point_mass"])
    assert c.ppo.learning_rate == 1e-3 and c.teacher.beta == float("inf")
    assert c.ppo.hidden == (32, 32) and c.env == "point_mass"
    # booleans as Python writes them or as YAML/Hydra do; nothing else passes for one
    c = apply_overrides(pbrl_jax.default_config(), ["surf.enabled=true", "crop.enabled=True"])
    assert c.surf.enabled is True and c.crop.enabled is True
    assert apply_overrides(c, ["surf.enabled=FALSE"]).surf.enabled is False
    with pytest.raises(ConfigError, match="surf.enabled expects bool, got 'yes'"):
        apply_overrides(c, ["surf.enabled=yes"])
    with pytest.raises(ConfigError, match="num_envs expects int, got 'true'"):
        apply_overrides(c, ["num_envs=true"])


def test_cli_reports_bad_input_with_exit_code_2(capsys):
    assert main(["train", "--set", "feedback.budgte=1"]) == 2
    assert "did you mean feedback.budget" in capsys.readouterr().err
    assert main(["train", "--set", "env=nope"]) == 2
    assert "choose one of" in capsys.readouterr().err
    assert main(["train", "--teacher", "grumpy"]) == 2
    assert main(["train", "--config", "/no/such/file.py"]) == 2


def changed(learner, **changes):
    """``default_config(learner)`` with ``changes`` (``a__b`` = field ``a.b``) set as a config
    file would: on an unlocked dict, so unknown keys and wrong types get through to validate."""
    d = pbrl_jax.default_config(learner).to_dict()
    for key, value in changes.items():
        node, parts = d, key.split("__")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    import ml_collections

    return ml_collections.ConfigDict(d)


# (learner, changes, what the message must say) — each names the field at fault
BAD = [
    ("ppo", {"feedback__budgte": 100},
     "unknown config key 'feedback.budgte' for learner 'ppo'; did you mean 'feedback.budget'"),
    ("ppo", {"sac": {"utd": 4.0}}, "unknown config key 'sac.utd' for learner 'ppo'"),
    ("sac", {"ppo": {"epochs": 4}}, "unknown config key 'ppo.epochs' for learner 'sac'"),
    ("sac", {"sac__actr_lr": 1e-3}, "did you mean 'sac.actor_lr'"),
    ("ppo", {"num_envs": "64"}, "num_envs must be an integer, got str '64'"),
    ("ppo", {"num_envs": 8.0}, "num_envs must be an integer, got float 8.0"),
    ("ppo", {"ppo__learning_rate": "fast"}, "ppo.learning_rate must be a number, got str"),
    ("ppo", {"ppo__hidden": (64, 0)}, "ppo.hidden must be a non-empty tuple of positive integers"),
    ("sac", {"sac__hidden": ()}, "sac.hidden must be a non-empty tuple of positive integers"),
    ("sac", {"pebble__reset_critic": 1}, "pebble.reset_critic must be a bool, got int 1"),
    ("ppo", {"num_seeds": 0}, "num_seeds must be a positive number"),
    ("ppo", {"eval_every": -1}, "eval_every must be a positive number"),
    ("ppo", {"ppo__learning_rate": float("nan")}, "ppo.learning_rate must be a finite number, got nan"),
    ("ppo", {"ppo__learning_rate": float("inf")}, "ppo.learning_rate must be a finite number, got inf"),
    ("sac", {"reward_model__learning_rate": 1e999},
     "reward_model.learning_rate must be a finite number, got inf"),
    ("ppo", {"reward_model__learning_rate": 0.0}, "reward_model.learning_rate must be a positive number"),
    ("ppo", {"ppo__max_grad_norm": 0.0}, "ppo.max_grad_norm must be a positive number"),
    ("ppo", {"ppo__reward_scale": 0.0}, "ppo.reward_scale must be a positive number"),
    ("ppo", {"ppo__gamma": 1.5}, "ppo.gamma must be in [0, 1]"),
    ("ppo", {"ppo__gae_lambda": -0.1}, "ppo.gae_lambda must be in [0, 1]"),
    ("ppo", {"ppo__value_coef": -1.0}, "ppo.value_coef must be ≥ 0"),
    ("sac", {"sac__tau": 1.5}, "sac.tau must be in [0, 1]"),
    ("sac", {"sac__gamma": 2.0}, "sac.gamma must be in [0, 1]"),
    ("sac", {"teacher__eps_mistake": -0.1}, "teacher.eps_mistake must be in [0, 1]"),
    ("ppo", {"teacher__eps_skip": -0.5}, "teacher.eps_skip must be ≥ 0"),
    ("sac", {"teacher__beta": float("nan")}, "teacher.beta must be a number"),
    ("sac", {"pebble__random_steps": 10.5}, "pebble.random_steps must be an integer, got float 10.5"),
    ("sac", {"sac__activation": "swish"}, "sac.activation must be one of"),
    ("ppo", {"on_nan": "ignore"}, "on_nan must be one of ('stop_run', 'stop_sweep')"),
    ("ppo", {"checkpoint_every": -1}, "checkpoint_every must be an integer ≥ 0"),
    ("sac", {"keep_checkpoints": 0}, "keep_checkpoints must be a positive number"),
    ("ppo", {"feedback__pool_capacity": 50},
     "feedback.pool_capacity (50) holds fewer segments than one session"),
    ("ppo", {"feedback__segments_per_iter": 2000, "feedback__pool_capacity": 1024},
     "feedback.segments_per_iter (2000) is larger than feedback.pool_capacity (1024)"),
    ("ppo", {"ppo__num_minibatches": 7}, "must be divisible by ppo.num_minibatches (7)"),
    ("ppo", {"feedback__segment_length": 60},
     "feedback.segment_length (60) is longer than rollout_length (50)"),
    ("sac", {"feedback__segment_length": 150},
     "feedback.segment_length (150) is longer than episode_length (100)"),
    ("sac", {"sac__buffer_capacity": 1600},
     "sac.buffer_capacity (1600) holds 100 steps per env, fewer than feedback.query_window (500)"),
    ("sac", {"feedback__query_window": 20}, "feedback.query_window (20) is shorter than one segment"),
    ("sac", {"num_envs": 1, "feedback__query_window": 30, "feedback__segment_length": 25},
     "the query window holds 6 distinct segments"),
    ("sac", {"sac__utd": 0.01}, "rounds to 0 gradient updates per iteration"),
    ("sac", {"sac__log_std_min": 3.0}, "sac.log_std_min (3.0) must be smaller than sac.log_std_max (2.0)"),
    ("sac", {"pebble__knn_k": 2000}, "pebble.knn_k (2000) must be smaller than pebble.knn_samples (1024)"),
    ("sac", {"pebble__pretrain_steps": 200_000}, "is not shorter than the run (total_env_steps = 100000)"),
    ("sac", {"feedback__budget": 40_000}, "the label budget needs 1000 sessions"),
    ("ppo", {"feedback__budget": 30},
     "feedback.budget (30) is smaller than feedback.queries_per_session (40)"),
    # issue 11: staggered episodes, PrefPPO pre-training, PEBBLE's schedule
    ("ppo", {"stagger_episodes": 1}, "stagger_episodes must be a bool, got int 1"),
    ("sac", {"stagger_episodes": "yes"}, "stagger_episodes must be a bool, got str 'yes'"),
    ("ppo", {"prefppo__pretrain_steps": -1}, "prefppo.pretrain_steps must be an integer ≥ 0"),
    ("ppo", {"prefppo__pretrain_steps": 100.0}, "prefppo.pretrain_steps must be an integer, got float"),
    ("ppo", {"prefppo__pretrain_steps": 700_000},
     "prefppo.pretrain_steps (700000) takes 219 iterations, not fewer than the run's 200"),
    ("ppo", {"feedback__session_every": 22}, "the label budget needs 10 sessions, the last at iteration 208"),
    ("ppo", {"prefppo__knn_k": 0}, "prefppo.knn_k must be a positive number"),
    ("ppo", {"prefppo__knn_samples": 0}, "prefppo.knn_samples must be a positive number"),
    ("ppo", {"prefppo__knn_k": 1024}, "prefppo.knn_k (1024) must be smaller than prefppo.knn_samples (1024)"),
    ("ppo", {"prefppo__entropy_scale": -1.0}, "prefppo.entropy_scale must be ≥ 0"),
    ("ppo", {"prefppo__reset_value": 1}, "prefppo.reset_value must be a bool, got int 1"),
    ("ppo", {"prefppo__ground_truth_pretrain": "no"}, "prefppo.ground_truth_pretrain must be a bool"),
    ("sac", {"prefppo": {"pretrain_steps": 0}},
     "unknown config key 'prefppo.pretrain_steps' for learner 'sac'"),
    ("sac", {"sac__target_update_every": 0}, "sac.target_update_every must be a positive number"),
    ("sac", {"sac__target_update_every": 2.0}, "sac.target_update_every must be an integer, got float 2.0"),
    ("sac", {"pebble__reset_update": -1}, "pebble.reset_update must be an integer ≥ 0"),
    ("sac", {"pebble__ground_truth_pretrain": 0}, "pebble.ground_truth_pretrain must be a bool, got int 0"),
    ("sac", {"reward_model__min_epochs": 60},
     "reward_model.min_epochs (60) exceeds reward_model.max_epochs (50)"),
    ("sac", {"rime__lr_warmup_passes": -1.0}, "rime.lr_warmup_passes must be ≥ 0"),
]


@pytest.mark.parametrize("learner, changes, needle", BAD, ids=[f"{b[0]}-{i}" for i, b in enumerate(BAD)])
def test_bad_configs_name_the_field_without_compiling(learner, changes, needle):
    config = changed(learner, **changes)
    t = time.time()
    with pytest.raises(ConfigError) as e:
        validate(config)
    assert time.time() - t < 1.0  # no tracing, no compile
    assert needle in str(e.value), str(e.value)


def test_relations_are_checked_alongside_basic_problems():
    """A bad size elsewhere does not hide a relation between fields that are fine."""
    with pytest.raises(ConfigError) as e:
        validate(changed("ppo", num_seeds=0, feedback__segment_length=60, ppo__hidden=(0,)))
    msg = str(e.value)
    assert "num_seeds" in msg and "ppo.hidden" in msg and "segment_length (60) is longer" in msg
    # a missing key (a config built from scratch) is named
    c = pbrl_jax.default_config()
    del c.feedback["query_method"]
    with pytest.raises(ConfigError, match="config key 'feedback.query_method' is missing"):
        validate(c)


def test_a_config_written_before_a_field_existed_loads_with_its_default():
    """``config_from_dict`` of a run's saved config that lacks fields added since (here RIME's
    warm-up and the fit's minimum epochs): they take their defaults, the rest is kept."""
    from pbrl_jax.config import config_from_dict, hparams_from_config

    d = pbrl_jax.methods.apply(pbrl_jax.default_config("sac"), "rime").to_dict()
    del d["rime"]["lr_warmup_passes"], d["reward_model"]["min_epochs"]
    d["rime"]["alpha"], d["sac"]["hidden"] = 0.7, [32, 32]  # as JSON writes it: a list
    c = config_from_dict(d)
    assert c.rime.lr_warmup_passes == 0.0 and c.reward_model.min_epochs == 0  # the defaults
    assert c.rime.alpha == 0.7 and c.sac.hidden == (32, 32) and c.reward_model.max_epochs == 10
    validate(c)
    assert float(hparams_from_config(c).extra["rime"].lr_warmup_passes) == 0.0


def test_every_shipped_config_validates():
    import glob
    import os

    from pbrl_jax.cli import load_module

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    paths = sorted(glob.glob(os.path.join(root, "configs", "*.py"))
                   + glob.glob(os.path.join(root, "configs", "*", "*.py")))
    assert any("/dmc/" in p for p in paths) and any("/methods/" in p for p in paths)
    for path in paths:
        config = load_module(path).get_config()
        if "arms" in config:  # a `pbrl compare` spec: its own checks, then every run config it makes
            _validate_comparison_spec(config, root)
        else:
            validate(config)


def _validate_comparison_spec(spec, root):
    """A comparison spec (``compare.py``) passes ``check_spec``, and its expert config and every
    arm's run config on every task validate. An intervention arm needs an existing bundle path:
    the spec's graded expert where its expert run is given, else the committed CPU expert (only
    the path is checked here)."""
    import os

    from pbrl_jax.compare import arms as compare_arms
    from pbrl_jax.compare import run as compare

    compare.check_spec(spec)
    validate(spec.expert)
    fallback = os.path.join(root, "benchmarks", "results", "cpu_expert_arm_reach", "expert")
    for task in spec.tasks:
        bundles = ([g["path"] for g in compare.graded_experts(spec.experts[task], spec.qualities)]
                   if spec.experts[task] else [fallback])
        for arm in spec.arms.values():
            for bundle in bundles if arm.base == "rlif" else [None]:
                validate(compare_arms.arm_config(spec, arm, task, bundle))
