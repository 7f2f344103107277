"""robust.py against hand-written float64 NumPy references (the paper's criteria, Proposition 5's gradients)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arjax import robust

# JAX computes in float32; the references are float64, so tolerances are float32 rounding.
TOL = dict(rtol=2e-5, atol=2e-6)

B, S, K = 7, 4, 3  # batch, obs size, action size


def quadratic_q(W, c):
    """Q(s, a) = -|a - W s|^2 + c.s : a smooth critic whose action-gradient is known in closed form."""
    def q(obs, act):
        return -jnp.sum((act - obs @ W.T) ** 2, axis=-1) + obs @ c
    def q_np(obs, act):
        return -np.sum((act - obs @ W.T) ** 2, axis=-1) + obs @ c
    def dq_da_np(obs, act):
        return -2.0 * (act - obs @ W.T)
    return q, q_np, dq_da_np


@pytest.fixture
def problem():
    rng = np.random.default_rng(0)
    W = rng.normal(size=(K, S))
    c = rng.normal(size=S)
    obs = rng.normal(size=(B, S))
    next_obs = rng.normal(size=(B, S))
    a = np.tanh(rng.normal(size=(B, K)))
    abar = np.tanh(rng.normal(size=(B, K)))
    reward = rng.normal(size=B)
    discount = (rng.random(B) > 0.3).astype(np.float64)
    return W, c, obs, next_obs, a, abar, reward, discount


@pytest.mark.parametrize("alpha", [0.0, 0.1, 0.37, 1.0])
def test_critic_targets_match_numpy(problem, alpha):
    W, c, obs, next_obs, a, abar, reward, discount = problem
    q, q_np, _ = quadratic_q(W, c)
    gamma = 0.97
    pr = robust.critic_target("pr", alpha, gamma, reward, discount, q, next_obs, a, abar)
    nr = robust.critic_target("nr", alpha, gamma, reward, discount, q, next_obs, a, abar)
    pr_ref = reward + gamma * discount * ((1 - alpha) * q_np(next_obs, a) + alpha * q_np(next_obs, abar))
    nr_ref = reward + gamma * discount * q_np(next_obs, (1 - alpha) * a + alpha * abar)
    np.testing.assert_allclose(pr, pr_ref, **TOL)
    np.testing.assert_allclose(nr, nr_ref, **TOL)
    ddpg = robust.critic_target("baseline", alpha, gamma, reward, discount, q, next_obs, a)
    np.testing.assert_allclose(ddpg, reward + gamma * discount * q_np(next_obs, a), **TOL)


def test_pr_and_nr_targets_differ_for_nonlinear_q(problem):
    """Q is concave in a, so by Jensen Q(mix) >= mix of Q: the criteria must not coincide."""
    W, c, obs, next_obs, a, abar, reward, discount = problem
    q, _, _ = quadratic_q(W, c)
    pr = robust.next_value("pr", 0.3, q, next_obs, a, abar)
    nr = robust.next_value("nr", 0.3, q, next_obs, a, abar)
    assert np.all(nr >= pr - 1e-5) and np.max(nr - pr) > 1e-3


def linear_policy(theta, obs):
    return obs @ theta.T


@pytest.mark.parametrize("alpha", [0.0, 0.2, 0.9])
def test_actor_and_adversary_gradients(problem, alpha):
    W, c, obs, _, _, _, _, _ = problem
    q, _, dq_da = quadratic_q(W, c)
    rng = np.random.default_rng(1)
    theta, theta_bar = rng.normal(size=(K, S)) * 0.3, rng.normal(size=(K, S)) * 0.3
    a, abar = obs @ theta.T, obs @ theta_bar.T

    def grad_ref(dq, scale):
        # d/dtheta mean_b scale * Q(s_b, theta s_b) = scale * mean_b dQ/da(s_b) s_b^T
        return scale * np.einsum("bk,bs->ks", dq, obs) / B

    ddpg = grad_ref(dq_da(obs, a), 1.0)
    g_pr_actor = jax.grad(lambda t: robust.actor_objective("pr", alpha, q, obs, linear_policy(t, obs)))(theta)
    np.testing.assert_allclose(g_pr_actor, (1 - alpha) * ddpg, **TOL)
    g_ddpg = jax.grad(lambda t: robust.actor_objective("baseline", alpha, q, obs, linear_policy(t, obs)))(theta)
    np.testing.assert_allclose(g_ddpg, ddpg, **TOL)

    g_pr_adv = jax.grad(lambda t: robust.adversary_objective("pr", alpha, q, obs, linear_policy(t, obs)))(theta_bar)
    np.testing.assert_allclose(g_pr_adv, grad_ref(dq_da(obs, abar), alpha), **TOL)

    mix = (1 - alpha) * a + alpha * abar
    g_nr_actor = jax.grad(lambda t: robust.actor_objective("nr", alpha, q, obs, linear_policy(t, obs), abar))(theta)
    np.testing.assert_allclose(g_nr_actor, grad_ref(dq_da(obs, mix), 1 - alpha), **TOL)
    g_nr_adv = jax.grad(lambda t: robust.adversary_objective("nr", alpha, q, obs, linear_policy(t, obs), a))(theta_bar)
    np.testing.assert_allclose(g_nr_adv, grad_ref(dq_da(obs, mix), alpha), **TOL)


def test_nr_actor_gradient_does_not_leak_into_adversary(problem):
    W, c, obs, _, _, _, _, _ = problem
    q, _, _ = quadratic_q(W, c)
    theta = np.ones((K, S)) * 0.1
    g = jax.grad(lambda tb: robust.actor_objective("nr", 0.3, q, obs, linear_policy(theta, obs),
                                                   linear_policy(tb, obs)))(np.ones((K, S)))
    assert np.all(g == 0.0)


def test_joint_action():
    a = jnp.array([[0.5, -0.5], [0.1, 0.2], [1.0, 1.0]])
    abar = jnp.array([[-1.0, 1.0], [0.3, 0.4], [-1.0, -1.0]])
    coin = jnp.array([True, False, True])
    np.testing.assert_allclose(robust.joint_action("pr", 0.2, a, abar, coin), np.where(coin[:, None], abar, a))
    np.testing.assert_allclose(robust.joint_action("nr", 0.2, a, abar), 0.8 * np.asarray(a) + 0.2 * np.asarray(abar))
    np.testing.assert_allclose(robust.joint_action("baseline", 0.2, a, abar, coin), a)


def test_pr_coin_frequency_and_alpha_zero():
    coins = robust.pr_coin(jax.random.PRNGKey(0), 0.1, (200_000,))
    assert abs(float(jnp.mean(coins)) - 0.1) < 0.003  # ~4.5 binomial std
    assert not bool(jnp.any(robust.pr_coin(jax.random.PRNGKey(1), 0.0, (200_000,))))


@pytest.mark.parametrize("alpha", [0.0, 0.3])
def test_either_criterion_computes_each_members_own_criterion_under_vmap(problem, alpha):
    """Either(pr) as one vmapped program of a PR member and an NR member: each member's targets, objective
    gradients and executed actions are those of its criterion, against the float64 references above."""
    W, c, obs, next_obs, a, abar, reward, discount = problem
    q, q_np, dq_da = quadratic_q(W, c)
    gamma = 0.97
    pr_flags = jnp.array([True, False])
    targets = jax.vmap(lambda pr: robust.critic_target(robust.Either(pr), alpha, gamma, reward, discount, q,
                                                       next_obs, a, abar))(pr_flags)
    mix = (1 - alpha) * a + alpha * abar
    np.testing.assert_allclose(targets[0], reward + gamma * discount * ((1 - alpha) * q_np(next_obs, a)
                                                                       + alpha * q_np(next_obs, abar)), **TOL)
    np.testing.assert_allclose(targets[1], reward + gamma * discount * q_np(next_obs, mix), **TOL)

    rng = np.random.default_rng(1)
    theta, theta_bar = rng.normal(size=(K, S)) * 0.3, rng.normal(size=(K, S)) * 0.3
    pa, pabar = obs @ theta.T, obs @ theta_bar.T
    pmix = (1 - alpha) * pa + alpha * pabar
    grad_ref = lambda dq, scale: scale * np.einsum("bk,bs->ks", dq, obs) / B
    g_actor = jax.vmap(lambda pr: jax.grad(lambda t: robust.actor_objective(
        robust.Either(pr), alpha, q, obs, linear_policy(t, obs), pabar))(theta))(pr_flags)
    g_adversary = jax.vmap(lambda pr: jax.grad(lambda t: robust.adversary_objective(
        robust.Either(pr), alpha, q, obs, linear_policy(t, obs), pa))(theta_bar))(pr_flags)
    np.testing.assert_allclose(g_actor[0], grad_ref(dq_da(obs, pa), 1 - alpha), **TOL)
    np.testing.assert_allclose(g_actor[1], grad_ref(dq_da(obs, pmix), 1 - alpha), **TOL)
    np.testing.assert_allclose(g_adversary[0], grad_ref(dq_da(obs, pabar), alpha), **TOL)
    np.testing.assert_allclose(g_adversary[1], grad_ref(dq_da(obs, pmix), alpha), **TOL)

    coin = jnp.arange(B) % 2 == 0
    joint = jax.vmap(lambda pr: robust.joint_action(robust.Either(pr), alpha, a, abar, coin))(pr_flags)
    np.testing.assert_array_equal(joint[0], np.where(coin[:, None], abar, a).astype(np.float32))
    np.testing.assert_allclose(joint[1], mix, **TOL)


def test_either_criterion_matches_the_named_ones_for_twin_and_categorical_critics(problem):
    W, c, obs, next_obs, a, abar, reward, discount = problem
    q, _, _ = quadratic_q(W, c)
    twin = lambda o, x: jnp.stack([q(o, x), 0.5 * q(o, x) + 1.0])
    support = jnp.linspace(-20.0, 20.0, 11)
    logits = lambda o, x: jnp.stack([jnp.sin(q(o, x) + k) for k in range(11)], axis=-1)
    dist = lambda o, x: jax.nn.softmax(logits(o, x), axis=-1)
    for pr, name in ((True, "pr"), (False, "nr")):
        kind = robust.Either(jnp.asarray(pr))
        np.testing.assert_allclose(
            robust.critic_target(kind, 0.3, 0.9, reward, discount, twin, next_obs, a, abar, twin=True),
            robust.critic_target(name, 0.3, 0.9, reward, discount, twin, next_obs, a, abar, twin=True), **TOL)
        np.testing.assert_allclose(
            robust.distributional_critic_target(kind, 0.3, 0.9, reward, discount, dist, support, next_obs, a, abar),
            robust.distributional_critic_target(name, 0.3, 0.9, reward, discount, dist, support, next_obs, a, abar),
            **TOL)
