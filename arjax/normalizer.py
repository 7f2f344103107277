"""Running mean/std of observations (parallel Welford update), applied at the networks' input."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class RunningStats(NamedTuple):
    mean: jnp.ndarray
    var: jnp.ndarray
    count: jnp.ndarray


def init(size: int) -> RunningStats:
    return RunningStats(mean=jnp.zeros(size), var=jnp.ones(size), count=jnp.asarray(1e-4))


def update(stats: RunningStats, batch) -> RunningStats:
    """Merge a batch (rows = samples) into the running moments (Chan et al.'s parallel formula)."""
    batch = batch.reshape(-1, stats.mean.shape[-1])
    n = batch.shape[0]
    b_mean = jnp.mean(batch, axis=0)
    b_var = jnp.var(batch, axis=0)
    total = stats.count + n
    delta = b_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.count + b_var * n + jnp.square(delta) * stats.count * n / total
    return RunningStats(mean=mean, var=m2 / total, count=total)


def normalize(stats: RunningStats, obs, clip: float, enabled: bool = True):
    if not enabled:
        return obs
    return jnp.clip((obs - stats.mean) / jnp.sqrt(stats.var + 1e-8), -clip, clip)
