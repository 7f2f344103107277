"""The categorical (C51) critic against float64 NumPy references: the projection against the classic
floor/ceil loop of Bellemare et al. (2017) and the closed form of its mean, each criterion's target
distribution (PR's alpha-mixture, NR's mixed action, the twin pick), the cross-entropy loss, and the
trainer's wiring of them, alpha = 0 included."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arjax import normalizer, robust
from arjax.config import ConfigError, validate
from arjax.train import make_trainer
from test_td3 import TINY as TD3_TINY
from test_train import adam_count
from test_update_order import random_batches, random_state

TOL = dict(rtol=2e-5, atol=2e-6)
B, S, K, ATOMS = 7, 4, 3, 11


def c51_projection_loop(probs, reward, discount, gamma, support):
    """Bellemare et al.'s Algorithm 1, one row and one atom at a time, in float64."""
    probs, reward, discount = (np.asarray(x, np.float64) for x in (probs, reward, discount))
    v_min, v_max, n = support[0], support[-1], len(support)
    delta = (v_max - v_min) / (n - 1)
    out = np.zeros(probs.shape)
    for row in np.ndindex(probs.shape[:-1]):
        for j in range(n):
            tz = min(max(reward[row] + gamma * discount[row] * support[j], v_min), v_max)
            b = (tz - v_min) / delta
            lo, hi = int(np.floor(b)), int(np.ceil(b))
            if lo == hi:
                out[row + (lo,)] += probs[row + (j,)]
            else:
                out[row + (lo,)] += probs[row + (j,)] * (hi - b)
                out[row + (hi,)] += probs[row + (j,)] * (b - lo)
    return out


def random_probs(rng, shape):
    e = np.exp(rng.normal(size=shape) * 2)
    return e / e.sum(-1, keepdims=True)


SUPPORT = np.linspace(-5.0, 5.0, ATOMS)


@pytest.mark.parametrize("gamma,reward_scale", [(0.9, 1.0), (0.99, 4.0), (1.0, 0.0), (0.5, 20.0)])
def test_projection_equals_the_classic_loop(gamma, reward_scale):
    """Rewards of 20 push every atom past the support (clipping); a reward of 0 at gamma 1 lands every atom
    exactly on an atom; terminal rows put all their mass at clip(r)."""
    rng = np.random.default_rng(0)
    probs = random_probs(rng, (2, B, ATOMS))
    reward = rng.normal(size=(2, B)) * reward_scale
    discount = (rng.random((2, B)) > 0.3).astype(np.float64)
    got = robust.categorical_projection(jnp.asarray(probs, jnp.float32), jnp.asarray(reward, jnp.float32),
                                        jnp.asarray(discount, jnp.float32), gamma, jnp.asarray(SUPPORT, jnp.float32))
    np.testing.assert_allclose(got, c51_projection_loop(probs, reward, discount, gamma, SUPPORT), **TOL)
    np.testing.assert_allclose(np.sum(got, -1), 1.0, rtol=1e-5)


def test_projection_keeps_the_mean_where_nothing_is_clipped():
    """Inside the support the projection is exact in the mean: E[proj] = r + gamma * discount * E[Z]."""
    rng = np.random.default_rng(1)
    support = np.linspace(-50.0, 50.0, ATOMS)
    probs = np.zeros((B, ATOMS))
    probs[:, 3:8] = random_probs(rng, (B, 5))  # mass on [-20, 20] only: gamma z + r stays inside +-50
    reward, discount, gamma = rng.uniform(-10, 10, B), (rng.random(B) > 0.3).astype(np.float64), 0.97
    got = np.asarray(robust.categorical_projection(jnp.asarray(probs, jnp.float32), jnp.asarray(reward, jnp.float32),
                                                   jnp.asarray(discount, jnp.float32), gamma,
                                                   jnp.asarray(support, jnp.float32)), np.float64)
    np.testing.assert_allclose(got @ support, reward + gamma * discount * (probs @ support), rtol=1e-5, atol=1e-4)


