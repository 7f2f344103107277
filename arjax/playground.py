"""MuJoCo Playground envs (the optional ``playground`` package) behind the brax env interface that
arjax.envs steps: ``--env playground:CartpoleBalance``.

A Playground env is an MJX env like brax's, minus brax's System: its physics is ``mjx_model`` (an
``mujoco.mjx.Model``), and its ``reset(key)`` and ``step(state, action)`` return a State with ``obs``,
``reward`` and ``done``. ``PlaygroundEnv`` gives it the two things arjax.envs reads besides those: ``sys``,
which arjax.envs swaps for a mass-scaled model while tracing (the env reads ``self.mjx_model``), and
``mj_model``, for body names. Playground's own default physics is MuJoCo Warp; the adapter asks for
MJX's JAX implementation, which vmaps over per-env models like brax's MJX pipeline. An env whose
observation is a dict is seen through its ``"state"`` entry, the policy's observation in brax's trainers.
Envs that load robots from mujoco_menagerie need a copy of it on disk, which Playground fetches itself.
"""

from __future__ import annotations

import contextlib
import io
from typing import Optional, Tuple

from arjax.config import PLAYGROUND_PREFIX as PREFIX

OBS_KEY = "state"


def is_playground(env_name: str) -> bool:
    return env_name.startswith(PREFIX)


def _registry():
    """Playground's registry, or an ImportError naming the install line."""
    try:
        # Playground's import probes GPU backends and prints about what it finds: noise on every command.
        with contextlib.redirect_stdout(io.StringIO()):
            from mujoco_playground import registry
    except ImportError as exc:
        raise ImportError(f"a MuJoCo Playground env needs the playground package, which is not installed "
                          f"({exc}): pip install 'arjax[playground]'") from None
    return registry


def env_names() -> Tuple[str, ...]:
    """Every env of the installed Playground's registry, prefixed as arjax names them."""
    return tuple(PREFIX + name for name in _registry().ALL_ENVS)


def name_error(env_name: str) -> Optional[str]:
    """Why ``env_name`` names no Playground env that can be built here, in one line; None if it names one."""
    try:
        names = env_names()
    except ImportError as exc:
        return str(exc)
    if env_name not in names:
        return f"not in Playground's registry of {len(names)} envs (e.g. {', '.join(names[:4])})"
    return None


class PlaygroundEnv:
    """A Playground env seen as a brax env: ``sys`` is its MJX model, and a dict observation is its
    ``"state"`` entry."""

    def __init__(self, env):
        self._env = env
        self.mj_model = env.mj_model
        self.action_size = int(env.action_size)
        self.dt = float(env.dt)

    @property
    def unwrapped(self):
        return self

    @property
    def sys(self):
        return self._env._mjx_model

    @sys.setter
    def sys(self, model):
        self._env._mjx_model = model  # the attribute behind Playground's ``mjx_model`` property

    def _policy_obs(self, state):
        if isinstance(state.obs, dict):
            if OBS_KEY not in state.obs:
                raise ValueError(f"this Playground env's observation is a dict without a {OBS_KEY!r} entry "
                                 f"(it has {sorted(state.obs)}); arjax needs one array to act on")
            return state.replace(obs=state.obs[OBS_KEY])
        return state

    def reset(self, key):
        return self._policy_obs(self._env.reset(key))

    def step(self, state, action):
        return self._policy_obs(self._env.step(state, action))


def make_playground_env(env_name: str, ls_iterations: Optional[int] = None) -> PlaygroundEnv:
    """The Playground env ``env_name`` (``playground:<registry name>``) on MJX's JAX implementation."""
    problem = name_error(env_name)
    if problem:
        raise ValueError(f"env={env_name!r}: {problem}")
    registry, name = _registry(), env_name[len(PREFIX):]
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            env = registry.load(name, config_overrides={"impl": "jax"})
    except Exception as exc:  # e.g. a robot from mujoco_menagerie that could not be fetched
        raise RuntimeError(f"Playground could not build {name}: {type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    wrapped = PlaygroundEnv(env)
    if ls_iterations is not None:
        wrapped.sys = wrapped.sys.replace(opt=wrapped.sys.opt.replace(ls_iterations=ls_iterations))
    return wrapped
