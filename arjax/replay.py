"""A device-resident ring buffer. Insert scatters num_envs rows at the write pointer and sample gathers
batch rows: both cost O(rows touched), never O(capacity) (brax's buffer rolls the whole array)."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class ReplayBuffer(NamedTuple):
    data: Any  # pytree of arrays with leading axis = capacity
    insert_at: jnp.ndarray  # next row to write
    size: jnp.ndarray  # filled rows (<= capacity)


def init(example_row: Any, capacity: int) -> ReplayBuffer:
    """``example_row`` is one transition (no leading axis); only its shapes and dtypes are used."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.result_type(x)), example_row)
    return ReplayBuffer(data=data, insert_at=jnp.asarray(0, jnp.int32), size=jnp.asarray(0, jnp.int32))


def capacity(buffer: ReplayBuffer) -> int:
    return jax.tree.leaves(buffer.data)[0].shape[0]


def insert(buffer: ReplayBuffer, rows: Any) -> ReplayBuffer:
    """Write a batch of rows (leading axis n <= capacity), wrapping around the end."""
    cap = capacity(buffer)
    n = jax.tree.leaves(rows)[0].shape[0]
    idx = (buffer.insert_at + jnp.arange(n)) % cap
    data = jax.tree.map(lambda d, r: d.at[idx].set(r.astype(d.dtype)), buffer.data, rows)
    return ReplayBuffer(data=data, insert_at=(buffer.insert_at + n) % cap,
                        size=jnp.minimum(buffer.size + n, cap))


def sample(buffer: ReplayBuffer, key, batch_size: int) -> Any:
    """Uniform with replacement over the filled rows. The buffer must hold at least one row."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)