def softmax_np(x):
    e = np.exp(x - x.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def linear_distributions(W, twin):
    """Toy critics: logits = W_i [s, a], probabilities (batch, atoms), or (2, batch, atoms) under ``twin``."""
    heads = range(2) if twin else range(1)

    def dist(obs, act):
        x = jnp.concatenate([obs, act], -1)
        out = jnp.stack([jax.nn.softmax(x @ W[i], -1) for i in heads])
        return out if twin else out[0]

    def dist_np(obs, act, i):
        return softmax_np(np.concatenate([obs, act], -1) @ W[i])
    return dist, dist_np


@pytest.mark.parametrize("twin", [False, True])
@pytest.mark.parametrize("alpha", [0.0, 0.3])
def test_each_criterions_target_distribution(twin, alpha):
    rng = np.random.default_rng(2)
    W = rng.normal(size=(2, S + K, ATOMS))
    dist, dist_np = linear_distributions(W, twin)
    next_obs = rng.normal(size=(B, S))
    a, abar = np.tanh(rng.normal(size=(B, K))), np.tanh(rng.normal(size=(B, K)))
    reward, discount, gamma = rng.normal(size=B), (rng.random(B) > 0.3).astype(np.float64), 0.9
    heads = range(2) if twin else range(1)
    brackets = {"pr": [(1 - alpha) * dist_np(next_obs, a, i) + alpha * dist_np(next_obs, abar, i) for i in heads],
                "nr": [dist_np(next_obs, (1 - alpha) * a + alpha * abar, i) for i in heads],
                "baseline": [dist_np(next_obs, a, i) for i in heads]}
    for kind, per_head in brackets.items():
        projected = [c51_projection_loop(p, reward, discount, gamma, SUPPORT) for p in per_head]
        ref = projected[0]
        if twin:
            first_smaller = projected[0] @ SUPPORT <= projected[1] @ SUPPORT
            ref = np.where(first_smaller[:, None], projected[0], projected[1])
            assert 0 < first_smaller.sum() < B  # the pick goes both ways in this draw
        got = robust.distributional_critic_target(kind, alpha, gamma, reward, discount, dist,
                                                  jnp.asarray(SUPPORT, jnp.float32), next_obs, a, abar, twin=twin)
        np.testing.assert_allclose(got, ref, **TOL)


def test_the_pr_targets_mean_is_the_papers_scalar_target_where_nothing_is_clipped():
    """The mean of PR's projected mixture is r + gamma * discount * [(1 - alpha) Q'(s', a') + alpha Q'(s', a_bar')]
    with Q' the distributions' means: the table's target (arjax/robust.py)."""
    rng = np.random.default_rng(3)
    W = rng.normal(size=(2, S + K, ATOMS)) * 0.3
    support = jnp.linspace(-100.0, 100.0, ATOMS)  # wide enough that r + 0.9 z never leaves it
    dist, _ = linear_distributions(W, twin=False)
    next_obs, a, abar = rng.normal(size=(B, S)), np.tanh(rng.normal(size=(B, K))), np.tanh(rng.normal(size=(B, K)))
    reward, discount = rng.normal(size=B), (rng.random(B) > 0.3).astype(np.float64)
    got = robust.distributional_critic_target("pr", 0.3, 0.9, reward, discount, dist, support, next_obs, a, abar)
    scalar = robust.critic_target("pr", 0.3, 0.9, reward, discount, lambda o, x: dist(o, x) @ support, next_obs, a,
                                  abar)
    np.testing.assert_allclose(got @ support, scalar, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("twin", [False, True])
def test_loss_is_the_cross_entropy_summed_over_twins(twin):
    rng = np.random.default_rng(4)
    logits = rng.normal(size=(2, B, ATOMS))
    target = random_probs(rng, (B, ATOMS))
    fn = (lambda o, a: jnp.asarray(logits, jnp.float32)) if twin else (lambda o, a: jnp.asarray(logits[0], jnp.float32))
    got = robust.distributional_critic_loss(fn, None, None, jnp.asarray(target, jnp.float32))
    heads = range(2) if twin else range(1)
    ref = sum(np.mean(-np.sum(target * np.log(softmax_np(logits[i])), -1)) for i in heads)
    np.testing.assert_allclose(got, ref, **TOL)


def test_bad_atoms_and_supports_are_refused():
    with pytest.raises(ConfigError, match="critic_atoms"):
        validate(TD3_TINY.replace(critic_atoms=1))
    with pytest.raises(ConfigError, match="critic_v_min"):
        validate(TD3_TINY.replace(critic_atoms=11, critic_v_min=5.0, critic_v_max=5.0))


# ------------------------------------------------------------------ the trainer
CATEGORICAL = validate(TD3_TINY.replace(backbone="ddpg", critic_atoms=ATOMS, critic_v_min=-5.0, critic_v_max=5.0))


@pytest.mark.parametrize("method", ["pr", "nr"])
def test_the_trainers_targets_read_the_target_networks(method):
    """The trainer's targets of a categorical critic: softmax of the target critic's logits at the target
    policies' actions of the normalised s', combined by the criterion and projected, here in NumPy. The
    state's targets and normaliser are apart from their initial values, so wrong wiring of either shows."""
    from arjax.networks import networks_of
    c = CATEGORICAL.replace(method=method)
    trainer = make_trainer(c)
    env, nets = trainer.env, networks_of(c, trainer.env.obs_size, trainer.env.action_size)
    ts = random_state(trainer, jax.random.PRNGKey(0))
    batch = jax.tree.map(lambda x: x[0], random_batches(env, 1, c.batch_size))
    got = np.asarray(jax.jit(trainer.critic_targets)(ts, batch))
    obs = normalizer.normalize(ts.obs_stats, batch.next_obs, c.obs_clip, c.obs_norm)
    a, abar = nets.policy_apply(ts.actor_target, obs), nets.policy_apply(ts.adversary_target, obs)
    p = lambda act: softmax_np(np.asarray(nets.critic_apply(ts.critic_target, obs, act), np.float64))
    bracket = 0.7 * p(a) + 0.3 * p(abar) if method == "pr" else p(0.7 * a + 0.3 * abar)
    support = np.linspace(c.critic_v_min, c.critic_v_max, c.critic_atoms)
    ref = c51_projection_loop(bracket, np.asarray(batch.reward), np.asarray(batch.discount), c.gamma, support)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    # At alpha = 0 either criterion's target is DDPG's, bit for bit.
    at_zero = ts._replace(alpha=jnp.asarray(0.0, jnp.float32))
    ddpg = make_trainer(c.replace(method="baseline"))
    np.testing.assert_array_equal(np.asarray(jax.jit(trainer.critic_targets)(at_zero, batch)),
                                  np.asarray(jax.jit(ddpg.critic_targets)(at_zero, batch)))


@functools.lru_cache(maxsize=None)
def one_epoch(config):
    trainer = make_trainer(config)
    ts = jax.jit(lambda key: trainer.prefill(trainer.init(key, 0.1)))(jax.random.PRNGKey(0))
    return jax.jit(trainer.epoch)(ts)


def test_a_round_reads_the_distributions_mean_as_q():
    """The losses of a simultaneous PR round, all at the round's starting parameters, in NumPy: the actor's
    -(1 - alpha) E[Z(s, mu(s))] over the N major batches, the adversary's alpha E[Z(s, mu_bar(s))] on the last
    batch, and the critic's cross-entropy against the trainer's targets over all N + 1 batches."""
    from arjax.networks import networks_of
    c = CATEGORICAL.replace(method="pr", update_order="simultaneous")
    trainer = make_trainer(c)
    nets = networks_of(c, trainer.env.obs_size, trainer.env.action_size)
    ts = random_state(trainer, jax.random.PRNGKey(3))
    batches = random_batches(trainer.env, c.ratio + 1, c.batch_size)
    rows = [jax.tree.map(lambda x: x[i], batches) for i in range(c.ratio + 1)]
    _, metrics = jax.jit(trainer.update_round)(ts, (batches, None))
    y = np.asarray(jax.jit(trainer.critic_targets)(ts, batches), np.float64)
    support = np.linspace(c.critic_v_min, c.critic_v_max, c.critic_atoms)
    norm = lambda o: normalizer.normalize(ts.obs_stats, o, c.obs_clip, c.obs_norm)
    logits = lambda obs, act: np.asarray(nets.critic_apply(ts.critic, obs, act), np.float64)
    q = lambda obs, act: softmax_np(logits(obs, act)) @ support
    actor = np.mean([-0.7 * np.mean(q(norm(b.obs), nets.policy_apply(ts.actor, norm(b.obs)))) for b in rows[:-1]])
    last = norm(rows[-1].obs)
    adversary = 0.3 * np.mean(q(last, nets.policy_apply(ts.adversary, last)))
    log_p = lambda b: np.log(softmax_np(logits(norm(b.obs), b.action)))
    critic = np.mean([np.mean(-np.sum(y[i] * log_p(b), -1)) for i, b in enumerate(rows)])
    np.testing.assert_allclose(float(metrics["actor_loss"]), actor, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(metrics["adversary_loss"]), adversary, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(metrics["critic_loss"]), critic, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("changes", [dict(method="pr"), dict(method="nr", backbone="td3")])
def test_an_epoch_counts_every_update_and_stays_finite(changes):
    """An epoch of Algorithm 1's order and of td3's with a categorical critic."""
    c = CATEGORICAL.replace(**changes)
    ts, metrics = one_epoch(c)
    rounds = c.steps_per_epoch * c.rounds_per_step
    assert adam_count(ts.critic_opt) == rounds * (c.ratio + 1) * c.critic_updates_per_policy_update
    assert adam_count(ts.actor_opt) == rounds * c.ratio  # N major actor updates per round (not flipped)
    losses = [metrics[f"training/{n}_loss"] for n in ("actor", "adversary", "critic")]
    assert all(np.isfinite(np.asarray(v)).all() for v in losses)
    assert sum(int(np.sum(v)) for k, v in metrics.items() if k.startswith("health/nonfinite")) == 0
    final_bias = ts.critic["params"][f"Dense_{len(c.critic_widths)}"]["bias"]
    assert final_bias.shape[-1] == c.critic_atoms  # one logit per atom (behind td3's twin axis)
