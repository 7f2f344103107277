"""The action-robust criteria of the paper (Sections 3-4, Algorithm 1 and Appendix D's actor gradients).

|                      | PR-MDP (probabilistic)                       | NR-MDP (noisy)                          |
|----------------------|----------------------------------------------|-----------------------------------------|
| executed action      | mu(s) w.p. 1-alpha, else mu_bar(s)           | (1-alpha) mu(s) + alpha mu_bar(s)       |
| critic target        | r + g[(1-alpha)Q'(s',mu'(s')) + alpha Q'(s',mu_bar'(s'))] | r + g Q'(s', (1-alpha)mu'(s') + alpha mu_bar'(s')) |
| actor objective (max)| (1-alpha) Q(s, mu(s))                        | Q(s, (1-alpha) mu(s) + alpha mu_bar(s)) |
| adversary obj. (min) | alpha Q(s, mu_bar(s))                        | Q(s, (1-alpha) mu(s) + alpha mu_bar(s)) |

"baseline" is DDPG: the adversary is never consulted. Every function is pure; ``q`` is a callable
``q(obs, action) -> (batch,)`` with the critic's parameters already bound, so gradients flow through
whatever the caller differentiates. A twin critic (the td3 backbone) returns (2, batch): the target
then bootstraps from the smaller of the twins' values of the joint target policy, V' = min_i V'_i, with
V'_i the table's bracket under critic i (clipped double Q applied to the criterion's own value), the
loss sums the twins' errors, and the objectives read the first twin only, as TD3's actor does. Objectives are evaluated at the *sampled* states s (the published
code evaluated the policies at s', which is a bug).

A categorical critic (C51, beyond the paper) learns the return distribution on a fixed support of atoms.
The table's brackets carry over to distributions: PR's coin makes the joint policy's return distribution
the alpha-mixture of the two players' distributions, and NR's is the distribution at the mixed action. The
objectives read the distribution's mean, which is Q.

``kind`` may also be ``Either(pr)``: PR where the traced bool ``pr`` holds, NR elsewhere, so that one vmapped
program trains PR and NR members side by side (arjax.sweep). Each member computes what its own criterion
computes; only NR's critic target reads its Q from a stacked pass shared with PR's two values.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

QFn = Callable[[jax.Array, jax.Array], jax.Array]


class Either(NamedTuple):
    """The criterion as data: PR where ``pr`` (a bool, traced) holds, else NR."""
    pr: Any


def mixed_action(alpha, actor_action, adversary_action):
    """The NR joint action (1 - alpha) a + alpha a_bar."""
    return (1.0 - alpha) * actor_action + alpha * adversary_action


def joint_action(kind: str, alpha, actor_action, adversary_action, adversary_acts: Optional[jax.Array] = None):
    """The executed action of the joint policy.

    ``adversary_acts`` is the PR coin (bool, one per row, True w.p. alpha); it is ignored by NR and DDPG.
    """
    if isinstance(kind, Either):
        return jnp.where(kind.pr, joint_action("pr", alpha, actor_action, adversary_action, adversary_acts),
                         joint_action("nr", alpha, actor_action, adversary_action))
    if kind == "baseline":
        return actor_action
    if kind == "nr":
        return mixed_action(alpha, actor_action, adversary_action)
    if kind == "pr":
        return jnp.where(adversary_acts[..., None], adversary_action, actor_action)
    raise ValueError(f"unknown criterion {kind!r}")


def executed_action(kind: str, alpha, actor_action, adversary_action, key, shape=()):
    """Algorithm 1's executed action: both players' actions clipped to the box, then the joint policy's
    (PR: the adversary's w.p. alpha, by a coin drawn from ``key`` per row of ``shape``; NR: the mix). The
    trainer's acting, the evaluation's joint policy and the renderer all go through it."""
    a = jnp.clip(actor_action, -1.0, 1.0)
    abar = jnp.clip(adversary_action, -1.0, 1.0)
    return joint_action(kind, alpha, a, abar, pr_coin(key, alpha, shape))


def pr_coin(key, alpha, shape):
    """One Bernoulli(alpha) per env step: True where the adversary's action replaces the agent's."""
    return jax.random.uniform(key, shape) < alpha


def _q_pair(q: QFn, obs, action_a, action_b, event_dims: int = 0):
    """Q(s, a) and Q(s, b) in one critic pass: stacking the two batches halves the kernel launches.
    ``event_dims``: trailing axes of q's output behind the batch's (1 for a distribution over atoms)."""
    n = obs.shape[0]
    both = q(jnp.concatenate([obs, obs]), jnp.concatenate([action_a, action_b]))
    axis = both.ndim - event_dims - (obs.ndim - 1)  # the stacked axis: 0, or 1 behind a twin critic's axis
    return jax.lax.slice_in_dim(both, 0, n, axis=axis), jax.lax.slice_in_dim(both, n, 2 * n, axis=axis)


def next_value(kind: str, alpha, q_target: QFn, next_obs, next_actor_action, next_adversary_action=None,
               event_dims: int = 0):
    """The bootstrap value of the joint target policy at s' (the bracket of the critic target). Given the
    return distributions over atoms instead of values (``event_dims=1``), the same bracket is the joint
    policy's return distribution: PR's coin makes it the alpha-mixture of the two players' distributions."""
    if isinstance(kind, Either):  # one stacked pass: PR's two values, or NR's value at the mixed action twice
        mixed = mixed_action(alpha, next_actor_action, next_adversary_action)
        q_first, q_second = _q_pair(q_target, next_obs, jnp.where(kind.pr, next_actor_action, mixed),
                                    jnp.where(kind.pr, next_adversary_action, mixed), event_dims)
        return jnp.where(kind.pr, (1.0 - alpha) * q_first + alpha * q_second, q_first)
    if kind == "baseline":
        return q_target(next_obs, next_actor_action)
    if kind == "nr":
        return q_target(next_obs, mixed_action(alpha, next_actor_action, next_adversary_action))
    if kind == "pr":
        q_actor, q_adversary = _q_pair(q_target, next_obs, next_actor_action, next_adversary_action, event_dims)
        return (1.0 - alpha) * q_actor + alpha * q_adversary
    raise ValueError(f"unknown criterion {kind!r}")


def critic_target(kind: str, alpha, gamma, reward, discount, q_target: QFn, next_obs, next_actor_action,
                  next_adversary_action=None, twin: bool = False):
    """y = r + gamma * discount * V'(s'). ``discount`` is 0 at termination and 1 otherwise (truncation
    bootstraps). The target carries no gradient. ``twin``: ``q_target`` returns (2, batch) and V' is the
    twins' minimum."""
    v = next_value(kind, alpha, q_target, next_obs, next_actor_action, next_adversary_action)
    if twin:
        v = jnp.min(v, axis=0)
    return jax.lax.stop_gradient(reward + gamma * discount * v)


def critic_loss(q: QFn, obs, action, target):
    """The mean squared error over the batch, summed over a twin critic's two heads (TD3's loss)."""
    return jnp.sum(jnp.mean(jnp.square(q(obs, action) - target), axis=-1))


def categorical_projection(probs, reward, discount, gamma, support):
    """C51's projection (Bellemare et al. 2017) of the distribution of r + gamma * discount * Z, Z having
    ``probs`` (..., atoms) on the evenly spaced ``support`` (atoms,), back onto ``support``: each shifted
    atom, clipped to the support's range, splits its mass between its two neighbours in proportion to its
    distance from each. A scatter of 2 adds per atom, so nothing of size atoms x atoms is built."""
    n = support.shape[0]
    v_min, v_max = support[0], support[-1]
    shifted = jnp.clip(reward[..., None] + gamma * discount[..., None] * support, v_min, v_max)
    position = jnp.broadcast_to((shifted - v_min) / ((v_max - v_min) / (n - 1)), probs.shape)
    # The lower neighbour stays below the last atom, so that the upper one, lower + 1, is always an atom:
    # an atom at v_max gives its whole mass to the upper one.
    lower = jnp.clip(jnp.floor(position), 0, n - 2)
    upper_share = position - lower  # in [0, 1]
    lower = lower.astype(jnp.int32)

    def row(p, lo, share):
        return jnp.zeros(n, p.dtype).at[lo].add(p * (1.0 - share)).at[lo + 1].add(p * share)
    rows = lambda x: x.reshape(-1, n)
    return jax.vmap(row)(rows(probs), rows(lower), rows(upper_share)).reshape(probs.shape)


def distributional_critic_target(kind: str, alpha, gamma, reward, discount, dist_target: QFn, support, next_obs,
                                 next_actor_action, next_adversary_action=None, twin: bool = False):
    """The target distribution of a categorical critic: the joint target policy's return distribution at s'
    (``next_value`` over atoms), shifted by r + gamma * discount and projected onto ``support``.
    ``dist_target`` returns probabilities (batch, atoms), or (2, batch, atoms) under ``twin``; a twin target
    then takes, row by row, the twin whose projected distribution has the smaller mean (clipped double Q on
    the criterion's own value, as for a scalar critic)."""
    p = next_value(kind, alpha, dist_target, next_obs, next_actor_action, next_adversary_action, event_dims=1)
    target = categorical_projection(p, reward, discount, gamma, support)
    if twin:
        means = target @ support
        target = jnp.where((means[0] <= means[1])[..., None], target[0], target[1])
    return jax.lax.stop_gradient(target)


def distributional_critic_loss(logits_fn: QFn, obs, action, target):
    """The cross-entropy of the critic's distribution against the target's, mean over the batch, summed
    over a twin critic's two heads (each fits the same target)."""
    log_p = jax.nn.log_softmax(logits_fn(obs, action), axis=-1)
    return jnp.sum(jnp.mean(-jnp.sum(target * log_p, axis=-1), axis=-1))


def first_twin(q: QFn) -> QFn:
    """Q_1 of a twin critic: what TD3's actor, and here also the adversary, follow."""
    return lambda obs, action: q(obs, action)[0]


def smoothed(key, action, noise, clip):
    """TD3's target policy smoothing: clip(a + clip(noise * N(0, 1), -clip, clip), -1, 1)."""
    eps = jnp.clip(noise * jax.random.normal(key, action.shape), -clip, clip)
    return jnp.clip(action + eps, -1.0, 1.0)


def actor_objective(kind: str, alpha, q: QFn, obs, actor_action, adversary_action=None):
    """The quantity the actor maximises (mean over the batch). The adversary's action is held fixed."""
    if isinstance(kind, Either):
        fixed = jax.lax.stop_gradient(adversary_action)
        action = jnp.where(kind.pr, actor_action, mixed_action(alpha, actor_action, fixed))
        return jnp.where(kind.pr, 1.0 - alpha, 1.0) * jnp.mean(q(obs, action))
    if kind == "baseline":
        return jnp.mean(q(obs, actor_action))
    if kind == "pr":
        return (1.0 - alpha) * jnp.mean(q(obs, actor_action))
    if kind == "nr":
        fixed = jax.lax.stop_gradient(adversary_action)
        return jnp.mean(q(obs, mixed_action(alpha, actor_action, fixed)))
    raise ValueError(f"unknown criterion {kind!r}")


def adversary_objective(kind: str, alpha, q: QFn, obs, adversary_action, actor_action=None):
    """The quantity the adversary minimises (mean over the batch). The actor's action is held fixed."""
    if isinstance(kind, Either):
        fixed = jax.lax.stop_gradient(actor_action)
        action = jnp.where(kind.pr, adversary_action, mixed_action(alpha, fixed, adversary_action))
        return jnp.where(kind.pr, alpha, 1.0) * jnp.mean(q(obs, action))
    if kind == "pr":
        return alpha * jnp.mean(q(obs, adversary_action))
    if kind == "nr":
        fixed = jax.lax.stop_gradient(actor_action)
        return jnp.mean(q(obs, mixed_action(alpha, fixed, adversary_action)))
    raise ValueError(f"the adversary has no objective under {kind!r}")
