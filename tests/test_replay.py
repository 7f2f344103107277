import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from arjax import replay


def rows(start, n):
    ids = jnp.arange(start, start + n, dtype=jnp.float32)
    return {"id": ids, "vec": jnp.stack([ids, -ids], axis=1)}


def test_wraparound_and_no_stale_rows():
    buf = replay.init({"id": jnp.zeros(()), "vec": jnp.zeros(2)}, capacity=10)
    insert = jax.jit(replay.insert)
    buf = insert(buf, rows(0, 4))
    assert int(buf.size) == 4 and int(buf.insert_at) == 4
    buf = insert(buf, rows(4, 4))
    buf = insert(buf, rows(8, 4))  # rows 8, 9 at the end, 10, 11 overwrite slots 0, 1
    assert int(buf.size) == 10 and int(buf.insert_at) == 2
    np.testing.assert_array_equal(buf.data["id"], [10, 11, 2, 3, 4, 5, 6, 7, 8, 9])
    np.testing.assert_array_equal(buf.data["vec"][:, 1], -np.asarray(buf.data["id"]))
    buf = insert(buf, rows(12, 10))  # a full lap: only the newest 10 remain
    assert sorted(np.asarray(buf.data["id"]).tolist()) == list(range(12, 22))


def test_sampling_only_from_filled_rows_and_uniform():
    buf = replay.init({"id": jnp.zeros(()), "vec": jnp.zeros(2)}, capacity=64)
    buf = replay.insert(buf, rows(0, 20))
    sample = jax.jit(replay.sample, static_argnums=2)
    ids = np.concatenate([np.asarray(sample(buf, k, 500)["id"]) for k in jax.random.split(jax.random.PRNGKey(0), 40)])
    assert ids.min() >= 0 and ids.max() <= 19  # never an empty slot
    counts = np.bincount(ids.astype(int), minlength=20)
    chi2 = stats.chisquare(counts)
    assert chi2.pvalue > 1e-3, chi2
    # The test can fail: a sampler biased towards the newest half is rejected.
    biased = np.concatenate([ids, np.repeat(np.arange(10, 20), 200)])
    assert stats.chisquare(np.bincount(biased.astype(int), minlength=20)).pvalue < 1e-6


def test_insert_cost_does_not_scale_with_capacity():
    """Insert touches n rows: the jaxpr has a scatter of n indices, no op over the whole capacity."""
    buf = replay.init({"x": jnp.zeros(3)}, capacity=100_000)
    jaxpr = jax.make_jaxpr(replay.insert)(buf, {"x": jnp.ones((8, 3))})
    text = str(jaxpr)
    assert "scatter" in text and "roll" not in text and "concatenate" not in text
