"""The td3 backbone against float64 NumPy references: the twin minimum of each criterion's target, clipped
smoothing noise, the summed twin loss, the delayed update counts; and alpha = 0 under every criterion and
backbone giving exactly the non-robust target and actor gradient."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arjax import robust
from arjax.config import CPU, validate
from arjax.train import make_trainer
from test_train import adam_count
from test_update_order import random_batches, random_state

TOL = dict(rtol=2e-5, atol=2e-6)
B, S, K = 9, 4, 3


def twin_quadratic_q(W, c):
    """Two critics Q_i(s, a) = -|a - W_i s|^2 + c_i.s, returning (2, batch) like a twin critic."""
    def q(obs, act):
        return jnp.stack([-jnp.sum((act - obs @ W[i].T) ** 2, axis=-1) + obs @ c[i] for i in range(2)])

    def q_np(obs, act, i):
        return -np.sum((act - obs @ W[i].T) ** 2, axis=-1) + obs @ c[i]
    return q, q_np


@pytest.fixture
def problem():
    rng = np.random.default_rng(3)
    W, c = rng.normal(size=(2, K, S)), rng.normal(size=(2, S))
    next_obs = rng.normal(size=(B, S))
    a, abar = np.tanh(rng.normal(size=(B, K))), np.tanh(rng.normal(size=(B, K)))
    reward, discount = rng.normal(size=B), (rng.random(B) > 0.3).astype(np.float64)
    return W, c, next_obs, a, abar, reward, discount


@pytest.mark.parametrize("alpha", [0.0, 0.1, 0.6])
def test_twin_targets_bootstrap_the_minimum_of_each_twins_criterion_value(problem, alpha):
    W, c, next_obs, a, abar, reward, discount = problem
    q, q_np = twin_quadratic_q(W, c)
    g = 0.95
    pr_v = [(1 - alpha) * q_np(next_obs, a, i) + alpha * q_np(next_obs, abar, i) for i in range(2)]
    nr_v = [q_np(next_obs, (1 - alpha) * a + alpha * abar, i) for i in range(2)]
    dd_v = [q_np(next_obs, a, i) for i in range(2)]
    for kind, v in (("pr", pr_v), ("nr", nr_v), ("baseline", dd_v)):
        got = robust.critic_target(kind, alpha, g, reward, discount, q, next_obs, a, abar, twin=True)
        np.testing.assert_allclose(got, reward + g * discount * np.minimum(*v), **TOL)
    # The PR minimum is taken of each twin's whole bracket, not of each action's value separately.
    separate = (1 - alpha) * np.minimum(q_np(next_obs, a, 0), q_np(next_obs, a, 1)) + alpha * np.minimum(
        q_np(next_obs, abar, 0), q_np(next_obs, abar, 1))
    if 0 < alpha < 1:
        got = robust.critic_target("pr", alpha, g, reward, discount, q, next_obs, a, abar, twin=True)
        assert not np.allclose(got, reward + g * discount * separate, **TOL)


def test_twin_targets_of_stacked_batches_keep_their_batch_axis(problem):
    W, c, next_obs, a, abar, reward, discount = problem
    q, _ = twin_quadratic_q(W, c)
    stack = lambda x: jnp.stack([x, x[::-1]])
    both = robust.critic_target("pr", 0.2, 0.9, stack(reward), stack(discount), q, stack(next_obs), stack(a),
                                stack(abar), twin=True)
    first = robust.critic_target("pr", 0.2, 0.9, reward, discount, q, next_obs, a, abar, twin=True)
    assert both.shape == (2, B)
    np.testing.assert_allclose(both[0], first, **TOL)
    np.testing.assert_allclose(both[1], first[::-1], **TOL)


def test_twin_loss_sums_the_twins_mean_squared_errors(problem):
    W, c, next_obs, a, _, reward, _ = problem
    q, q_np = twin_quadratic_q(W, c)
    got = robust.critic_loss(q, next_obs, a, reward)
    ref = sum(np.mean((q_np(next_obs, a, i) - reward) ** 2) for i in range(2))
    np.testing.assert_allclose(got, ref, **TOL)


@pytest.mark.parametrize("noise,clip", [(0.2, 0.5), (5.0, 0.3), (0.0, 0.5)])
def test_smoothing_noise_is_clipped_then_the_action(noise, clip):
    key = jax.random.PRNGKey(7)
    a = np.tanh(np.random.default_rng(1).normal(size=(64, K)) * 2)
    got = np.asarray(robust.smoothed(key, jnp.asarray(a, jnp.float32), noise, clip))
    eps = np.clip(noise * np.asarray(jax.random.normal(key, a.shape), np.float64), -clip, clip)
    np.testing.assert_allclose(got, np.clip(a + eps, -1, 1), **TOL)
    assert np.all(np.abs(got - a) <= clip + 1e-6)


# ------------------------------------------------------------------ the trainer
TINY = validate(CPU.replace(env="inverted_pendulum", backend="spring", num_envs=4, batch_size=16, hidden=(8, 8),
                            critic_hidden=(16, 8), steps_per_epoch=3, learning_starts=32, param_groups=2,
                            eval_envs=2, replay_capacity=512, ratio=3, rounds_per_step=2, episode_length=50,
                            backbone="td3", policy_delay=2))


@functools.lru_cache(maxsize=None)
def compiled(config):
    trainer = make_trainer(config)
    start = jax.jit(lambda key, alpha: trainer.prefill(trainer.init(key, alpha)))
    return trainer, start, jax.jit(trainer.epoch)


@pytest.mark.parametrize("method,flipped", [("nr", True), ("baseline", False)])
def test_delayed_updates_are_counted(method, flipped):
    """Per round: policy_delay critic updates before each of the N major and the 1 minor policy updates."""
    c = TINY.replace(method=method, flipped=flipped)
    trainer, start, epoch = compiled(c)
    ts, _ = epoch(start(jax.random.PRNGKey(0), 0.1))
    rounds = c.steps_per_epoch * c.rounds_per_step
    d = c.policy_delay
    if method == "baseline":
        actor, adversary, critic = rounds, 0, rounds * d
    else:
        major, minor = rounds * c.ratio, rounds
        actor, adversary = (minor, major) if flipped else (major, minor)
        critic = rounds * (c.ratio + 1) * d
    assert int(ts.grad_steps) == critic == c.critic_updates // c.epochs
    assert adam_count(ts.critic_opt) == critic
    assert adam_count(ts.actor_opt) == actor
    assert adam_count(ts.adversary_opt) == adversary
    assert jax.tree.leaves(ts.critic)[0].shape[0] == 2  # twin critics stacked


@pytest.mark.parametrize("backbone", ["ddpg", "td3"])
def test_alpha_zero_gives_the_non_robust_target_and_actor_gradient(backbone):
    """At alpha = 0 the PR and NR critic targets equal DDPG's bit for bit, with the same smoothing draws
    under td3, and the actor's gradient of each criterion equals DDPG's."""
    base = TINY.replace(backbone=backbone)
    trainers = {m: make_trainer(base.replace(method=m)) for m in ("pr", "nr", "baseline")}
    env = trainers["pr"].env
    # Targets, adversary and normaliser apart from their initial values, and a batch of random transitions.
    ts = random_state(trainers["pr"], jax.random.PRNGKey(0))._replace(alpha=jnp.asarray(0.0, jnp.float32))
    batch = jax.tree.map(lambda x: x[0], random_batches(env, 1, base.batch_size))
    key = jax.random.PRNGKey(2)
    targets = {m: np.asarray(jax.jit(t.critic_targets)(ts, batch, key)) for m, t in trainers.items()}
    grads = {m: jax.jit(functools.partial(actor_gradient, base.replace(method=m), env))(ts, batch) for m in trainers}
    np.testing.assert_array_equal(targets["pr"], targets["baseline"])
    np.testing.assert_array_equal(targets["nr"], targets["baseline"])
    for method in ("pr", "nr"):
        for g, ref in zip(jax.tree.leaves(grads[method]), jax.tree.leaves(grads["baseline"])):
            np.testing.assert_allclose(np.asarray(g), np.asarray(ref), rtol=1e-6, atol=1e-9)
    assert any(float(jnp.abs(g).max()) > 0 for g in jax.tree.leaves(grads["baseline"]))
    # and at alpha > 0 both criteria move away from DDPG's target
    robust_ts = ts._replace(alpha=jnp.asarray(0.3, jnp.float32))
    for m in ("pr", "nr"):
        assert not np.allclose(np.asarray(jax.jit(trainers[m].critic_targets)(robust_ts, batch, key)),
                               targets["baseline"])


def actor_gradient(config, env, ts, batch):
    """The actor's gradient of its criterion's objective on a batch, as the trainer's actor update takes it."""
    from arjax import normalizer
    from arjax.networks import networks_of
    nets = networks_of(config, env.obs_size, env.action_size)
    obs = normalizer.normalize(ts.obs_stats, batch.obs, config.obs_clip, config.obs_norm)
    q = lambda o, a: nets.critic_apply(ts.critic, o, a)
    q = robust.first_twin(q) if config.backbone == "td3" else q
    abar = nets.policy_apply(ts.adversary, obs)
    f = lambda p: robust.actor_objective(config.method, ts.alpha, q, obs, nets.policy_apply(p, obs), abar)
    return jax.grad(f)(ts.actor)
