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
    ({"feedback__query_method": "kcenter"}, "feedback.query_method must be one of"),
    ({"reward_source": "gt"}, "reward_source must be one of"),
    ({"feedback__budget": 4000}, "sessions"),
    ({"rollout_length": 150}, "rollout_length (150) is longer than episode_length (100)"),
    ({"feedback__first_session": -1}, "feedback.first_session must be an integer ≥ 0"),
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


def test_cli_reports_bad_input_with_exit_code_2(capsys):
    assert main(["train", "--set", "feedback.budgte=1"]) == 2
    assert "did you mean feedback.budget" in capsys.readouterr().err
    assert main(["train", "--set", "env=nope"]) == 2
    assert "choose one of" in capsys.readouterr().err
    assert main(["train", "--teacher", "grumpy"]) == 2
    assert main(["train", "--config", "/no/such/file.py"]) == 2
