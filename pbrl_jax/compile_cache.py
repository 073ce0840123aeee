"""Persistent compilation cache: JAX's own, on by default at pbrl_jax's entry points.

A second ``pbrl train`` / ``pbrl sweep`` of an unchanged program loads its XLA executables from
disk instead of compiling them (on 2 CPU cores compiling is most of a short run). JAX keys each
entry by the lowered program (HLO, so every static config field and shape), the compile options,
the backend and the jax/jaxlib versions, so a changed config never loads a stale program.

Where the cache lives, first match wins:

1. ``PBRL_JAX_CACHE_DIR``: a directory, or ``off`` / ``0`` / ``""`` to disable it;
2. JAX's own ``JAX_COMPILATION_CACHE_DIR`` (or ``jax_compilation_cache_dir`` set by the user),
   which is left as it is;
3. ``$XDG_CACHE_HOME/pbrl_jax/xla`` (default ``~/.cache/pbrl_jax/xla``).

``pbrl ... --no-compile-cache`` and ``pbrl_jax.train(..., compile_cache=False)`` turn it off for
one run. ``CacheEvents`` counts hits and misses (JAX's monitoring events), which is how the tests
prove that a second run compiles nothing.
"""

from __future__ import annotations

import os
import threading

import jax

ENV_VAR = "PBRL_JAX_CACHE_DIR"
_OFF = ("", "0", "off", "false", "no")
MIN_COMPILE_TIME_S = 0.5  # programs that compile faster than this are not worth a disk entry


def default_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "pbrl_jax", "xla")


def resolve_dir(enabled: bool = True) -> str | None:
    """The cache directory the rules above give (None: disabled)."""
    if not enabled:
        return None
    if ENV_VAR in os.environ:
        value = os.environ[ENV_VAR].strip()
        return None if value.lower() in _OFF else os.path.expanduser(value)
    user = jax.config.jax_compilation_cache_dir
    return user or default_dir()


def enable(enabled: bool = True) -> str | None:
    """Point JAX's persistent cache at ``resolve_dir(enabled)``; returns the directory in use
    (None when disabled). Safe to call again: it re-initialises JAX's cache only on a change."""
    from jax.experimental.compilation_cache import compilation_cache as cc

    path = resolve_dir(enabled)
    if path == (jax.config.jax_compilation_cache_dir or None):
        return path
    if path is not None:
        os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    if path is not None:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    cc.reset_cache()  # JAX reads the setting once; make a change take effect
    return path


class CacheEvents:
    """Counts JAX's persistent-cache events while registered (process-wide):
    ``hits`` (executables loaded from disk) and ``misses`` (compiled, then written)."""

    _lock = threading.Lock()
    _active: list[CacheEvents] = []
    _registered = False

    def __init__(self):
        self.hits = 0
        self.misses = 0

    @classmethod
    def _listener(cls, event: str, **kwargs) -> None:
        for c in cls._active:
            if event == "/jax/compilation_cache/cache_hits":
                c.hits += 1
            elif event == "/jax/compilation_cache/cache_misses":
                c.misses += 1

    def __enter__(self) -> CacheEvents:
        with self._lock:
            if not CacheEvents._registered:
                jax.monitoring.register_event_listener(CacheEvents._listener)
                CacheEvents._registered = True
            CacheEvents._active.append(self)
        return self

    def __exit__(self, *exc) -> None:
        with self._lock:
            CacheEvents._active.remove(self)
