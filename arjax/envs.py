"""brax environments as pure, batched functions with per-env mass scaling and a truncation-aware
auto-reset that keeps the final observation.

What mass scaling does. ``scale_mass(sys, m)`` multiplies every body's mass and inertia by m (MJX:
``body_mass``, ``body_inertia``; generalized/positional/spring: ``link.inertia.mass`` and ``.i``) and
divides the cached inverse weights ``body_invweight0``/``dof_invweight0`` by m. Scaling all masses and
inertias by m scales the joint-space mass matrix by m exactly, so the inverse weights (used by MJX's
constraint regularisation) scale exactly by 1/m where joint armature is zero; where armature is non-zero
(hopper's, walker's, cheetah's hinges) the 1/m rule is an approximation, since armature is not scaled.
Nothing else is recomputed: actuator gears, joint damping, friction and geometry are unchanged, so a
heavier robot is a weaker one.

Auto-reset. brax's wrapper overwrites the final observation of an episode with the reset one, which
makes bootstrapping on truncation impossible. ``step`` returns both: ``next_obs`` is the true s' of the
transition, and the state carries the reset observation. A done env restarts from its cached initial
state (as brax's wrapper does), so episode starts do not cost an extra forward pass per step.
"""

from __future__ import annotations

import contextlib
import functools
import io
import types
import warnings
from typing import Any, Callable, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp

from arjax.config import BRAX_ENVS, DEFAULT_BACKEND
from arjax.playground import PlaygroundEnv, is_playground, make_playground_env


class EnvState(NamedTuple):
    brax_state: Any  # batched brax State of the running episodes
    first_state: Any  # batched initial states, restored when an episode ends
    steps: jnp.ndarray  # (n,) int32 steps into the current episode
    mass: jnp.ndarray  # (n,) relative mass of each env
    episode_return: jnp.ndarray  # (n,) return of the running episode so far


class StepResult(NamedTuple):
    obs: jnp.ndarray  # s
    next_obs: jnp.ndarray  # s' of this transition (the final observation when the episode ended)
    reward: jnp.ndarray
    terminal: jnp.ndarray  # bool: the MDP terminated (no bootstrap)
    truncated: jnp.ndarray  # bool: the time limit ended the episode (bootstrap)
    done: jnp.ndarray  # terminal | truncated
    episode_return: jnp.ndarray  # return of the episode that ended here (valid where done)


class VecEnv(NamedTuple):
    name: str
    backend: str
    obs_size: int
    action_size: int
    episode_length: int
    reset: Callable  # (key, mass (n,)) -> EnvState
    step: Callable  # (EnvState, action (n, k), key[, member mass range]) -> (EnvState, StepResult)
    reset_single: Callable  # (key, mass) -> brax State, for evaluation rollouts
    step_single: Callable  # (brax State, action, mass) -> brax State
    map_envs: Callable  # (fn of one env, *batched args) -> batched result: vmap, chunked on CPU (cpu_env_batch_limit)


def _patch_swimmer_fluid():
    """brax 0.14.2's fluid model calls ``jnp.clip(x, a_min=...)``, a keyword jax has removed, so the
    swimmer crashes. Hand brax.fluid a jnp namespace whose clip accepts the old keywords."""
    from brax import fluid
    if getattr(fluid.jp, "_arjax_clip_shim", False):
        return
    shim = types.ModuleType("jnp_with_legacy_clip")
    shim.__dict__.update(jnp.__dict__)
    shim.clip = lambda x, a_min=None, a_max=None, **kw: jnp.clip(x, kw.pop("min", a_min), kw.pop("max", a_max))
    shim._arjax_clip_shim = True
    fluid.jp = shim


