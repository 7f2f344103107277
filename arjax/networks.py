"""Flax modules for the actor, the adversary and the critic, and their init/apply as pure functions.

The actor and the adversary share one architecture (the paper trains two copies of DDPG's actor).
Parameters are plain pytrees; inputs are already-normalised observations.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATIONS = {"tanh": nn.tanh, "relu": nn.relu, "elu": nn.elu, "silu": nn.silu}
# DDPG's final-layer initialisation keeps the initial policy and Q near zero.
_FINAL_INIT = nn.initializers.uniform(scale=6e-3)


def _final_dense(features: int) -> nn.Dense:
    return nn.Dense(features, kernel_init=lambda k, s, d: _FINAL_INIT(k, s, d) - 3e-3,
                    bias_init=lambda k, s, d: _FINAL_INIT(k, s, d) - 3e-3)


class Policy(nn.Module):
    """s -> a in [-1, 1]^d."""
    action_size: int
    hidden: Sequence[int]
    activation: Callable

    @nn.compact
    def __call__(self, obs):
        x = obs
        for width in self.hidden:
            x = self.activation(nn.Dense(width)(x))
        return jnp.tanh(_final_dense(self.action_size)(x))


class Critic(nn.Module):
    """(s, a) -> Q(s, a), with optional LayerNorm after each hidden layer (as the published critic); with
    ``atoms`` > 0, (s, a) -> the logits of the return distribution over that many atoms."""
    hidden: Sequence[int]
    activation: Callable
    layer_norm: bool
    atoms: int = 0

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.Dense(width)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = self.activation(x)
        if self.atoms:
            return _final_dense(self.atoms)(x)
        return _final_dense(1)(x)[..., 0]


class Networks(NamedTuple):
    """init/apply pairs; apply functions are pure: apply(params, inputs...)."""
    policy_init: Callable
    policy_apply: Callable
    critic_init: Callable
    critic_apply: Callable


def make_networks(obs_size: int, action_size: int, hidden: Sequence[int], activation: str,
                  critic_layer_norm: bool, critic_hidden: Sequence[int] | None = None,
                  twin_critic: bool = False, critic_atoms: int = 0) -> Networks:
    """``twin_critic``: two independent critics (TD3), their params stacked on a leading axis of 2 and
    applied in one vmapped pass, so critic_apply returns (2, batch) instead of (batch,). ``critic_atoms`` >
    0: a categorical critic, whose critic_apply returns logits with a trailing axis of that size."""
    act = ACTIVATIONS[activation]
    policy = Policy(action_size=action_size, hidden=tuple(hidden), activation=act)
    critic = Critic(hidden=tuple(critic_hidden or hidden), activation=act, layer_norm=critic_layer_norm,
                    atoms=critic_atoms)
    dummy_obs = jnp.zeros((1, obs_size))
    dummy_act = jnp.zeros((1, action_size))
    critic_init = lambda key: critic.init(key, dummy_obs, dummy_act)
    critic_apply = critic.apply
    if twin_critic:
        critic_init = lambda key: jax.vmap(lambda k: critic.init(k, dummy_obs, dummy_act))(jax.random.split(key))
        critic_apply = jax.vmap(critic.apply, in_axes=(0, None, None))
    return Networks(policy_init=lambda key: policy.init(key, dummy_obs), policy_apply=policy.apply,
                    critic_init=critic_init, critic_apply=critic_apply)


def networks_of(config, obs_size: int, action_size: int) -> Networks:
    """The networks a Config trains."""
    return make_networks(obs_size, action_size, config.hidden, config.activation, config.critic_layer_norm,
                         config.critic_hidden, config.backbone == "td3", config.critic_atoms)


def soft_update(target, online, tau):
    """Polyak averaging: target <- tau * online + (1 - tau) * target."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)
