"""Fixed-capacity device buffers for PbRL: a ring pool of recent segments and the labelled
preference buffer. ``init``/``add`` pure functions over frozen pytrees; static shapes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class SegmentPool:
    """Ring buffer of the most recent trajectory segments.

    x ``[C, H, d]`` step features (obs ⊕ action); gt_reward ``[C, H]`` ground truth (for the
    teacher only); valid ``[C]``; ptr, count: int32 scalars.
    """

    x: jax.Array
    gt_reward: jax.Array
    valid: jax.Array
    ptr: jax.Array
    count: jax.Array

    @classmethod
    def create(cls, capacity: int, horizon: int, dim: int) -> SegmentPool:
        return cls(x=jnp.zeros((capacity, horizon, dim)), gt_reward=jnp.zeros((capacity, horizon)),
                   valid=jnp.zeros((capacity,), bool), ptr=jnp.zeros((), jnp.int32),
                   count=jnp.zeros((), jnp.int32))

    @property
    def capacity(self) -> int:
        return self.x.shape[0]

    def add(self, x: jax.Array, gt_reward: jax.Array, valid: jax.Array) -> SegmentPool:
        """Append K segments (``[K, H, d]``, ``[K, H]``, ``[K]``), overwriting the oldest."""
        k = x.shape[0]
        idx = (self.ptr + jnp.arange(k)) % self.capacity
        return self.replace(x=self.x.at[idx].set(x), gt_reward=self.gt_reward.at[idx].set(gt_reward),
                            valid=self.valid.at[idx].set(valid), ptr=(self.ptr + k) % self.capacity,
                            count=jnp.minimum(self.count + k, self.capacity))


@struct.dataclass
class PreferenceBuffer:
    """Labelled queries. pairs ``[P, 2, H, d]``, label ``[P]`` (P(σ¹ ≻ σ⁰)), mask ``[P]``
    (False for padding and for skipped queries); ``size`` = slots used so far.

    Capacity = label budget + queries per session, so a session's block of Q slots always fits at
    offset ``size`` and nothing is ever overwritten.
    """

    pairs: jax.Array
    label: jax.Array
    mask: jax.Array
    size: jax.Array

    @classmethod
    def create(cls, capacity: int, horizon: int, dim: int) -> PreferenceBuffer:
        return cls(pairs=jnp.zeros((capacity, 2, horizon, dim)), label=jnp.zeros((capacity,)),
                   mask=jnp.zeros((capacity,), bool), size=jnp.zeros((), jnp.int32))

    def add(self, pairs: jax.Array, label: jax.Array, mask: jax.Array, num_asked: jax.Array):
        """Write a block of Q queries at ``size``; the first ``num_asked`` of them were asked
        (``mask`` says which of those got a label); ``size`` advances by ``num_asked``."""
        start = (self.size, 0, 0, 0)
        return self.replace(
            pairs=jax.lax.dynamic_update_slice(self.pairs, pairs.astype(self.pairs.dtype), start),
            label=jax.lax.dynamic_update_slice(self.label, label.astype(self.label.dtype), start[:1]),
            mask=jax.lax.dynamic_update_slice(self.mask, mask, start[:1]),
            size=self.size + num_asked)
