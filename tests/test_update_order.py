"""``update_order='simultaneous'``: one step per round for each network, every gradient from the round's
starting parameters. Checked against a reference written out from the criteria's table on the round's
batches concatenated, against Algorithm 1's sequential round where the two must agree, and under a
population of several N."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from arjax import normalizer
from arjax.config import CPU, ConfigError, validate
from arjax.envs import make_vec_env
from arjax.networks import networks_of, soft_update
from arjax.train import LearningRates, Transition, descend, make_trainer
from test_train import adam_count

TINY = CPU.replace(env="inverted_pendulum", backend="spring", num_envs=8, batch_size=16, hidden=(16, 16),
                   ratio=3, critic_weight_decay=1e-2, update_order="simultaneous")
TOL = dict(rtol=2e-5, atol=2e-7)


@functools.lru_cache(maxsize=None)
def pendulum():
    return make_vec_env("inverted_pendulum", "spring", TINY.episode_length)


@functools.lru_cache(maxsize=None)
def jitted(fn):
    return jax.jit(fn)


def random_state(trainer, key, ratio=None):
    """An initial state whose targets, adversary and normaliser are apart from their initial values."""
    ts = jitted(trainer.init)(key, 0.3, None, trainer.config.ratio if ratio is None else ratio)
    keys = iter(jax.random.split(jax.random.PRNGKey(7), 64))
    shift = lambda tree: jax.tree.map(lambda x: x + 0.1 * jax.random.normal(next(keys), x.shape), tree)
    obs = 2.0 + 3.0 * jax.random.normal(next(keys), (64, trainer.env.obs_size))
    return ts._replace(actor_target=shift(ts.actor), adversary_target=shift(ts.adversary),
                       critic_target=shift(ts.critic), adversary=shift(ts.adversary),
                       obs_stats=normalizer.update(ts.obs_stats, obs))


def random_batches(env, rows, size, seed=2):
    r = np.random.default_rng(seed)
    f = lambda *shape: jnp.asarray(r.normal(size=(rows, size) + shape), jnp.float32)
    return Transition(obs=f(env.obs_size), action=jnp.clip(f(env.action_size), -1, 1), reward=f(),
                      next_obs=f(env.obs_size),
                      discount=jnp.asarray(r.random((rows, size)) > 0.2, jnp.float32))


def reference_round(c, env, ts, batches, y):
    """The simultaneous round from the table in arjax/robust.py: each network's loss on its batches
    concatenated into one, differentiated at the round's starting parameters, one optimiser step each,
    then the target networks."""
    nets = networks_of(c, env.obs_size, env.action_size)
    alpha, n = ts.alpha, c.ratio
    norm = lambda obs: normalizer.normalize(ts.obs_stats, obs, c.obs_clip, c.obs_norm)
    cat = lambda tree: jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), tree)
    major, minor, every = cat(jax.tree.map(lambda x: x[:n], batches)), jax.tree.map(lambda x: x[n], batches), cat(batches)
    q = lambda obs, act: nets.critic_apply(ts.critic, obs, act)
    mu = nets.policy_apply

    def actor_value(p, b):
        o = norm(b.obs)
        if c.method == "pr":
            return (1 - alpha) * jnp.mean(q(o, mu(p, o)))
        return jnp.mean(q(o, (1 - alpha) * mu(p, o) + alpha * mu(ts.adversary, o)))

    def adversary_value(p, b):
        o = norm(b.obs)
        if c.method == "pr":
            return alpha * jnp.mean(q(o, mu(p, o)))
        return jnp.mean(q(o, (1 - alpha) * mu(ts.actor, o) + alpha * mu(p, o)))

    actor_batch, adversary_batch = (minor, major) if c.flipped else (major, minor)
    g_actor = jax.grad(lambda p: -actor_value(p, actor_batch))(ts.actor)
    g_adversary = jax.grad(lambda p: adversary_value(p, adversary_batch))(ts.adversary)
    g_critic = jax.grad(lambda p: jnp.mean(
        (nets.critic_apply(p, norm(every.obs), every.action) - y.reshape(-1)) ** 2))(ts.critic)
    adam = optax.scale_by_adam()
    critic_tx = optax.chain(optax.add_decayed_weights(c.critic_weight_decay), optax.scale_by_adam())
    lr = ts.learning_rates
    actor, _ = descend(adam, ts.actor, g_actor, ts.actor_opt, lr.actor)
    adversary, _ = descend(adam, ts.adversary, g_adversary, ts.adversary_opt, lr.adversary)
    critic, _ = descend(critic_tx, ts.critic, g_critic, ts.critic_opt, lr.critic)
    return {"actor": actor, "adversary": adversary, "critic": critic,
            "actor_target": soft_update(ts.actor_target, actor, c.tau),
            "adversary_target": soft_update(ts.adversary_target, adversary, c.tau),
            "critic_target": soft_update(ts.critic_target, critic, c.tau)}


def assert_trees_close(got, want, **tol):
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), **tol)


@pytest.mark.parametrize("method,flipped", [("pr", False), ("nr", False), ("nr", True)])
def test_a_simultaneous_round_is_one_step_of_each_network_from_the_rounds_start(method, flipped):
    c = validate(TINY.replace(method=method, flipped=flipped))
    env = pendulum()
    trainer = make_trainer(c, env)
    ts = random_state(trainer, jax.random.PRNGKey(0))
    batches = random_batches(env, c.ratio + 1, c.batch_size)
    key = jax.random.PRNGKey(3)
    y = jitted(trainer.critic_targets)(ts, batches, key)
    after, losses = jitted(trainer.update_round)(ts, (batches, key))
    want = jax.jit(functools.partial(reference_round, c, env))(ts, batches, y)
    for name, tree in want.items():
        assert_trees_close(getattr(after, name), tree, **TOL)
    assert not np.allclose(jax.tree.leaves(after.actor)[0], jax.tree.leaves(ts.actor)[0])
    for opt in (after.actor_opt, after.adversary_opt, after.critic_opt):
        assert adam_count(opt) == 1
    assert int(after.grad_steps - ts.grad_steps) == 1
    assert c.critic_updates == c.epochs * c.steps_per_epoch * c.rounds_per_step
    assert np.isfinite([float(v) for v in losses.values()]).all()


def test_it_equals_algorithm_1_where_every_update_reads_the_same_parameters():
    """PR with N = 1 on one batch repeated, the critic's step size ~0: each sequential update then reads the
    round's starting critic, and PR's adversary never reads the actor, so the two orders give the same
    actor and adversary."""
    env = pendulum()
    orders = {o: make_trainer(validate(TINY.replace(ratio=1, update_order=o)), env) for o in ("sequential",
                                                                                              "simultaneous")}
    ts = random_state(orders["sequential"], jax.random.PRNGKey(0))
    ts = ts._replace(learning_rates=LearningRates(*(jnp.asarray(v, jnp.float32) for v in (1e-3, 2e-3, 1e-30))))
    one = random_batches(env, 1, TINY.batch_size)
    batches = jax.tree.map(lambda x: jnp.concatenate([x, x]), one)
    key = jax.random.PRNGKey(3)
    after = {o: jitted(t.update_round)(ts, (batches, key))[0] for o, t in orders.items()}
    for name in ("actor", "adversary", "actor_target", "adversary_target"):
        assert_trees_close(getattr(after["simultaneous"], name), getattr(after["sequential"], name), **TOL)
    assert not np.allclose(jax.tree.leaves(after["simultaneous"].adversary)[0], jax.tree.leaves(ts.adversary)[0])
    # With a critic that learns, the sequential adversary reads the updated critic and the two part.
    moving = ts._replace(learning_rates=LearningRates(*(jnp.asarray(v, jnp.float32) for v in (1e-3, 2e-3, 1e-1))))
    apart = {o: jitted(t.update_round)(moving, (batches, key))[0] for o, t in orders.items()}
    assert not np.allclose(jax.tree.leaves(apart["simultaneous"].adversary)[0],
                           jax.tree.leaves(apart["sequential"].adversary)[0], **TOL)


def test_a_member_of_smaller_n_weighs_only_its_own_major_batches(flipped=True):
    """In a program of N up to 3, a member of N = 1 equals a run of N = 1 on the same two batches (flipped:
    the adversary is the major player, so both players' batches are checked with the tests above)."""
    env = pendulum()
    c3, c1 = (validate(TINY.replace(ratio=n, flipped=flipped)) for n in (3, 1))
    varying, alone = make_trainer(c3, env, ratio_varies=True), make_trainer(c1, env)
    key = jax.random.PRNGKey(0)
    small, ts1 = random_state(varying, key, ratio=1), random_state(alone, key)
    b = random_batches(env, 4, TINY.batch_size)
    ignored = jax.tree.map(lambda x: x[1:3] * 1e3, b)
    own = jax.tree.map(lambda x: x[jnp.array([0, 3])], b)
    padded = jax.tree.map(lambda x, junk: jnp.concatenate([x[:1], junk, x[3:]]), b, ignored)
    k = jax.random.PRNGKey(3)
    got, got_losses = jitted(varying.update_round)(small, (padded, k))
    want, want_losses = jitted(alone.update_round)(ts1, (own, k))
    for name in ("actor", "adversary", "critic", "critic_target"):
        assert_trees_close(getattr(got, name), getattr(want, name), **TOL)
    for name in want_losses:
        np.testing.assert_allclose(float(got_losses[name]), float(want_losses[name]), rtol=1e-5)


def test_td3_keeps_its_own_order():
    with pytest.raises(ConfigError, match="update_order"):
        validate(TINY.replace(backbone="td3"))
    with pytest.raises(ConfigError, match="update_order"):
        validate(TINY.replace(update_order="fused"))
