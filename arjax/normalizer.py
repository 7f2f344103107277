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


# A feature that never varied keeps only the prior's spread, var * count = 1e-4 * (1 + mean^2) (init's var 1
# at a weight of 1e-4 samples, then the data's mean); n samples of real spread sigma add n * sigma^2.
CONSTANT_SPREAD = 1e-3


def constant_features(stats: RunningStats):
    """Which features did not vary in the data seen: their spread is within ten times the prior's."""
    return stats.var * stats.count <= CONSTANT_SPREAD * (1.0 + jnp.square(stats.mean))


def normalize(stats: RunningStats, obs, clip: float, enabled: bool = True):
    """(obs - mean) / std, clipped. A feature that did not vary is centred but not scaled, as scikit-learn's
    StandardScaler does: Humanoid's observation holds each body's mass, fixed during training, and dividing
    its change under the evaluation's mass scaling by a ~1e-4 spread would clip it to +-clip, an input the
    policy never saw (docs/evaluation.md)."""
    if not enabled:
        return obs
    scale = jnp.where(constant_features(stats), 1.0, jnp.sqrt(stats.var + 1e-8))
    return jnp.clip((obs - stats.mean) / scale, -clip, clip)
