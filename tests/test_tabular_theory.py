"""The tabular theory with checks that can fail: Soft PR-PI's soft iterate itself (eta cannot be ignored),
Proposition 2 on random MDPs (the 1-step greedy adversary is the Frank-Wolfe direction of the value's
gradient, by autodiff), and NR zero-sum PI on multi-state MDPs against Shapley's value iteration with one
linear program per state, written here independently of arjax.tabular's game solver."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog

from arjax import tabular


def policy_value_np(P, r, gamma, policy):
    r_pi = (policy * r).sum(1)
    P_pi = np.einsum("sa,sat->st", policy, P)
    return np.linalg.solve(np.eye(len(r_pi)) - gamma * P_pi, r_pi)


def best_response_np(P, r, gamma, maximise=True):
    """The optimal deterministic policy and value of a small MDP by enumerating every deterministic policy."""
    S, A = r.shape
    best, best_v = None, None
    for choice in itertools.product(range(A), repeat=S):
        pol = np.eye(A)[list(choice)]
        v = policy_value_np(P, r, gamma, pol)
        if best_v is None or (np.all(v >= best_v - 1e-12) if maximise else np.all(v <= best_v + 1e-12)):
            best, best_v = pol, v
    return best, best_v


def mixed_mdp(P, r, alpha, adversary):
    """The agent's MDP against a fixed adversary under PR: w.p. alpha the adversary's action is taken."""
    r_adv = (adversary * r).sum(1, keepdims=True)
    P_adv = np.einsum("sa,sat->st", adversary, P)[:, None, :]
    return (1 - alpha) * P + alpha * P_adv, (1 - alpha) * r + alpha * r_adv


@pytest.mark.parametrize("eta", [0.3, 0.7])
def test_soft_pr_pi_iterates_are_the_frank_wolfe_mixtures_of_eta(eta):
    """Two iterations of Soft PR-PI recomputed in NumPy: the agent's best response by enumeration, the
    adversary's 1-step greedy policy, and nu_{k+1} = (1 - eta) nu_k + eta greedy. Ignoring eta (a hard
    step) gives one-hot adversaries and fails."""
    P, r = (np.asarray(x) for x in tabular.random_mdp(jax.random.PRNGKey(11), 3, 3))
    gamma, alpha = 0.9, 0.3
    nu = np.full((3, 3), 1 / 3)
    for k in (1, 2):
        _, v = best_response_np(*mixed_mdp(P, r, alpha, nu), gamma, maximise=True)
        q = r + gamma * np.einsum("sat,t->sa", P, v)
        nu = (1 - eta) * nu + eta * np.eye(3)[q.argmin(axis=1)]
        got = tabular.pr_policy_iteration(P, r, gamma, alpha, eta=eta, iters=k)
        np.testing.assert_allclose(got.adversary, nu, atol=1e-12)
        np.testing.assert_allclose(got.values[-1], v, atol=1e-9)
    assert not np.allclose(nu, np.round(nu))  # a stochastic adversary: eta mattered


@pytest.mark.parametrize("seed", range(4))
def test_proposition_2_the_greedy_adversary_is_the_frank_wolfe_direction(seed):
    """For random stochastic (pi, pi_bar), argmin_a [r + gamma P v^mix](s, a) equals, state by state,
    argmin_a of the gradient of sum_s v^mix(pi, pi_tilde)(s) in pi_tilde at pi_bar (jax.grad, float64):
    the linear minimiser over the product of simplices, i.e. the Frank-Wolfe direction."""
    S, A, gamma, alpha = 4, 3, 0.9, 0.25
    P, r = (np.asarray(x) for x in tabular.random_mdp(jax.random.PRNGKey(100 + seed), S, A))
    rng = np.random.default_rng(seed)
    pi, pi_bar = rng.dirichlet(np.ones(A), S), rng.dirichlet(np.ones(A), S)
    with jax.enable_x64(True):
        Pj, rj = jnp.asarray(P), jnp.asarray(r)

        def total_value(adversary):
            mix = (1 - alpha) * jnp.asarray(pi) + alpha * adversary
            r_pi = jnp.sum(mix * rj, axis=1)
            P_pi = jnp.einsum("sa,sat->st", mix, Pj)
            return jnp.sum(jnp.linalg.solve(jnp.eye(S) - gamma * P_pi, r_pi))

        grad = np.asarray(jax.grad(total_value)(jnp.asarray(pi_bar)))
    v = policy_value_np(P, r, gamma, (1 - alpha) * pi + alpha * pi_bar)
    q = r + gamma * np.einsum("sat,t->sa", P, v)
    np.testing.assert_array_equal(q.argmin(axis=1), grad.argmin(axis=1))
    # The gradient is alpha d(s) q(s, a) with d the discounted occupancy: so its rows are q's rows scaled.
    ratio = grad / q
    np.testing.assert_allclose(ratio, ratio[:, :1] * np.ones((1, A)), rtol=1e-8)
    # The module's own greedy stage agrees.
    with jax.enable_x64(True):
        greedy = np.asarray(tabular._greedy(tabular._q(jnp.asarray(P), jnp.asarray(r), gamma, jnp.asarray(v)), -1.0))
    np.testing.assert_array_equal(greedy.argmax(axis=1), grad.argmin(axis=1))


# ------------------------------------------------------------------ NR-MDP: zero-sum PI against Shapley VI
S_NR, GRID = 3, np.linspace(-1.0, 1.0, 5)


def nr_problem(seed):
    """A random 3-state NR-MDP over a continuous action in [-1, 1]: a reward quadratic in the action with
    state-dependent centre, and softmax transitions whose logits are linear in the action."""
    rng = np.random.default_rng(seed)
    with jax.enable_x64(True):
        centre, scale, bias = (jnp.asarray(rng.uniform(lo, hi, S_NR)) for lo, hi in ((-1, 1), (0.5, 2), (0, 1)))
        W, b = jnp.asarray(rng.normal(size=(S_NR, S_NR)) * 2), jnp.asarray(rng.normal(size=(S_NR, S_NR)))
    r_fn = lambda s, u: bias[s] - scale[s] * (u[0] - centre[s]) ** 2
    P_fn = lambda s, u: jax.nn.softmax(W[s] * u[0] + b[s])
    return r_fn, P_fn


def matrix_game_value(M) -> float:
    """max_x min_y x^T M y by the classic positive-shift LP: with M + c > 0, min 1.u s.t. (M + c)^T u >= 1,
    u >= 0 has optimum 1 / (value + c). Independent of tabular.solve_matrix_game's two-LP formulation."""
    c = 1.0 - M.min()
    res = linprog(np.ones(M.shape[0]), A_ub=-(M + c).T, b_ub=-np.ones(M.shape[1]), bounds=[(0, None)] * M.shape[0],
                  method="highs")
    assert res.status == 0
    return 1.0 / res.fun - c


