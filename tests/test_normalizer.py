"""arjax.normalizer against a float64 NumPy reference (the moments of all batches seen so far) and against
brax's own running_statistics, which the issue of which one to keep compares it with."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arjax import normalizer

# The prior (mean 0, var 1) enters with a weight of 1e-4 samples: after n samples it moves the mean by
# mean * 1e-4 / n and the variance by at most (1 + var + mean^2) * 1e-4 / n, so 1e-5 relative holds for the
# mean from the first batch of 16 on, and the variance gets that bound (twice over) on top of float32's error.
PRIOR_TOL = 1e-5


def within(got, want, bound):
    """Elementwise |got - want| <= float32's error plus ``bound``."""
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    return bool(np.all(np.abs(got - want) <= PRIOR_TOL * np.abs(want) + bound))


def prior_shift(seen):
    return 2e-4 * (1 + seen.var(0) + seen.mean(0) ** 2) / len(seen)


def batches(seed=0, n=5, rows=16, dim=11):
    rng = np.random.default_rng(seed)
    return [rng.normal(loc=rng.normal(size=dim) * 3, scale=rng.uniform(0.1, 5, size=dim), size=(rows, dim))
            for _ in range(n)]


def test_running_moments_are_the_moments_of_everything_seen():
    data = batches()
    stats = normalizer.init(data[0].shape[1])
    update = jax.jit(normalizer.update)
    for k, b in enumerate(data):
        stats = update(stats, jnp.asarray(b, jnp.float32))
        seen = np.concatenate(data[:k + 1]).astype(np.float64)
        np.testing.assert_allclose(stats.mean, seen.mean(0), rtol=PRIOR_TOL, atol=PRIOR_TOL * 10)
        assert within(stats.var, seen.var(0), prior_shift(seen)), (k, np.asarray(stats.var) - seen.var(0))
    obs = data[0][:3]
    ref = np.clip((obs - seen.mean(0)) / np.sqrt(seen.var(0) + 1e-8), -5, 5)
    np.testing.assert_allclose(normalizer.normalize(stats, jnp.asarray(obs, jnp.float32), 5.0), ref, rtol=1e-4,
                               atol=1e-4)


def test_equals_brax_running_statistics():
    """Same mean and standard deviation as brax.training.acme.running_statistics after the same batches, and
    the same normalised observations where neither clips."""
    from brax.training.acme import running_statistics as rs
    data = batches(seed=1)
    ours, theirs = normalizer.init(data[0].shape[1]), rs.init_state(jax.ShapeDtypeStruct((11,), jnp.float32))
    for b in data:
        b = jnp.asarray(b, jnp.float32)
        ours, theirs = normalizer.update(ours, b), rs.update(theirs, b)
    np.testing.assert_allclose(ours.mean, theirs.mean, rtol=PRIOR_TOL, atol=PRIOR_TOL * 10)
    seen = np.concatenate(data)
    assert within(ours.var, np.square(theirs.std), prior_shift(seen))
    obs = jnp.asarray(data[2][:4], jnp.float32)
    np.testing.assert_allclose(normalizer.normalize(ours, obs, 1e6), rs.normalize(obs, theirs), rtol=1e-4,
                               atol=1e-4)


@pytest.mark.parametrize("rows", [1, 4096])
def test_a_single_row_batch_and_a_large_one(rows):
    (b,) = batches(seed=2, n=1, rows=rows)
    stats = normalizer.update(normalizer.init(11), jnp.asarray(b, jnp.float32))
    np.testing.assert_allclose(stats.mean, b.mean(0), rtol=1e-3 if rows == 1 else PRIOR_TOL, atol=1e-3)
    assert float(stats.count) == pytest.approx(rows + 1e-4)


def test_a_feature_that_never_varied_is_centred_not_scaled():
    """Humanoid's observation holds each body's mass, fixed while a policy trains. Such a feature is centred
    but not scaled (scikit-learn's StandardScaler's rule), so the evaluation's mass scaling moves it by its own
    change, as a float64 reference of the rule says, instead of clipping it; the features that varied are
    normalised as before, including one of small but real spread."""
    rng = np.random.default_rng(3)
    mass, tiny_spread = 4.75, 1e-3
    data = []
    for _ in range(4):
        b = rng.normal(size=(4096, 3)) * np.array([2.0, tiny_spread, 1.0]) + np.array([1.0, 0.0, 0.0])
        b[:, 2] = mass  # the fixed mass
        data.append(b)
    stats = normalizer.init(3)
    for b in data:
        stats = normalizer.update(stats, jnp.asarray(b, jnp.float32))
    seen, w = np.concatenate(data), 1e-4  # the prior: mean 0 and var 1 at a weight of 1e-4 samples
    n, mu = len(seen), seen.mean(0)
    m2 = w + n * seen.var(0) + mu ** 2 * w * n / (n + w)  # the data's and the prior's moments merged
    mean, var = mu * n / (n + w), m2 / (n + w)
    constant = m2 <= normalizer.CONSTANT_SPREAD * (1 + mean ** 2)
    assert constant.tolist() == [False, False, True] == np.asarray(normalizer.constant_features(stats)).tolist()
    obs = np.array([[0.5, 2e-3, mass * 1.05], [3.0, -1e-3, mass * 0.5]])
    scale = np.where(constant, 1.0, np.sqrt(var + 1e-8))
    ref = np.clip((obs - mean) / scale, -10, 10)
    got = np.asarray(normalizer.normalize(stats, jnp.asarray(obs, jnp.float32), 10.0))
    np.testing.assert_allclose(got, ref, rtol=1e-3, atol=1e-3)
    assert abs(got[0, 2] - 0.05 * mass) < 1e-3 and abs(got[1, 2] + 0.5 * mass) < 1e-3  # not clipped to +-10
    at_init = normalizer.init(3)  # before any data: the identity, as before
    np.testing.assert_allclose(normalizer.normalize(at_init, jnp.asarray(obs, jnp.float32), 10.0),
                               np.clip(obs, -10, 10), rtol=1e-6)
