"""The env layer: auto-reset keeps the final observation, truncation vs termination, mass scaling,
the random-action perturbation, and the swimmer workaround."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arjax.envs import make_vec_env, perturb_action, scale_mass
from arjax.grid import make_episode_return


@functools.lru_cache(maxsize=None)
def pendulum(episode_length=5):
    return make_vec_env("inverted_pendulum", "mjx", episode_length)


def test_truncation_keeps_final_observation_and_is_not_terminal():
    env = pendulum(5)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0), jnp.ones(3))  # MJX run eagerly takes minutes on a CPU
    zeros = jnp.zeros((3, env.action_size))
    step, step_single = jax.jit(env.step), jax.jit(env.step_single)
    # Reference: step the unbatched env by hand (no reset logic).
    ref = jax.tree.map(lambda x: x[0], state.brax_state)
    for t in range(5):
        state, res = step(state, zeros, jax.random.PRNGKey(t))
        ref = step_single(ref, zeros[0], 1.0)
    assert bool(jnp.all(res.truncated)) and not bool(jnp.any(res.terminal)) and bool(jnp.all(res.done))
    np.testing.assert_allclose(res.next_obs[0], ref.obs, rtol=1e-5, atol=1e-6)  # the true final s'
    # The state now holds the reset observation, which differs from the final one.
    np.testing.assert_allclose(state.brax_state.obs, state.first_state.obs)
    assert not np.allclose(res.next_obs, state.brax_state.obs)
    assert np.all(np.asarray(state.steps) == 0)
    np.testing.assert_allclose(res.episode_return, 5.0)  # the pendulum pays 1 per step


def test_termination_is_terminal_and_resets():
    env = pendulum(1000)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0), jnp.ones(2))
    push = jnp.ones((2, env.action_size))  # full force one way: the pole falls
    step = jax.jit(env.step)
    terminal_seen = False
    for t in range(200):
        prev_steps = np.asarray(state.steps)
        state, res = step(state, push, jax.random.PRNGKey(t))
        if bool(res.terminal[0]):
            terminal_seen = True
            assert not bool(res.truncated[0])
            assert abs(float(res.next_obs[0, 1])) > 0.2  # the final obs shows the fallen pole
            assert float(res.episode_return[0]) == pytest.approx(prev_steps[0] + 1)
            assert int(state.steps[0]) == 0
            break
    assert terminal_seen


def test_an_ended_episode_redraws_its_mass_from_the_range():
    """Domain randomisation: an env whose episode ends draws its next mass from U(lo, hi) with the step's key,
    from the env's own range or a member's (a traced range; hi = 0 keeps every mass), and the others keep theirs."""
    env = make_vec_env("inverted_pendulum", "mjx", 2, mass_range=(0.5, 2.0))
    step = jax.jit(env.step)
    zeros, key = jnp.zeros((3, env.action_size)), jax.random.PRNGKey(7)
    for member_range, drawn_from in ((None, (0.5, 2.0)), (jnp.array([0.8, 1.2]), (0.8, 1.2)),
                                     (jnp.array([0.0, 0.0]), None)):
        state = jax.jit(env.reset)(jax.random.PRNGKey(0), jnp.full(3, 1.5))
        state, res = step(state, zeros, jax.random.PRNGKey(1), member_range)
        assert not bool(jnp.any(res.done)) and np.all(np.asarray(state.mass) == 1.5)  # no episode ended yet
        state, res = step(state, zeros, key, member_range)
        assert bool(jnp.all(res.done))
        mass = np.asarray(state.mass)
        if drawn_from is None:
            assert np.all(mass == 1.5)
        else:
            lo, hi = drawn_from
            u = np.asarray(jax.random.uniform(key, (3,)), np.float64)  # U(lo, hi) as lo + (hi - lo) * U(0, 1)
            np.testing.assert_allclose(mass, lo + (hi - lo) * u, rtol=1e-6)
            assert np.all((lo <= mass) & (mass <= hi)) and len(set(mass.tolist())) == 3


def test_perturb_action_extremes():
    a = jnp.full((1000, 2), 0.5)
    np.testing.assert_array_equal(perturb_action(jax.random.PRNGKey(0), a, 0.0), a)
    replaced = perturb_action(jax.random.PRNGKey(0), a, 1.0)
    assert not np.any(np.isclose(replaced, 0.5)) and np.all(np.abs(replaced) <= 1)
    frac = np.mean(np.any(perturb_action(jax.random.PRNGKey(1), a, 0.3) != 0.5, axis=1))
    assert abs(frac - 0.3) < 0.05


def test_scale_mass_fields():
    env = pendulum(5)
    from arjax.envs import make_brax_env
    sys = make_brax_env("inverted_pendulum", "mjx").sys
    scaled = scale_mass(sys, 2.0)
    np.testing.assert_allclose(scaled.body_mass, 2 * sys.body_mass)
    np.testing.assert_allclose(scaled.body_inertia, 2 * sys.body_inertia)
    np.testing.assert_allclose(scaled.link.inertia.mass, 2 * sys.link.inertia.mass)
    np.testing.assert_allclose(scaled.dof_invweight0, sys.dof_invweight0 / 2)
    assert env.obs_size == 4


def test_hopper_mass_changes_torso_height_monotonically():
    """Under one fixed action sequence, the torso height trajectory moves monotonically with mass."""
    env = make_vec_env("hopper", "mjx", 1000)
    masses = jnp.array([0.5, 0.75, 1.0, 1.5, 2.0])

    def heights(m):
        s = env.reset_single(jax.random.PRNGKey(0), m)

        def body(s, t):
            a = jnp.array([1.0, -1.0, 1.0]) * jnp.where(t < 10, 1.0, -1.0)
            s = env.step_single(s, a, m)
            return s, s.pipeline_state.q[1]

        return jax.lax.scan(body, s, jnp.arange(20))[1]

    h = np.asarray(jax.jit(jax.vmap(heights))(masses))
    mid = h[:, 8:20].mean(axis=1)
    gaps = np.diff(mid)
    assert np.all(gaps > 1e-4) or np.all(gaps < -1e-4), mid


def test_episode_return_masks_after_done():
    env = pendulum(1000)
    push = lambda params, obs, key: jnp.ones(env.action_size) * params
    ret = make_episode_return(env, push)
    r_push = float(jax.jit(ret)(1.0, jax.random.PRNGKey(0), 1.0, 0.0))
    assert 1 <= r_push < 100  # fell early; later steps masked even though the scan runs 1000 steps
    # Reference: count steps to the first done by hand.
    s, n = jax.jit(env.reset_single)(jax.random.split(jax.random.PRNGKey(0))[0], jnp.float32(1.0)), 0
    step = jax.jit(env.step_single)
    while True:
        s = step(s, jnp.ones(env.action_size), 1.0)
        n += 1
        if float(s.done) > 0.5:
            break
    assert r_push == n


def test_swimmer_steps_with_the_fluid_workaround():
    env = make_vec_env("swimmer", "", 1000)
    assert env.backend == "generalized"
    state = jax.jit(env.reset)(jax.random.PRNGKey(0), jnp.array([1.0, 2.0]))
    state, res = jax.jit(env.step)(state, jnp.ones((2, env.action_size)) * 0.5, jax.random.PRNGKey(1))
    assert np.all(np.isfinite(res.next_obs)) and np.all(np.isfinite(res.reward))


def test_per_body_scaling():
    """Scaling only the torso changes the hopper's dynamics, differently from scaling every body; a
    mask over every body is exactly the uniform scaling of masses and inertias."""
    from arjax.envs import body_mask, make_brax_env
    sys = make_brax_env("hopper", "mjx").sys
    torso = scale_mass(sys, 2.0, body_mask(sys.mj_model, ("torso",)))
    np.testing.assert_allclose(torso.body_mass, sys.body_mass * np.array([1, 2, 1, 1, 1]))
    np.testing.assert_allclose(torso.link.inertia.mass, sys.link.inertia.mass * np.array([2, 1, 1, 1]))
    np.testing.assert_allclose(torso.body_inertia[2:], sys.body_inertia[2:])
    every = scale_mass(sys, 2.0, body_mask(sys.mj_model, ("torso", "thigh", "leg", "foot")))
    uniform = scale_mass(sys, 2.0)
    np.testing.assert_allclose(every.body_mass, uniform.body_mass)
    np.testing.assert_allclose(every.link.inertia.i, uniform.link.inertia.i)
    with pytest.raises(ValueError, match="head"):
        body_mask(sys.mj_model, ("head",))


def test_cpu_env_batch_limit_keeps_lapack_batches_inline():
    """jaxlib's CPU LAPACK splits a batch of nv x nv Cholesky factorisations over the thread pool once
    batch * nv^3 / 3 reaches 200,000 flops; the limit is the largest batch below that."""
    from arjax.envs import LAPACK_MIN_PARALLEL_WORK, cpu_env_batch_limit
    for nv in (6, 9, 14, 23):  # hopper, walker2d/halfcheetah, ant, humanoid
        cost, limit = nv ** 3 // 3, cpu_env_batch_limit(nv)
        assert limit * cost < LAPACK_MIN_PARALLEL_WORK <= (limit + 1) * cost, nv
    assert cpu_env_batch_limit(9) == 823  # 824 envs parallelised, seen with a breakpoint on a 2-core run
    assert cpu_env_batch_limit(1) is None  # 1/3 flop rounds to 0: never split


def test_map_envs_in_chunks_equals_one_vmap():
    """Seven envs in chunks of at most three (3 chunks of 3, the last padded) step exactly as one vmap."""
    from arjax.envs import map_envs
    env = pendulum(50)
    keys = jax.random.split(jax.random.PRNGKey(2), 7)
    mass = jnp.linspace(0.5, 2.0, 7)
    state = jax.jit(jax.vmap(env.reset_single))(keys, mass)
    action = jax.random.uniform(jax.random.PRNGKey(3), (7, env.action_size), minval=-1, maxval=1)
    whole = jax.jit(lambda s, a, m: jax.vmap(env.step_single)(s, a, m))(state, action, mass)
    chunked_fn = jax.jit(lambda s, a, m: map_envs(env.step_single, 3, s, a, m))
    chunked = chunked_fn(state, action, mass)
    assert jax.tree.structure(chunked) == jax.tree.structure(whole)
    for c, w in zip(jax.tree.leaves(chunked), jax.tree.leaves(whole)):
        assert c.shape == w.shape
        np.testing.assert_array_equal(np.asarray(c), np.asarray(w))
    assert "while" in chunked_fn.lower(state, action, mass).as_text()  # it ran as a lax.map over chunks


def largest_cholesky_batch(env, copies=2, n=500) -> int:
    """The most matrices any one CPU LAPACK Cholesky call factorises in ``env.step`` vmapped over
    ``copies`` copies of ``n`` envs (read from the lowered program)."""
    import math
    import re
    keys = jax.random.split(jax.random.PRNGKey(0), copies)
    states = jax.eval_shape(jax.vmap(env.reset), keys, jnp.ones((copies, n)))
    lowered = jax.jit(jax.vmap(env.step)).lower(states, jnp.zeros((copies, n, env.action_size)), keys)
    shapes = re.findall(r"custom_call @lapack_spotrf_ffi\(.*?: \(tensor<([0-9x]+)xf32>\)", lowered.as_text())
    return max(math.prod(int(d) for d in shape.split("x")[:-2]) for shape in shapes)


def test_parallel_copies_shrink_the_cpu_chunks_of_a_vmapped_step():
    """A sweep vmaps reset/step over its members, which multiplies the batch jaxlib's LAPACK sees: two
    copies of 500 Walker2d envs (1,000 matrices at once, over the 823 limit) step in chunks when the env
    is told of the copies."""
    from arjax.envs import cpu_env_batch_limit, make_vec_env
    largest = {copies: largest_cholesky_batch(make_vec_env("walker2d", "mjx", 50, parallel_copies=copies))
               for copies in (1, 2)}
    assert largest[1] == 1000  # one vmap of 500 is under the limit, but two copies of it are not
    assert largest[2] <= cpu_env_batch_limit(9)
    # The sweep's trainer for 2 members per device is told of them.
    from arjax.config import CPU
    from arjax.sweep import population_trainer
    env = population_trainer(CPU.replace(env="walker2d", episode_length=50), 2).env
    assert largest_cholesky_batch(env) <= cpu_env_batch_limit(9)
    with pytest.raises(ValueError, match="parallel_copies"):
        make_vec_env("walker2d", "mjx", 50, parallel_copies=0)


def test_every_brax_env_is_accepted_and_its_masses_scale():
    """BRAX_ENVS is brax's registry less its test env "fast" (which has no physical system); every env beyond
    the paper's seven validates, builds and scales its masses, and reacher (the cheapest to trace) traces a
    scaled reset and a step (no compile)."""
    import contextlib
    import io

    from arjax.config import BRAX_ENVS, ENVS, Config, validate
    from arjax.envs import make_brax_env
    with contextlib.redirect_stdout(io.StringIO()):
        from brax import envs as brax_envs
    assert sorted(BRAX_ENVS) == sorted(set(brax_envs._envs) - {"fast"})
    for name in BRAX_ENVS[len(ENVS):]:
        validate(Config(env=name))
        sys = make_brax_env(name).sys
        np.testing.assert_allclose(scale_mass(sys, 1.5).body_mass, 1.5 * sys.body_mass, err_msg=name)
    env = make_vec_env("reacher", "", 50)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0), jnp.full((3,), 1.5))
    _, res = jax.eval_shape(env.step, state, jnp.zeros((3, env.action_size)), jax.random.PRNGKey(1))
    assert res.next_obs.shape == (3, env.obs_size) and env.action_size == 2


def test_an_env_is_one_object_per_set_of_arguments_and_its_step_is_traced_once_per_shape(monkeypatch):
    """make_vec_env's memo: the same arguments (a mass range as a list or a tuple alike) give the same env,
    whose jitted step a second program reuses without running brax's Python again; other arguments give
    another env."""
    from brax.envs.inverted_pendulum import InvertedPendulum
    calls, real = [], InvertedPendulum.step
    monkeypatch.setattr(InvertedPendulum, "step", lambda self, *args: calls.append(1) or real(self, *args))
    env = make_vec_env("inverted_pendulum", "spring", 37, mass_range=(0.5, 1.5))
    assert make_vec_env("inverted_pendulum", "spring", 37, mass_range=[0.5, 1.5]) is env
    assert make_vec_env("inverted_pendulum", "spring", 38, mass_range=(0.5, 1.5)) is not env
    assert make_vec_env("inverted_pendulum", "spring", 37, mass_range=(0.5, 2.0)) is not env
    state = env.reset(jax.random.PRNGKey(0), jnp.ones(2))
    action = jnp.zeros((2, env.action_size))
    jax.make_jaxpr(lambda s: env.step(s, action, jax.random.PRNGKey(1)))(state)
    assert len(calls) == 1
    second = jax.jit(lambda s, a: env.step(s, a, jax.random.PRNGKey(2))[1].reward)  # another program
    np.testing.assert_array_equal(second(state, action), second(state, action))
    assert len(calls) == 1
