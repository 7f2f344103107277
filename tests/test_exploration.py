import jax
import jax.numpy as jnp
import numpy as np

from arjax import exploration
from arjax.networks import make_networks


def test_ou_matches_the_discretised_closed_form():
    """x' = (1 - theta dt) x + sigma sqrt(dt) e: stationary var sigma^2 dt / (1 - (1 - theta dt)^2),
    lag-1 autocorrelation 1 - theta dt."""
    theta, sigma, dt = 0.15, 0.2, 1e-2
    n_envs, steps = 4096, 3000
    rho = 1 - theta * dt
    var = sigma**2 * dt / (1 - rho**2)
    # Start from the stationary law so that 3000 steps suffice.
    x0 = jax.random.normal(jax.random.PRNGKey(0), (n_envs, 1)) * np.sqrt(var)

    def body(x, k):
        nx = exploration.ou_step(x, k, theta, sigma, dt)
        return nx, (nx[:, 0], x[:, 0])

    _, (xs, prev) = jax.jit(lambda x: jax.lax.scan(body, x, jax.random.split(jax.random.PRNGKey(1), steps)))(x0)
    xs, prev = np.asarray(xs), np.asarray(prev)
    assert abs(xs.var() / var - 1) < 0.05
    assert abs(xs.mean()) < 0.05 * np.sqrt(var)
    lag1 = np.mean(xs * prev) / np.mean(prev * prev)
    assert abs(lag1 - rho) < 2e-4


def test_ou_reset_on_done():
    x = jnp.ones((3, 2))
    out = exploration.ou_reset_done(x, jnp.array([True, False, True]))
    np.testing.assert_array_equal(out, [[0, 0], [1, 1], [0, 0]])


def _policy():
    nets = make_networks(5, 2, (16, 16), "tanh", False)
    params = nets.policy_init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (256, 5))
    return nets.policy_apply, params, obs


def test_param_noise_sigma_adapts_in_the_right_direction():
    apply, params, obs = _policy()
    # A huge perturbation moves the actions far more than the desired 0.2: sigma must shrink.
    big = exploration.param_noise_init(jax.random.PRNGKey(2), params, 5.0, groups=4)
    after = exploration.param_noise_adapt(big, apply, params, obs, 0.2, 1.01)
    assert float(after.distance) > 0.2 and np.isclose(float(after.sigma), 5.0 / 1.01)
    # Three periods at once move sigma by the factor cubed, and leave the draw alone.
    after = exploration.param_noise_adapt(big, apply, params, obs, 0.2, 1.01, times=3)
    assert np.isclose(float(after.sigma), 5.0 / 1.01 ** 3)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(after.draw), jax.tree.leaves(big.draw)))
    # A tiny one barely moves them: sigma must grow.
    small = exploration.param_noise_init(jax.random.PRNGKey(2), params, 1e-4, groups=4)
    after = exploration.param_noise_adapt(small, apply, params, obs, 0.2, 1.01)
    assert float(after.distance) < 0.2 and np.isclose(float(after.sigma), 1e-4 * 1.01)


def test_param_noise_groups_are_independent_and_scaled():
    _, params, _ = _policy()
    noise = exploration.param_noise_init(jax.random.PRNGKey(0), params, 0.3, groups=3)
    leaf = jax.tree.leaves(params)[1]  # a kernel
    noisy = jax.tree.leaves(exploration.perturbed_params(noise, params))[1]
    diffs = np.asarray(noisy - leaf[None])
    assert diffs.shape[0] == 3 and not np.allclose(diffs[0], diffs[1])
    assert abs(diffs.std() / 0.3 - 1) < 0.1


def test_perturbed_copies_follow_the_current_params():
    # The learner moves the params between draws; the acting copies must move with them (a snapshot
    # would act with a stale policy), and adapting must measure only the perturbation, not the drift.
    apply, params, obs = _policy()
    noise = exploration.param_noise_init(jax.random.PRNGKey(0), params, 0.05, groups=2)
    learned = jax.tree.map(lambda p: p + 0.5, params)  # far more drift than noise
    np.testing.assert_allclose(
        np.asarray(jax.tree.leaves(exploration.perturbed_params(noise, learned))[1]),
        np.asarray(jax.tree.leaves(learned)[1])[None] + 0.05 * np.asarray(jax.tree.leaves(noise.draw)[1]),
        rtol=1e-6, atol=1e-6)
    after_drift = exploration.param_noise_adapt(noise, apply, learned, obs, 0.2, 1.01)
    no_drift = exploration.param_noise_adapt(noise, apply, params, obs, 0.2, 1.01)
    # Reference distance computed by hand on the drifted params: perturbed copy vs clean, same draw.
    pert = exploration.perturbed_params(noise, learned)
    ref = np.sqrt(np.mean([(np.asarray(apply(jax.tree.map(lambda x: x[g], pert), obs))
                            - np.asarray(apply(learned, obs))) ** 2 for g in range(2)]))
    np.testing.assert_allclose(float(after_drift.distance), ref, rtol=1e-5)
    assert float(no_drift.distance) < 0.2  # a small sigma is "small" whether or not the params moved
    redrawn = exploration.param_noise_redraw(noise, jax.random.PRNGKey(4), params, 2)
    assert float(redrawn.sigma) == float(noise.sigma)
    assert not np.allclose(jax.tree.leaves(redrawn.draw)[1], jax.tree.leaves(noise.draw)[1])


def test_grouped_apply_uses_each_group_on_its_slice():
    apply, params, obs = _policy()
    pert = exploration.perturbed_params(exploration.param_noise_init(jax.random.PRNGKey(0), params, 0.5, 4), params)
    acts = exploration.grouped_apply(apply, pert, obs, 4)
    group2 = jax.tree.map(lambda x: x[2], pert)
    np.testing.assert_allclose(acts[128:192], apply(group2, obs[128:192]), rtol=1e-6)
