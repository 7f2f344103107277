"""The paper's tabular results, checked against brute force and closed forms."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arjax import tabular


def policy_value_np(P, r, gamma, policy):
    """Independent float64 NumPy policy evaluation."""
    r_pi = (policy * r).sum(1)
    P_pi = np.einsum("sa,sat->st", policy, P)
    return np.linalg.solve(np.eye(len(r_pi)) - gamma * P_pi, r_pi)


def deterministic_policies(S, A):
    for choice in itertools.product(range(A), repeat=S):
        yield np.eye(A)[list(choice)]


def tiny_mdps(n, seed=0):
    for i in range(n):
        S, A = [(2, 2), (3, 2), (2, 3), (3, 3)][i % 4]
        yield tabular.random_mdp(jax.random.PRNGKey(seed + i), S, A)


@pytest.mark.parametrize("alpha", [0.0, 0.1, 0.4, 1.0])
def test_proposition_1_maxmin_equals_minmax_equals_value_iteration(alpha):
    gamma = 0.9
    for P, r in tiny_mdps(8):
        S, A = r.shape
        pols = list(deterministic_policies(S, A))
        table = np.array([[policy_value_np(P, r, gamma, (1 - alpha) * pi + alpha * nu) for nu in pols] for pi in pols])
        # Elementwise (per start state) max-min and min-max over deterministic pairs.
        maxmin = table.min(axis=1).max(axis=0)
        minmax = table.max(axis=0).min(axis=0)
        v = tabular.pr_value_iteration(P, r, gamma, alpha)
        np.testing.assert_allclose(v, maxmin, atol=1e-8)
        np.testing.assert_allclose(v, minmax, atol=1e-8)


def test_section_3_1_pr_value_equals_robust_mdp_value():
    """max over agents of min over the model class (1-a)P + aP^pi, (1-a)r + a r^pi (deterministic pi)."""
    gamma, alpha = 0.85, 0.3
    for P, r in tiny_mdps(6, seed=100):
        S, A = r.shape
        pols = list(deterministic_policies(S, A))
        best = None
        for agent in pols:
            worst = None
            for nature in pols:
                P_model = (1 - alpha) * P + alpha * np.einsum("sb,sbt->st", nature, P)[:, None, :]
                r_model = (1 - alpha) * r + alpha * (nature * r).sum(1, keepdims=True)
                v = policy_value_np(P_model, r_model, gamma, agent)
                worst = v if worst is None else np.minimum(worst, v)
            best = worst if best is None else np.maximum(best, worst)
        np.testing.assert_allclose(tabular.pr_value_iteration(P, r, gamma, alpha), best, atol=1e-8)


@pytest.mark.parametrize("gamma,alpha,eta", [(0.9, 0.1, 1.0), (0.9, 0.3, 0.5), (0.7, 0.2, 0.2), (0.95, 0.5, 0.8)])
def test_theorem_2_contraction_and_lemma_3_monotonicity(gamma, alpha, eta):
    """On 200 random MDPs: |v_k - v*| <= (1 - eta + gamma eta)|v_{k-1} - v*| + 1e-9 and v* <= v_{k+1} <= v_k."""
    rate = 1 - eta + gamma * eta
    keys = jax.random.split(jax.random.PRNGKey(7), 200)
    for i, key in enumerate(keys):
        # five shapes, not all fifteen (S, A) pairs: each shape compiles the solvers anew
        S, A = [(3, 2), (4, 3), (5, 4), (6, 2), (7, 3)][i % 5]
        P, r = tabular.random_mdp(key, S, A)
        v_star = tabular.pr_value_iteration(P, r, gamma, alpha, tol=1e-12)
        res = tabular.pr_policy_iteration(P, r, gamma, alpha, eta=eta, iters=12)
        err = np.max(np.abs(res.values - v_star), axis=1)
        assert np.all(err[1:] <= rate * err[:-1] + 1e-9), (i, err)
        assert np.all(res.values >= v_star - 1e-9), i
        assert np.all(res.values[1:] <= res.values[:-1] + 1e-9), i


def test_contraction_check_can_fail():
    """A sequence that does not contract at the stated rate is caught by the same inequality."""
    v_star = np.zeros(3)
    values = np.array([[1.0, 1, 1], [0.99, 0.99, 0.99]])
    err = np.max(np.abs(values - v_star), axis=1)
    assert not np.all(err[1:] <= 0.5 * err[:-1] + 1e-9)


@pytest.mark.parametrize("swap", [False, True])
@pytest.mark.parametrize("eta", [1.0, 0.3])
def test_pr_pi_converges_to_the_fixed_point(eta, swap):
    gamma, alpha = 0.9, 0.2
    for P, r in tiny_mdps(5, seed=50):
        v_star = tabular.pr_value_iteration(P, r, gamma, alpha, tol=1e-12)
        res = tabular.pr_policy_iteration(P, r, gamma, alpha, eta=eta, iters=200, swap_roles=swap)
        np.testing.assert_allclose(res.values[-1], v_star, atol=1e-6)
        np.testing.assert_allclose(res.value, v_star, atol=1e-6)
        np.testing.assert_allclose(res.value, policy_value_np(P, r, gamma, (1 - alpha) * res.agent
                                                              + alpha * res.adversary), atol=1e-10)
        if not swap:
            assert set(np.unique(res.agent)) <= {0.0, 1.0}  # stage (i) returns a deterministic agent
            # The agent is robust-optimal: its worst-case value is v*.
            np.testing.assert_allclose(tabular.robust_value_of_agent(P, r, gamma, res.agent, alpha), v_star, atol=1e-6)


def test_swapped_roles_approach_from_below():
    gamma, alpha = 0.9, 0.3
    P, r = tabular.random_mdp(jax.random.PRNGKey(3), 5, 3)
    v_star = tabular.pr_value_iteration(P, r, gamma, alpha, tol=1e-12)
    res = tabular.pr_policy_iteration(P, r, gamma, alpha, eta=0.5, iters=40, swap_roles=True)
    assert np.all(res.values <= v_star + 1e-9) and np.all(res.values[1:] >= res.values[:-1] - 1e-9)


def test_alpha_zero_is_value_iteration():
    gamma = 0.9
    for P, r in tiny_mdps(4, seed=9):
        S, A = r.shape
        brute = np.max([policy_value_np(P, r, gamma, pi) for pi in deterministic_policies(S, A)], axis=0)
        np.testing.assert_allclose(tabular.pr_value_iteration(P, r, gamma, 0.0), brute, atol=1e-8)
        np.testing.assert_allclose(tabular.pr_policy_iteration(P, r, gamma, 0.0, iters=5).value, brute, atol=1e-8)
        # NR with alpha = 0 on the grid of the MDP's own actions (action index as a 1-d "continuous" action).
        acts = np.arange(A, dtype=np.float64)
        r_fn = lambda s, u: jnp.asarray(r)[s, jnp.round(u[0]).astype(int)]
        P_fn = lambda s, u: jnp.asarray(P)[s, jnp.round(u[0]).astype(int)]
        res = tabular.nr_policy_iteration(r_fn, P_fn, S, acts, gamma, 0.0, iters=8)
        np.testing.assert_allclose(res.value, brute, atol=1e-7)


# ------------------------------------------------------------------ Proposition 3: r(a) = a^2
GRID = np.linspace(-1.0, 1.0, 21)
one_state_r = lambda s, u: u[0] ** 2
one_state_P = lambda s, u: jnp.ones(1)


@pytest.mark.parametrize("alpha", [0.1, 0.25, 0.4, 0.5])
def test_proposition_3_nr_optimum_is_stochastic(alpha):
    gamma = 0.5
    R, _ = tabular.nr_payoff_tensors(one_state_r, one_state_P, 1, GRID, alpha)
    M = np.asarray(R[0])  # M[i, j] = ((1-a) a_i + a a_j)^2
    maxmin_det = M.min(axis=1).max()
    minmax_det = M.max(axis=0).min()
    assert maxmin_det == pytest.approx((1 - 2 * alpha) ** 2, abs=1e-12)
    assert minmax_det == pytest.approx((1 - alpha) ** 2, abs=1e-12)
    res = tabular.nr_policy_iteration(one_state_r, one_state_P, 1, GRID, gamma, alpha, iters=10)
    # The stochastic agent's worst-case per-step value reaches the min-max (1 - alpha)^2.
    worst = tabular.robust_value_of_agent(one_state_P, one_state_r, gamma, res.agent, alpha, kind="nr",
                                          actions=GRID)
    assert (1 - gamma) * worst[0] == pytest.approx((1 - alpha) ** 2, abs=1e-8)
    assert (1 - gamma) * res.value[0] == pytest.approx((1 - alpha) ** 2, abs=1e-8)
    # Its policy puts its mass on -1 and +1, about half on each. On an adversary grid of step h the
    # optimal splits are exactly those with alpha^2 h^2 + 2 alpha (1 - alpha) h |E a| >= 0 - i.e.
    # |p(-1) - 1/2| <= alpha h / (4 (1 - alpha)) - since the adversary's nearest move off 0 is +-h.
    h = GRID[1] - GRID[0]
    assert res.agent[0, 0] + res.agent[0, -1] == pytest.approx(1.0, abs=1e-6)
    assert abs(res.agent[0, 0] - 0.5) <= alpha * h / (4 * (1 - alpha)) + 1e-9
    # A deterministic agent cannot do as well (for alpha > 0).
    assert maxmin_det < (1 - alpha) ** 2 - 1e-6


def test_matrix_game_solver_on_matching_pennies():
    value, x, y = tabular.solve_matrix_game([[1.0, -1.0], [-1.0, 1.0]])
    assert value == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(x, [0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(y, [0.5, 0.5], atol=1e-9)


def test_mixture_value_pr_matches_numpy():
    P, r = tabular.random_mdp(jax.random.PRNGKey(11), 6, 3)
    rng = np.random.default_rng(0)
    pi, nu = rng.dirichlet(np.ones(3), 6), rng.dirichlet(np.ones(3), 6)
    np.testing.assert_allclose(tabular.mixture_value(P, r, 0.9, pi, nu, 0.3),
                               policy_value_np(P, r, 0.9, 0.7 * pi + 0.3 * nu), atol=1e-10)


def test_cliff_gridworld_is_a_valid_mdp():
    P, r, start, cells = tabular.cliff_gridworld(slip=0.1)
    np.testing.assert_allclose(P.sum(-1), 1.0)
    assert P.shape == (32, 4, 32) and len(cells) == 32
