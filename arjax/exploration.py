"""Exploration as pure state + step functions: none, Ornstein-Uhlenbeck action noise, and adaptive
parameter-space noise (Plappert et al. 2017).

OU: one process per env, dx = theta (0 - x) dt + sigma sqrt(dt) N(0, 1), reset to 0 when its episode ends.

Parameter noise: ``groups`` perturbed copies of the actor (and of the adversary), each acting for
num_envs / groups envs. A copy is the *current* params plus sigma times a standard-normal draw that is
held fixed between draws, so an env's exploration stays consistent over many steps. Two schedules, as in
Plappert et al.: fresh draws every ``interval`` vectorised steps, and sigma adapted every ``adapt_every``
gradient updates. Adapting measures the action-space distance between each perturbed copy and its clean
network on replay states, then divides sigma by ``adapt`` when the distance exceeds the desired sigma and
multiplies it otherwise (``adapt ** k`` when k adaptation periods passed in one vectorised step).

Why the draw is kept rather than the perturbed params: with thousands of envs the learner makes many
updates per vectorised step (a `fast` Hopper run makes ~2,000 actor updates per 50-step draw interval).
A snapshot ``params + noise`` would act with a policy that many updates old, and the distance would
count that learning drift as noise. Why adaptation counts updates: counted in vectorised steps, sigma
moved 1% per 51,200 Hopper env steps, so it sat far above its target (action distance ~0.8 against the
desired 0.2) for most of a run.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


# ------------------------------------------------------------------ Ornstein-Uhlenbeck
def ou_init(num_envs: int, action_size: int):
    return jnp.zeros((num_envs, action_size))


def ou_step(x, key, theta: float, sigma: float, dt: float):
    noise = jax.random.normal(key, x.shape)
    return x + theta * (0.0 - x) * dt + sigma * jnp.sqrt(dt) * noise


def ou_reset_done(x, done):
    return jnp.where(done[:, None], 0.0, x)


# ------------------------------------------------------------------ adaptive parameter noise
class ParamNoise(NamedTuple):
    sigma: jnp.ndarray  # current std of the parameter perturbation
    draw: Any  # standard-normal pytree shaped like the params with a leading axis of size `groups`
    distance: jnp.ndarray  # last measured action-space distance (for logging)


def standard_draw(key, params, groups: int):
    """``groups`` independent N(0, I) pytrees shaped like params, stacked on a leading axis."""
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.random.split(key, len(leaves))
    draws = [jax.random.normal(k, (groups,) + p.shape, p.dtype) for p, k in zip(leaves, keys)]
    return jax.tree.unflatten(treedef, draws)


def perturbed_params(noise: ParamNoise, params):
    """The acting copies: current params + sigma * draw, one per group."""
    return jax.tree.map(lambda p, d: p[None] + noise.sigma * d, params, noise.draw)


def param_noise_init(key, params, sigma: float, groups: int) -> ParamNoise:
    return ParamNoise(sigma=jnp.asarray(sigma, jnp.float32), draw=standard_draw(key, params, groups),
                      distance=jnp.zeros(()))


def action_distance(apply_fn, params, perturbed, obs):
    """sqrt(mean((mu_perturbed(s) - mu(s))^2)) over the states and all perturbed copies."""
    clean = apply_fn(params, obs)
    noisy = jax.vmap(lambda p: apply_fn(p, obs))(perturbed)
    return jnp.sqrt(jnp.mean(jnp.square(noisy - clean[None])))


def param_noise_adapt(noise: ParamNoise, apply_fn, params, obs, desired: float, factor: float,
                      times=1) -> ParamNoise:
    """Measure the current perturbation of the current params and adapt sigma ``times`` periods' worth."""
    distance = action_distance(apply_fn, params, perturbed_params(noise, params), obs)
    step = jnp.power(jnp.asarray(factor, jnp.float32), times)
    sigma = jnp.where(distance > desired, noise.sigma / step, noise.sigma * step)
    return noise._replace(sigma=sigma, distance=distance)


def param_noise_redraw(noise: ParamNoise, key, params, groups: int) -> ParamNoise:
    return noise._replace(draw=standard_draw(key, params, groups))


def grouped_apply(apply_fn, perturbed, obs, groups: int):
    """Act with each perturbed copy on its slice of envs: obs (num_envs, d) -> actions (num_envs, k)."""
    obs_g = obs.reshape((groups, obs.shape[0] // groups) + obs.shape[1:])
    act_g = jax.vmap(apply_fn)(perturbed, obs_g)
    return act_g.reshape((obs.shape[0],) + act_g.shape[2:])