def shapley_operator(R, PM, gamma, v):
    return np.array([matrix_game_value(R[s] + gamma * PM[s] @ v) for s in range(R.shape[0])])


@pytest.mark.parametrize("seed,alpha", [(0, 0.2), (1, 0.4)])
def test_nr_zero_sum_pi_reaches_shapleys_value_and_the_operator_contracts(seed, alpha):
    gamma = 0.8
    r_fn, P_fn = nr_problem(seed)
    R, PM = (np.asarray(x) for x in tabular.nr_payoff_tensors(r_fn, P_fn, S_NR, GRID, alpha))
    v = np.zeros(S_NR)
    for _ in range(150):  # gamma^150 < 1e-14
        v = shapley_operator(R, PM, gamma, v)
    np.testing.assert_allclose(shapley_operator(R, PM, gamma, v), v, atol=1e-10)  # v is the fixed point
    res = tabular.nr_policy_iteration(r_fn, P_fn, S_NR, GRID, gamma, alpha, iters=12)
    np.testing.assert_allclose(res.value, v, atol=1e-7)
    # The agent it returns guarantees v against every adversary (its worst case is v itself).
    worst = tabular.robust_value_of_agent(P_fn, r_fn, gamma, res.agent, alpha, kind="nr", actions=GRID)
    np.testing.assert_allclose(worst, v, atol=1e-7)
    # The NR operator is a gamma-contraction in the sup norm (checked on random pairs of value vectors).
    rng = np.random.default_rng(seed)
    for _ in range(5):
        a, b = rng.normal(size=S_NR) * 10, rng.normal(size=S_NR) * 10
        gap = np.abs(shapley_operator(R, PM, gamma, a) - shapley_operator(R, PM, gamma, b)).max()
        assert gap <= gamma * np.abs(a - b).max() + 1e-9
    # The game is not decided by pure strategies in every state here: mixing matters.
    games = R + gamma * np.einsum("sijt,t->sij", PM, v)
    pure_gap = max(games[s].max(axis=0).min() - games[s].min(axis=1).max() for s in range(S_NR))
    assert pure_gap > 1e-6