def make_brax_env(name: str, backend: str = "", ls_iterations: Optional[int] = None):
    """The unwrapped brax env, or a MuJoCo Playground env behind the same interface (arjax.playground).
    ``ls_iterations`` (opt-in) overrides MJX's line-search iterations."""
    if is_playground(name):
        if backend not in ("", "mjx"):
            raise ValueError(f"backend={backend!r}: a Playground env runs on MJX only")
        return make_playground_env(name, ls_iterations)
    if name not in BRAX_ENVS:
        raise ValueError(f"env={name!r}: must be one of {', '.join(BRAX_ENVS)}")
    # brax's import probes mujoco's optional warp backend and prints two "Failed to import warp" lines, and
    # every env build warns that brax is unmaintained: noise on every command, so both are kept quiet here.
    with contextlib.redirect_stdout(io.StringIO()):
        from brax import envs as brax_envs
    backend = backend or DEFAULT_BACKEND[name]
    if name == "swimmer":
        _patch_swimmer_fluid()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Brax System, piplines", category=UserWarning)
        env = brax_envs.get_environment(name, backend=backend)  # our names are brax's registry names
    if ls_iterations is not None:
        env.unwrapped.sys = env.sys.replace(opt=env.sys.opt.replace(ls_iterations=ls_iterations))
    return env


def mujoco_model(env):
    """The ``mujoco.MjModel`` behind ``make_brax_env``'s env: a brax System carries it, a Playground env
    holds it beside its MJX model."""
    return env.mj_model if isinstance(env, PlaygroundEnv) else env.sys.mj_model


def body_mask(model, names: Optional[Sequence[str]]):
    """(nbody,) 1.0 for the named bodies of ``model`` (a ``mujoco.MjModel``), 0.0 elsewhere; None means
    every body."""
    if names is None:
        return None
    import mujoco
    all_names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(model.nbody)]
    unknown = sorted(set(names) - set(all_names[1:]))
    if unknown:
        raise ValueError(f"bodies {unknown} not in this model; it has {all_names[1:]}")
    return jnp.asarray([1.0 if n in names else 0.0 for n in all_names], jnp.float32)


def scale_mass(sys, m, mask=None):
    """The system with every body's mass and inertia multiplied by m (see the module docstring).

    With ``mask`` (from ``body_mask``) only the masked bodies are scaled; their ``body_invweight0`` is
    divided by m, and ``dof_invweight0``, which mixes bodies, is left as it is (an approximation)."""
    # A brax System also carries each link's inertia for its generalized/positional/spring pipelines; a
    # Playground env's plain MJX model has no links.
    links = hasattr(sys, "link")
    if mask is None:
        fields = {"body_mass": sys.body_mass * m, "body_inertia": sys.body_inertia * m,
                  "body_invweight0": sys.body_invweight0 / m, "dof_invweight0": sys.dof_invweight0 / m}
        if links:
            fields.update({"link.inertia.mass": sys.link.inertia.mass * m, "link.inertia.i": sys.link.inertia.i * m})
        return sys.tree_replace(fields)
    factor = 1.0 + mask * (m - 1.0)  # per body, world included
    fields = {"body_mass": sys.body_mass * factor, "body_inertia": sys.body_inertia * factor[:, None],
              "body_invweight0": sys.body_invweight0 / factor[:, None]}
    if links:
        link_factor = factor[1:]  # brax links are the bodies without the world
        fields.update({"link.inertia.mass": sys.link.inertia.mass * link_factor,
                       "link.inertia.i": sys.link.inertia.i * link_factor[:, None, None]})
    return sys.tree_replace(fields)


def perturb_action(key, action, prob):
    """W.p. ``prob`` per env step, the whole action is replaced by U(-1, 1)^k."""
    k_coin, k_act = jax.random.split(key)
    coin = jax.random.uniform(k_coin, action.shape[:-1]) < prob
    random = jax.random.uniform(k_act, action.shape, minval=-1.0, maxval=1.0)
    return jnp.where(coin[..., None], random, action)


def _as_float32(state):
    # brax's reset gives float32 reward/done and its step weak-typed floats; fixing them keeps a jitted
    # step from recompiling on its second call.
    return state.replace(obs=state.obs.astype(jnp.float32), reward=jnp.asarray(state.reward, jnp.float32),
                         done=jnp.asarray(state.done, jnp.float32))


LAPACK_MIN_PARALLEL_WORK = 200_000  # jaxlib's kMinWorkPerTask for its CPU LAPACK batches, in flops


