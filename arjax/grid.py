"""The evaluation's episodes and the robustness-grid kernel: one jitted function that plays every stacked
policy over relative mass x noise probability x episodes as one flat batch of envs.

- ``make_episode_return``: the reference definition of one evaluation episode;
- ``make_batch_return``: the same for P policies x C episodes in one batch (what every evaluation runs);
- ``make_grid_evaluator``: the paper's grids (``GRIDS``) over that batch, several grids in one call,
  chunked by ``lax.map`` past ``max_parallel`` episodes;
- ``make_policy`` / ``make_adversarial_policy``: a run's deterministic actor, or its joint policy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

if TYPE_CHECKING:
    from arjax.envs import VecEnv

# JAX is imported inside the functions: the command lines read GRIDS and check their input before it loads.

# The paper's grids: relative masses and noise probabilities, with the episodes per point.
MASS_GRID = tuple(np.round(np.r_[np.arange(0.5, 1.0, 0.05), np.arange(1.0, 2.0001, 0.1)], 4).tolist())
NOISE_GRID = tuple(np.round(np.arange(0.0, 0.5001, 0.05), 4).tolist())
MASS_NOISE_MASSES = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0)
GRIDS = {
    "mass": (MASS_GRID, (0.0,), 100),
    "noise": ((1.0,), NOISE_GRID, 100),
    "mass_noise": (MASS_NOISE_MASSES, NOISE_GRID, 10),
}


def grid_spec(name: str, masses=(), probs=(), episodes=None) -> tuple:
    """(masses, noise probabilities, episodes per point) of grid ``name``, each replaced where given; a name
    that is not one of GRIDS is the nominal point alone, at 10 episodes."""
    g_masses, g_probs, g_episodes = GRIDS.get(name, ((1.0,), (0.0,), 10))
    return tuple(masses or g_masses), tuple(probs or g_probs), int(episodes or g_episodes)


MAX_PARALLEL_EPISODES = 32768  # episodes in flight at once; ~0.6 GiB of Hopper MJX state on a GPU


class EvaluationError(ValueError):
    pass


def make_episode_return(env: VecEnv, policy: Callable) -> Callable:
    """``episode_return(params, key, mass, noise_prob) -> return`` of one episode from a fresh reset: the
    reference definition that ``make_batch_return`` runs in bulk.

    ``policy(params, obs, key) -> action``; the key lets a joint policy (e.g. a PR coin) draw randomness.
    W.p. ``noise_prob`` per step the action is replaced by U(-1, 1). The return counts the rewards up to and
    including the first done step; the episode is stepped on to the time limit (fixed-length scan) but
    later rewards are masked out.
    """
    import jax
    import jax.numpy as jnp

    from arjax.envs import perturb_action


    def episode_return(params, key, mass, noise_prob):
        k_reset, k_run = jax.random.split(key)
        state = env.reset_single(k_reset, jnp.asarray(mass, jnp.float32))

        def body(carry, k):
            state, alive, total = carry
            k_policy, k_noise = jax.random.split(k)
            action = perturb_action(k_noise, policy(params, state.obs, k_policy), noise_prob)
            state = env.step_single(state, action, mass)
            total = total + jnp.where(alive, state.reward, 0.0)  # where, not *, so a NaN after done is dropped
            alive = jnp.logical_and(alive, state.done < 0.5)
            return (state, alive, total), None

        init = (state, jnp.asarray(True), jnp.zeros((), jnp.float32))
        (_, _, total), _ = jax.lax.scan(body, init, jax.random.split(k_run, env.episode_length))
        return total

    return episode_return


PROGRESS_POINTS = 10  # progress callbacks per episode batch (see make_batch_return)


def make_batch_return(env: VecEnv, policy: Callable, on_progress: Optional[Callable] = None) -> Callable:
    """``batch_return(params, keys, mass, noise_prob, chunk=0) -> returns (P, C)``: ``make_episode_return``
    for P stacked policies x C episodes each, with the same keys giving the same returns.

    ``on_progress(chunk, steps_done)``, a host function, is called ``PROGRESS_POINTS`` times per batch
    from inside the compiled time scan (``jax.debug.callback``), so an evaluation that runs for an hour
    can say how far it is; ``chunk`` is passed through to it. It reads two scalars and changes no return.

    ``params`` has a leading policy axis P; ``keys`` (P, C, 2), ``mass`` and ``noise_prob`` (P, C). The
    P*C envs step as one flat batch, like training's: vmapping a single episode over nested (policy,
    grid point, episode) axes made XLA broadcast each mass's scaled model across the other axes and ran
    at half the env floor. After its first done an episode restarts from its initial state (its later
    rewards are masked anyway), so the batch keeps stepping upright robots, as training does, rather
    than fallen ones in contact.
    """
    import jax
    import jax.numpy as jnp

    from arjax.envs import perturb_action


    def batch_return(params, keys, mass, noise_prob, chunk=0):
        n_policies, n_episodes = keys.shape[:2]
        flat = lambda x: x.reshape((n_policies * n_episodes,) + x.shape[2:])
        keys, mass, noise_prob = flat(keys), flat(mass).astype(jnp.float32), flat(noise_prob)
        k_reset, k_run = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
        first = env.map_envs(env.reset_single, k_reset, mass)
        step_keys = jax.vmap(lambda k: jax.random.split(k, env.episode_length))(k_run)  # (P*C, T, 2)
        act = jax.vmap(jax.vmap(policy, in_axes=(None, 0, 0)), in_axes=(0, 0, 0))

        report_every = max(1, env.episode_length // PROGRESS_POINTS)

        def body(carry, xs):
            k, t = xs
            state, alive, total = carry
            if on_progress is not None:
                jax.lax.cond((t + 1) % report_every == 0, lambda: jax.debug.callback(on_progress, chunk, t + 1),
                             lambda: None)
            k_policy, k_noise = jnp.moveaxis(jax.vmap(jax.random.split)(k), 1, 0)
            action = act(params, state.obs.reshape(n_policies, n_episodes, -1),
                         k_policy.reshape(n_policies, n_episodes, -1)).reshape(n_policies * n_episodes, -1)
            action = jax.vmap(perturb_action)(k_noise, action, noise_prob)
            nxt = env.map_envs(env.step_single, state, action, mass)
            total = total + jnp.where(alive, nxt.reward, 0.0)  # where, not *, so a NaN after done is dropped
            done = nxt.done > 0.5
            alive = jnp.logical_and(alive, jnp.logical_not(done))
            restart = lambda f, x: jnp.where(done.reshape(done.shape + (1,) * (x.ndim - 1)), f, x)
            return (jax.tree.map(restart, first, nxt), alive, total), None

        n = n_policies * n_episodes
        init = (first, jnp.ones(n, bool), jnp.zeros(n, jnp.float32))
        xs = (jnp.swapaxes(step_keys, 0, 1), jnp.arange(env.episode_length))
        (_, _, total), _ = jax.lax.scan(body, init, xs)
        return total.reshape(n_policies, n_episodes)

    return batch_return


def make_grid_evaluator(env, policy, on_progress=None):
    """``evaluate(params, key, grids, episodes, max_parallel=None) -> [returns (P, M, N, E) per grid]``: one program.

    ``grids`` is a sequence of (masses (M,), probs (N,)) pairs and ``episodes`` the matching tuple of
    episode counts (static); several grids (the paper's ``mass`` and ``mass_noise``) run as one batch of
    one compiled call. Every policy is evaluated with the same keys (common random numbers), so
    differences between policies are not noise draws; a grid's keys come from ``key`` alone, so it
    gets the same keys whether run alone or beside others. The same call repeated is bit-identical, but
    a policy's place in the batch can change its rounding, and contact-rich envs can grow that into a
    different episode: on Ant on CPU, one set of policies moved within the batch changed 2-6% of its
    episodes, by less than their seeds' spread. ``params`` is any pytree with a leading policy
    axis P; ``policy(params_one, obs, key) -> action``. With ``max_parallel`` set and P x (all grids'
    points x episodes) above it, the items run as a ``lax.map`` over chunks: still one compiled call,
    with a bounded memory peak. ``on_progress(chunk, steps_done)`` is called from inside the call, ten
    times per chunk (see ``make_batch_return``).
    """
    import jax
    import jax.numpy as jnp

    from arjax.envs import map_chunks
    batch_return = make_batch_return(env, policy, on_progress)

    def grid_items(key, masses, probs, episodes):
        n_m, n_p = masses.shape[0], probs.shape[0]
        keys = jax.random.split(key, n_m * n_p * episodes)
        return keys, jnp.repeat(masses, n_p * episodes), jnp.tile(jnp.repeat(probs, episodes), n_m)

    def run_items(params, keys, mass, prob, max_parallel):
        n_policies, items = jax.tree.leaves(params)[0].shape[0], keys.shape[0]
        on_policies = lambda x: jnp.broadcast_to(x, (n_policies,) + x.shape)
        run = lambda k, m, q, chunk=0: batch_return(params, on_policies(k), on_policies(m), on_policies(q), chunk)
        n_chunks, per_chunk = chunking(n_policies, items, max_parallel)
        if n_chunks == 1:
            return run(keys, mass, prob)
        # map_chunks stacks items on the leading axis, so each chunk's (P, per_chunk) comes out transposed.
        return map_chunks(lambda i, k, m, q: run(k, m, q, i).T, per_chunk, keys, mass, prob).T

    def evaluate(params, key, grids, episodes, max_parallel=None):
        grids = [(jnp.asarray(m, jnp.float32), jnp.asarray(q, jnp.float32)) for m, q in grids]
        parts = [grid_items(key, m, q, e) for (m, q), e in zip(grids, episodes)]
        out = run_items(params, *(jnp.concatenate(x) for x in zip(*parts)), max_parallel)
        results, start = [], 0
        for (m, q), e in zip(grids, episodes):
            size = m.shape[0] * q.shape[0] * e
            results.append(out[:, start:start + size].reshape(out.shape[0], m.shape[0], q.shape[0], e))
            start += size
        return results

    return evaluate


def chunking(n_policies: int, items: int, max_parallel: Optional[int]):
    """(chunks, grid items per chunk) when at most ``max_parallel`` of P x items episodes may run at once."""
    if max_parallel is None or n_policies * items <= max_parallel:
        return 1, items
    per_chunk = max(1, max_parallel // n_policies)
    return -(-items // per_chunk), per_chunk


def call_size(n_policies: int, specs, max_parallel: Optional[int]):
    """(episodes, chunks, grid items per chunk) of one grid evaluator call over ``specs``, a (masses,
    probs, episodes) triple per grid: what ``evaluate_runs`` announces and its progress lines count."""
    items = sum(len(m) * len(q) * e for m, q, e in specs)
    return (n_policies * items, *chunking(n_policies, items, max_parallel))


def grid_names(grid) -> tuple:
    """"mass" or "mass,mass_noise" (or a sequence of names) -> the grid names, checked."""
    names = tuple(g for g in (grid.split(",") if isinstance(grid, str) else grid) if g)
    unknown = [g for g in names if g not in GRIDS and g != "custom"]
    if not names or unknown:
        raise EvaluationError(f"grid must be one or more of {sorted(GRIDS) + ['custom']}, got {grid!r}")
    return names


def make_policy(env, config):
    """policy((actor, obs_stats), obs, key) -> the deterministic action of a trained run."""
    from arjax.networks import networks_of
    from arjax.train import deterministic_policy
    nets = networks_of(config, env.obs_size, env.action_size)
    return deterministic_policy(nets.policy_apply, config)


def make_adversarial_policy(env, config):
    """policy((actor, adversary, obs_stats, alpha), obs, key): the run's joint policy under its own
    criterion (PR: the adversary acts w.p. alpha; NR: the mixed action), both un-noised."""
    from arjax import normalizer, robust
    from arjax.networks import networks_of
    nets = networks_of(config, env.obs_size, env.action_size)
    kind = config.method

    def policy(params, obs, key):
        actor, adversary, stats, alpha = params
        x = normalizer.normalize(stats, obs, config.obs_clip, config.obs_norm)
        return robust.executed_action(kind, alpha, nets.policy_apply(actor, x), nets.policy_apply(adversary, x), key)

    return policy
