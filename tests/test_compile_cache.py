"""The persistent compilation cache: a second run of an unchanged program loads it from disk
(JAX's cache-hit events, no compile), and a changed static config never loads a stale one."""

import jax
import pytest
from conftest import tiny_config

import pbrl_jax
from pbrl_jax import compile_cache
from pbrl_jax.compile_cache import CacheEvents


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(compile_cache.ENV_VAR, str(tmp_path / "xla"))
    previous = jax.config.jax_compilation_cache_dir
    yield compile_cache.enable()
    monkeypatch.setenv(compile_cache.ENV_VAR, previous or "off")
    compile_cache.enable()


def _evaluate_compiles(config) -> CacheEvents:
    """Build ``config``'s program from scratch (a new program object, so new traces that JAX's
    in-memory caches have not seen; only the persistent cache can spare the compile) and
    compile its init and evaluation (a whole episode of env steps and policy calls)."""
    program = pbrl_jax.make_train(config)
    hp = pbrl_jax.hparams_from_config(config)
    with CacheEvents() as events:
        state = jax.jit(program.init)(jax.random.PRNGKey(0), hp)
        jax.block_until_ready(jax.jit(program.evaluate)(state, jax.random.PRNGKey(1)))
    return events


def test_second_run_loads_and_changed_config_compiles(cache_dir):
    assert cache_dir is not None and jax.config.jax_compilation_cache_dir == cache_dir
    config = tiny_config()
    first = _evaluate_compiles(config)
    assert first.misses >= 2 and first.hits == 0  # init and evaluate compiled, then written
    second = _evaluate_compiles(config)
    assert second.hits == first.misses and second.misses == 0  # loaded, nothing compiled
    changed = tiny_config()
    changed.num_eval_envs = 6  # a static field: another program
    third = _evaluate_compiles(changed)
    assert third.misses >= 1


def test_switches(monkeypatch, tmp_path):
    monkeypatch.setenv(compile_cache.ENV_VAR, "off")
    assert compile_cache.resolve_dir() is None
    monkeypatch.setenv(compile_cache.ENV_VAR, str(tmp_path))
    assert compile_cache.resolve_dir() == str(tmp_path)
    assert compile_cache.resolve_dir(enabled=False) is None
    monkeypatch.delenv(compile_cache.ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    user = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert compile_cache.resolve_dir() == str(tmp_path / "xdg" / "pbrl_jax" / "xla")
        jax.config.update("jax_compilation_cache_dir", "/somewhere/the/user/chose")
        assert compile_cache.resolve_dir() == "/somewhere/the/user/chose"  # JAX's own setting is kept
    finally:
        jax.config.update("jax_compilation_cache_dir", user)