def cpu_env_batch_limit(nv: int) -> Optional[int]:
    """The most envs whose batched nv x nv Cholesky (MJX's mass matrix and Newton solver) jaxlib's CPU
    LAPACK runs inline; None for no limit. At ``LAPACK_MIN_PARALLEL_WORK`` flops (nv^3/3 per matrix) or
    more, the call splits its batch over XLA's CPU thread pool and blocks one of that pool's threads until
    the pieces finish; two such calls at once on a pool of two threads wait on each other for ever (seen on
    2 cores: 1,440 Walker2d envs hung in ``lapack_spotrf``, 512 ran). Below it nothing waits."""
    cost = nv ** 3 // 3
    return max(1, (LAPACK_MIN_PARALLEL_WORK - 1) // cost) if cost else None


def map_chunks(fn: Callable, size: int, *args):
    """``fn(chunk_index, *chunk)`` as a ``lax.map`` over the leading axis of ``args`` cut into chunks of
    ``size`` rows (the last padded with copies of the final row). ``fn`` returns pytrees with the chunk's
    rows on the leading axis; the result is their concatenation without the padding."""
    n = jax.tree.leaves(args)[0].shape[0]
    n_chunks = -(-n // size)
    pad = n_chunks * size - n
    chunk = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]).reshape((n_chunks, size) + x.shape[1:])
    out = jax.lax.map(lambda a: fn(a[0], *a[1:]), (jnp.arange(n_chunks), *jax.tree.map(chunk, args)))
    return jax.tree.map(lambda x: x.reshape((n_chunks * size,) + x.shape[2:])[:n], out)


