"""Finite-MDP solvers for the action-robust criteria (paper, Sections 3-4 and Appendices A-C).

A finite MDP is ``P[s, a, s']`` (rows sum to 1), ``r[s, a]`` and gamma in (0, 1). Everything runs in
float64 (inside ``jax.enable_x64``) and returns NumPy arrays.

- ``pr_value_iteration``: the decoupled robust operator T v = (1-a) max_a Q_v + a min_b Q_v to its fixed
  point, the reference value v*.
- ``pr_policy_iteration``: PR-PI (Algorithm 2, eta = 1) and Soft PR-PI (Algorithm 3, eta in (0, 1]).
  Stage (i) solves the agent's MDP against the current mixed adversary exactly (policy iteration with
  linear-solve evaluation); stage (ii) takes the adversary's 1-step greedy policy w.r.t. the mixture's
  value and mixes it in by a Frank-Wolfe step. ``swap_roles`` exchanges the two (the paper's Remark).
- ``nr_policy_iteration``: zero-sum PI for the NR-MDP over a finite action grid, where the improvement
  step is a per-state matrix game over mixed strategies, solved exactly as a linear program.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linprog


class PIResult(NamedTuple):
    agent: np.ndarray  # (S, A) policy of the max player
    adversary: np.ndarray  # (S, A) policy of the min player
    value: np.ndarray  # (S,) value of the final joint policy
    values: np.ndarray  # (iters, S) the sequence v_k of the theorems


def _f64(x):
    return jnp.asarray(x, jnp.float64)


def _q(P, r, gamma, v):
    return r + gamma * jnp.einsum("sat,t->sa", P, v)


def _policy_value(P, r, gamma, policy):
    """Exact value of a (stochastic) policy: solve (I - gamma P_pi) v = r_pi."""
    r_pi = jnp.sum(policy * r, axis=1)
    P_pi = jnp.einsum("sa,sat->st", policy, P)
    return jnp.linalg.solve(jnp.eye(P.shape[0], dtype=P.dtype) - gamma * P_pi, r_pi)


# ------------------------------------------------------------------ PR-MDP
@functools.partial(jax.jit, static_argnames=("max_iters",))
def _pr_vi(P, r, gamma, alpha, tol, max_iters=100_000):
    def body(carry):
        v, _, k = carry
        q = _q(P, r, gamma, v)
        nv = (1 - alpha) * jnp.max(q, axis=1) + alpha * jnp.min(q, axis=1)
        return nv, jnp.max(jnp.abs(nv - v)), k + 1

    # Stop when the step is below tol (1 - gamma) / gamma: then |v - v*| <= tol (gamma-contraction).
    stop = tol * (1 - gamma) / jnp.maximum(gamma, 1e-12)
    v0 = jnp.zeros(P.shape[0], P.dtype)
    v, _, _ = jax.lax.while_loop(lambda c: (c[1] > stop) & (c[2] < max_iters), body, (v0, jnp.inf, 0))
    return v


def pr_value_iteration(P, r, gamma, alpha, tol=1e-10) -> np.ndarray:
    with jax.enable_x64(True):
        return np.asarray(_pr_vi(_f64(P), _f64(r), _f64(gamma), _f64(alpha), _f64(tol)))


def _solve_mdp(P, r, gamma, policy0, sign, max_iters=200):
    """Exact optimal deterministic policy (sign=+1 maximises, -1 minimises) by policy iteration,
    warm-started at ``policy0``. Returns (one-hot policy, value)."""
    n_actions = P.shape[1]

    def body(carry):
        policy, _, k = carry
        v = _policy_value(P, r, gamma, policy)
        q = sign * _q(P, r, gamma, v)
        # Keep the current action unless another is strictly better: PI then terminates.
        current = jnp.sum(policy * q, axis=1)
        best = jnp.argmax(q, axis=1)
        improve = jnp.max(q, axis=1) > current + 1e-12 * (1 + jnp.abs(current))
        new = jnp.where(improve[:, None], jax.nn.one_hot(best, n_actions, dtype=P.dtype), policy)
        return new, jnp.any(improve), k + 1

    policy, _, _ = jax.lax.while_loop(lambda c: c[1] & (c[2] < max_iters), body,
                                      (policy0, jnp.asarray(True), 0))
    return policy, _policy_value(P, r, gamma, policy)


def _greedy(q, sign):
    return jax.nn.one_hot(jnp.argmax(sign * q, axis=1), q.shape[1], dtype=q.dtype)


@functools.partial(jax.jit, static_argnames=("iters", "swap_roles"))
def _pr_pi(P, r, gamma, alpha, eta, fixed0, iters, swap_roles):
    """Soft PR-PI. Without swap: the 'solved' player is the agent (max), the 'soft' player the adversary.
    With swap: the adversary (min) is solved exactly and the agent is updated softly."""
    S, A = r.shape
    solve_sign, soft_sign = (-1.0, 1.0) if swap_roles else (1.0, -1.0)
    solved_weight, soft_weight = (alpha, 1 - alpha) if swap_roles else (1 - alpha, alpha)

    def iterate(soft, solved_prev):
        # Stage (i): the solved player's MDP with the soft player's share folded into the dynamics.
        r_soft = jnp.sum(soft * r, axis=1, keepdims=True)
        P_soft = jnp.einsum("sa,sat->st", soft, P)[:, None, :]
        r_eff = solved_weight * r + soft_weight * r_soft
        P_eff = solved_weight * P + soft_weight * P_soft
        solved, v = _solve_mdp(P_eff, r_eff, gamma, solved_prev, solve_sign)
        # Stage (ii): the soft player's 1-step greedy policy w.r.t. the mixture's value, Frank-Wolfe step.
        greedy = _greedy(_q(P, r, gamma, v), soft_sign)
        return (1 - eta) * soft + eta * greedy, solved, v

    def step(carry, _):
        soft, solved, v, converged = carry
        # Once a step leaves both policies unchanged, every later iterate is identical: skip the work.
        new_soft, new_solved, new_v = jax.lax.cond(
            converged, lambda: (soft, solved, v), lambda: iterate(soft, solved))
        converged = jnp.all(new_soft == soft) & jnp.all(new_solved == solved)
        return (new_soft, new_solved, new_v, converged), (new_v, new_solved)

    solved0 = jnp.zeros((S, A), r.dtype).at[:, 0].set(1.0)
    init = (fixed0, solved0, jnp.zeros(S, r.dtype), jnp.asarray(False))
    (soft, _, _, _), (values, solved_seq) = jax.lax.scan(step, init, None, iters)
    return soft, solved_seq[-1], values


def pr_policy_iteration(P, r, gamma, alpha, eta=1.0, iters=50, adversary0=None, swap_roles=False) -> PIResult:
    """PR-PI (eta = 1) or Soft PR-PI. ``values[k]`` is v_k = v of the joint policy (pi_k, nu_k) after
    stage (i) of iteration k. ``adversary0`` (S x A, default uniform) is the initial soft player's policy;
    with ``swap_roles`` it initialises the agent instead."""
    if not 0.0 < eta <= 1.0:
        raise ValueError(f"eta={eta!r}: must be in (0, 1]")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha={alpha!r}: must be in [0, 1]")
    with jax.enable_x64(True):
        P, r = _f64(P), _f64(r)
        S, A = r.shape
        soft0 = jnp.full((S, A), 1.0 / A) if adversary0 is None else _f64(adversary0)
        soft, solved, values = _pr_pi(P, r, _f64(gamma), _f64(alpha), _f64(eta), soft0, int(iters), bool(swap_roles))
        agent, adversary = (soft, solved) if swap_roles else (solved, soft)
        # The value of the returned pair (the last stage (i) was against the pre-update soft policy).
        value = _policy_value(P, r, gamma, (1 - alpha) * agent + alpha * adversary)
        return PIResult(agent=np.asarray(agent), adversary=np.asarray(adversary), value=np.asarray(value),
                        values=np.asarray(values))


def mixture_value(P, r, gamma, agent, adversary, alpha, kind="pr", actions=None) -> np.ndarray:
    """Exact value of the joint policy by a linear solve.

    ``kind='pr'``: P (S, A, S) and r (S, A) arrays; the joint policy is (1-alpha) agent + alpha adversary.
    ``kind='nr'``: P and r are callables ``P_fn(s, a) -> (S,)`` and ``r_fn(s, a)`` of a continuous action,
    ``actions`` the (K, d) grid the two policies (S, K) are over; the executed action is
    (1-alpha) a_i + alpha a_j with probability agent[s, i] * adversary[s, j].
    """
    with jax.enable_x64(True):
        agent, adversary = _f64(agent), _f64(adversary)
        if kind == "pr":
            return np.asarray(_policy_value(_f64(P), _f64(r), gamma, (1 - alpha) * agent + alpha * adversary))
        if kind != "nr":
            raise ValueError(f"kind={kind!r}: must be 'pr' or 'nr'")
        R, PM = nr_payoff_tensors(r, P, agent.shape[0], actions, alpha)
        w = agent[:, :, None] * adversary[:, None, :]
        r_pi = jnp.einsum("sij,sij->s", w, R)
        P_pi = jnp.einsum("sij,sijt->st", w, PM)
        return np.asarray(jnp.linalg.solve(jnp.eye(agent.shape[0]) - gamma * P_pi, r_pi))


# ------------------------------------------------------------------ NR-MDP
def nr_payoff_tensors(r_fn: Callable, P_fn: Callable, n_states: int, actions, alpha):
    """R[s, i, j] = r(s, (1-alpha) a_i + alpha a_j) and PM[s, i, j, :] = P(. | s, same action).
    ``r_fn`` and ``P_fn`` must be traceable by JAX (they are vmapped over states and action pairs)."""
    with jax.enable_x64(True):
        actions = _f64(actions)
        if actions.ndim == 1:
            actions = actions[:, None]
        mixed = (1 - alpha) * actions[:, None, :] + alpha * actions[None, :, :]  # (K, K, d)
        states = jnp.arange(n_states)
        over_pairs = lambda fn: jax.vmap(lambda s: jax.vmap(jax.vmap(lambda u: fn(s, u)))(mixed))(states)
        R = jnp.asarray(over_pairs(lambda s, u: jnp.asarray(r_fn(s, u), jnp.float64)))
        PM = jnp.asarray(over_pairs(lambda s, u: jnp.asarray(P_fn(s, u), jnp.float64)))
        return R, PM


def solve_matrix_game(M) -> tuple:
    """Mixed-strategy solution of the zero-sum game max_x min_y x^T M y, by two linear programs.
    Returns (value, x for the row/max player, y for the column/min player)."""
    M = np.asarray(M, np.float64)
    n, m = M.shape
    # max t  s.t.  (M^T x)_j >= t,  sum x = 1,  x >= 0     (variables x, t; linprog minimises -t)
    row = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.c_[-M.T, np.ones(m)], b_ub=np.zeros(m),
                  A_eq=np.r_[np.ones(n), 0.0][None], b_eq=[1.0], bounds=[(0, None)] * n + [(None, None)],
                  method="highs")
    # min t  s.t.  (M y)_i <= t,  sum y = 1,  y >= 0
    col = linprog(np.r_[np.zeros(m), 1.0], A_ub=np.c_[M, -np.ones(n)], b_ub=np.zeros(n),
                  A_eq=np.r_[np.ones(m), 0.0][None], b_eq=[1.0], bounds=[(0, None)] * m + [(None, None)],
                  method="highs")
    if row.status != 0 or col.status != 0:
        raise RuntimeError(f"matrix game LP failed: {row.message} / {col.message}")
    x, y = np.clip(row.x[:n], 0, None), np.clip(col.x[:m], 0, None)
    return float(-row.fun), x / x.sum(), y / y.sum()


def nr_policy_iteration(r_fn, P_fn, n_states, actions, gamma, alpha, eta=1.0, iters=30, adversary0=None) -> PIResult:
    """(Soft) zero-sum PI for the NR-MDP over the action grid ``actions`` (K x d).

    Stage 1: the agent's best response to the current adversary nu_k, solved exactly (an MDP over the
    grid with the adversary's mixing folded in); v_k is the value of that joint policy.
    Stage 2: per state, the matrix game M[i, j] = r(s, u_ij) + gamma sum_s' P(s'|s, u_ij) v_k(s'), with
    u_ij = (1-alpha) a_i + alpha a_j, solved over mixed strategies; the adversary moves to its min-max
    strategy by a Frank-Wolfe step of size eta.
    The returned agent is the max-min (possibly stochastic) strategy of the last game: at the fixed
    point it is the NR-optimal policy, which need not be deterministic (Proposition 3).
    """
    if not 0.0 < eta <= 1.0:
        raise ValueError(f"eta={eta!r}: must be in (0, 1]")
    with jax.enable_x64(True):
        R, PM = nr_payoff_tensors(r_fn, P_fn, n_states, actions, alpha)
        S, K = R.shape[0], R.shape[1]
        nu = jnp.full((S, K), 1.0 / K) if adversary0 is None else _f64(adversary0)
        agent_br = jnp.zeros((S, K)).at[:, 0].set(1.0)
        values, agent = [], None
        for _ in range(int(iters)):
            r_eff = jnp.einsum("sij,sj->si", R, nu)
            P_eff = jnp.einsum("sijt,sj->sit", PM, nu)
            agent_br, v = _solve_mdp(P_eff, r_eff, _f64(gamma), agent_br, 1.0)
            values.append(np.asarray(v))
            games = np.asarray(R + gamma * jnp.einsum("sijt,t->sij", PM, v))
            solutions = [solve_matrix_game(games[s]) for s in range(S)]
            agent = np.stack([x for _, x, _ in solutions])
            nu = (1 - eta) * nu + eta * jnp.asarray(np.stack([y for _, _, y in solutions]))
        w = jnp.asarray(agent)[:, :, None] * nu[:, None, :]
        r_pi = jnp.einsum("sij,sij->s", w, R)
        P_pi = jnp.einsum("sij,sijt->st", w, PM)
        value = jnp.linalg.solve(jnp.eye(S) - gamma * P_pi, r_pi)
        return PIResult(agent=agent, adversary=np.asarray(nu), value=np.asarray(value), values=np.stack(values))


def robust_value_of_agent(P, r, gamma, agent, alpha, kind="pr", actions=None) -> np.ndarray:
    """The value of a fixed agent policy against its worst adversary (an exact single-player MDP)."""
    with jax.enable_x64(True):
        agent = _f64(agent)
        if kind == "pr":
            P, r = _f64(P), _f64(r)
            r_a = jnp.sum(agent * r, axis=1, keepdims=True)
            P_a = jnp.einsum("sa,sat->st", agent, P)[:, None, :]
            _, v = _solve_mdp((1 - alpha) * P_a + alpha * P, (1 - alpha) * r_a + alpha * r, _f64(gamma),
                                jnp.zeros_like(r).at[:, 0].set(1.0), -1.0)
            return np.asarray(v)
        R, PM = nr_payoff_tensors(r, P, agent.shape[0], actions, alpha)
        r_eff = jnp.einsum("sij,si->sj", R, agent)
        P_eff = jnp.einsum("sijt,si->sjt", PM, agent)
        _, v = _solve_mdp(P_eff, r_eff, _f64(gamma), jnp.zeros_like(r_eff).at[:, 0].set(1.0), -1.0)
        return np.asarray(v)


# ------------------------------------------------------------------ test problems
def random_mdp(key, n_states, n_actions, reward_scale=1.0):
    """Dense random transitions (Dirichlet(1) rows) and U(0, reward_scale) rewards, float64."""
    with jax.enable_x64(True):
        k_p, k_r = jax.random.split(key)
        P = jax.random.dirichlet(k_p, jnp.ones(n_states, jnp.float64), (n_states, n_actions))
        r = jax.random.uniform(k_r, (n_states, n_actions), jnp.float64) * reward_scale
        return np.asarray(P), np.asarray(r)


CLIFF_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right


def cliff_gridworld(height=4, width=8, slip=0.0, cliff_reward=-10.0, goal_reward=10.0, step_reward=-0.1):
    """A gridworld with a cliff along the bottom row between start (bottom-left) and goal
    (bottom-right). Stepping into the cliff pays ``cliff_reward`` and returns to the start; the goal is
    absorbing with ``goal_reward`` once. Four actions (up, down, left, right); ``slip`` moves uniformly
    at random instead. Returns (P, r, start_state, cell_of_state) where cell (row, col) has state
    row * width + col."""
    S, A = height * width, 4
    P = np.zeros((S, A, S))
    r = np.full((S, A), step_reward)
    start, goal = (height - 1) * width, height * width - 1
    cliff = {(height - 1) * width + c for c in range(1, width - 1)}
    for s in range(S):
        row, col = divmod(s, width)
        for a in range(A):
            if s == goal:
                P[s, a, s] = 1.0
                r[s, a] = 0.0
                continue
            outcomes = {}
            for b, (dr, dc) in enumerate(CLIFF_MOVES):
                p = (1 - slip) * (b == a) + slip / A
                if p == 0:
                    continue
                nr_, nc = min(max(row + dr, 0), height - 1), min(max(col + dc, 0), width - 1)
                nxt = nr_ * width + nc
                reward = step_reward
                if nxt in cliff:
                    reward, nxt = cliff_reward, start
                elif nxt == goal:
                    reward = goal_reward
                outcomes[nxt] = outcomes.get(nxt, 0.0) + p
                r[s, a] += p * (reward - step_reward)
            for nxt, p in outcomes.items():
                P[s, a, nxt] += p
    return P, r, start, [divmod(s, width) for s in range(S)]