def map_envs(fn: Callable, limit: Optional[int], *args):
    """``jax.vmap(fn)(*args)`` over the leading (env) axis; on a CPU backend with more envs than ``limit``
    the envs run as a ``lax.map`` over even chunks of at most ``limit`` (see ``cpu_env_batch_limit``). Each
    env's arithmetic is the same either way. A ``vmap`` around this (a sweep's members) multiplies the
    batch the factorisation sees: such callers pass a limit divided among the copies (``make_vec_env``'s
    ``parallel_copies``)."""
    n = jax.tree.leaves(args)[0].shape[0]
    if limit is None or n <= limit or jax.default_backend() != "cpu":
        return jax.vmap(fn)(*args)
    n_chunks = -(-n // limit)
    even_size = -(-n // n_chunks)
    return map_chunks(lambda _, *chunk: jax.vmap(fn)(*chunk), even_size, *args)


def make_vec_env(name: str, backend: str = "", episode_length: int = 1000,
                 ls_iterations: Optional[int] = None,
                 mass_range: Optional[Tuple[float, float]] = None,
                 scaled_bodies: Optional[Sequence[str]] = None, parallel_copies: int = 1) -> VecEnv:
    """Batched pure functions over one brax env. ``mass_range`` re-draws an env's mass from U(lo, hi)
    each time its episode ends (domain randomisation). ``scaled_bodies`` restricts the relative mass to
    the named bodies (e.g. ``("torso",)``); by default every body is scaled. ``parallel_copies`` is how
    many copies of ``reset``/``step`` a ``vmap`` around them runs at once (a sweep's members on one
    device): on a CPU their chunks shrink so that all copies together stay under
    ``cpu_env_batch_limit``. ``map_envs``, for one flat batch (the evaluation's), keeps the whole limit.
    The same arguments give the same object, so its jitted ``reset_single`` and ``step_single`` are traced
    once per process for each shape, however many programs call them (brax's Python tracing of one step
    takes about a second on a CPU)."""
    return _vec_env(name, backend, episode_length, ls_iterations,
                    None if mass_range is None else tuple(float(x) for x in mass_range),
                    None if scaled_bodies is None else tuple(scaled_bodies), parallel_copies)


@functools.lru_cache(maxsize=None)
def _vec_env(name: str, backend: str, episode_length: int, ls_iterations: Optional[int],
             mass_range: Optional[Tuple[float, float]], scaled_bodies: Optional[Tuple[str, ...]],
             parallel_copies: int) -> VecEnv:
    """``make_vec_env``'s env, built once per process for each set of arguments."""
    if parallel_copies < 1:
        raise ValueError(f"parallel_copies must be >= 1, got {parallel_copies}")
    env = make_brax_env(name, backend, ls_iterations)
    base_sys = env.sys
    mask = body_mask(mujoco_model(env), scaled_bodies)

    def with_sys(sys, fn, *args):
        # brax envs read self.sys; swap in this env's scaled system while tracing (brax's own
        # DomainRandomizationVmapWrapper does the same).
        unwrapped = env.unwrapped
        saved = unwrapped.sys
        unwrapped.sys = sys
        try:
            return fn(*args)
        finally:
            unwrapped.sys = saved

    # Jitted so that each is traced once per shape, not again by every program and every vmap that calls it.
    # The system and the mask are arguments, not closed over: a multi-process runtime refuses a jitted
    # function's closed-over arrays that it cannot address.
    @jax.jit
    def reset_with(sys, mask, key, mass):
        return _as_float32(with_sys(scale_mass(sys, mass, mask), env.reset, key))

    @jax.jit
    def step_with(sys, mask, state, action, mass):
        return _as_float32(with_sys(scale_mass(sys, mass, mask), env.step, state, action))

    reset_single = lambda key, mass: reset_with(base_sys, mask, key, mass)
    step_single = lambda state, action, mass: step_with(base_sys, mask, state, action, mass)

    limit = cpu_env_batch_limit(int(base_sys.nv))
    per_copy = None if limit is None else max(1, limit // parallel_copies)
    batched = lambda fn, *args: map_envs(fn, limit, *args)
    batched_per_copy = lambda fn, *args: map_envs(fn, per_copy, *args)
    shape = jax.eval_shape(reset_single, jax.random.PRNGKey(0), jnp.float32(1.0))
    obs_size = int(shape.obs.shape[-1])
    action_size = int(env.action_size)

    def reset(key, mass):
        mass = jnp.asarray(mass, jnp.float32)
        keys = jax.random.split(key, mass.shape[0])
        first = batched_per_copy(reset_single, keys, mass)
        n = mass.shape[0]
        return EnvState(brax_state=first, first_state=first, steps=jnp.zeros(n, jnp.int32), mass=mass,
                        episode_return=jnp.zeros(n, jnp.float32))

    def step(state: EnvState, action, key, member_mass_range=None):
        """``member_mass_range`` (lo, hi), traced, replaces ``mass_range``: one member's own in a program
        whose members randomise differently (train.make_trainer's ``mass_range_varies``); hi = 0 keeps
        every mass, since a valid range has lo > 0."""
        nxt = batched_per_copy(step_single, state.brax_state, action, state.mass)
        steps = state.steps + 1
        terminal = nxt.done > 0.5
        truncated = jnp.logical_and(steps >= episode_length, jnp.logical_not(terminal))
        done = jnp.logical_or(terminal, truncated)
        ep_return = state.episode_return + nxt.reward

        def pick(reset_leaf, run_leaf):
            d = done.reshape(done.shape + (1,) * (run_leaf.ndim - 1))
            return jnp.where(d, reset_leaf, run_leaf)

        restarted = jax.tree.map(pick, state.first_state, nxt)
        mass = state.mass
        bounds = member_mass_range if member_mass_range is not None else mass_range
        if bounds is not None:  # each env whose episode ended draws its next mass
            lo, hi = bounds[0], bounds[1]
            fresh = jax.random.uniform(key, mass.shape, minval=lo, maxval=hi)
            mass = jnp.where(jnp.logical_and(done, hi > 0), fresh, mass)
        new_state = EnvState(brax_state=restarted, first_state=state.first_state,
                             steps=jnp.where(done, 0, steps), mass=mass,
                             episode_return=jnp.where(done, 0.0, ep_return))
        result = StepResult(obs=state.brax_state.obs, next_obs=nxt.obs, reward=nxt.reward, terminal=terminal,
                            truncated=truncated, done=done, episode_return=ep_return)
        return new_state, result

    return VecEnv(name=name, backend=backend or DEFAULT_BACKEND.get(name, "mjx"), obs_size=obs_size,
                  action_size=action_size, episode_length=episode_length, reset=reset, step=step,
                  reset_single=reset_single, step_single=step_single, map_envs=batched)


