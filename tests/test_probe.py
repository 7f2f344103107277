"""Inline evaluation (Config.eval_inline): probe envs riding in the training batch return exactly the
episode an independent rollout of the snapshot policy gives, and leave training as it would be without them."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from arjax import normalizer
from arjax.config import CPU, validate
from arjax.envs import make_vec_env
from arjax.networks import make_networks
from arjax.train import make_trainer

# 50-step episodes and 25-step epochs: a probe window closes every second epoch (16 prefill steps shift it).
# spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
PROBED = CPU.replace(env="inverted_pendulum", num_envs=4, eval_envs=2, eval_inline=True, episode_length=50,
                     steps_per_epoch=25, batch_size=32, learning_starts=64, hidden=(16, 16), param_groups=2,
                     replay_capacity=4096, rounds_per_step=1, ratio=2, total_steps=4000, checkpoint_every=0,
                     backend="spring")


@functools.lru_cache(maxsize=None)
def compiled(config):
    trainer = make_trainer(validate(config), make_vec_env("inverted_pendulum", config.backend, config.episode_length))
    return trainer, jax.jit(lambda key: trainer.prefill(trainer.init(key))), jax.jit(trainer.epoch)


@functools.lru_cache(maxsize=None)
def single_step(config):
    """One env stepped alone by a policy snapshot: jit(actor, obs_stats, state) -> next state."""
    trainer, _, _ = compiled(config)
    env = trainer.env
    nets = make_networks(env.obs_size, env.action_size, config.hidden, config.activation, config.critic_layer_norm)

    def step(actor, stats, state):
        obs = normalizer.normalize(stats, state.obs, config.obs_clip, config.obs_norm)
        return env.step_single(state, nets.policy_apply(actor, obs), jnp.float32(1.0))
    return jax.jit(step)


def reference_return(config, snapshot, state):
    """One probe episode stepped alone in a host loop, counting rewards up to and including the first done:
    the definition of ``grid.make_episode_return``, independent of the batched probes."""
    step, total = single_step(config), 0.0
    for _ in range(config.episode_length):
        state = step(*snapshot, state)
        total += float(state.reward)
        if float(state.done) > 0.5:
            break
    return total


def test_probe_windows_return_the_snapshot_policys_episodes():
    _, start, epoch = compiled(PROBED)
    ts = start(jax.random.PRNGKey(0))
    n = PROBED.num_envs
    probe_first = [jax.tree.map(lambda x: x[n + i], ts.env.first_state) for i in range(PROBED.eval_envs)]
    snapshot, snapshot_steps, windows, checked = (ts.probe.actor, ts.probe.obs_stats), int(ts.probe.started_at), 0, 0
    assert PROBED.critic_updates_at(int(ts.env_steps)) == int(ts.grad_steps) == 0  # after the prefill
    for _ in range(6):
        ts, m = epoch(ts)
        # the count a summary gives an inline evaluation's snapshot: the one the trainer made at those steps
        assert PROBED.critic_updates_at(int(ts.env_steps)) == int(ts.grad_steps) > 0
        if int(m["probe/windows"]) > windows:
            windows = int(m["probe/windows"])
            expected = [reference_return(PROBED, snapshot, s) for s in probe_first]
            np.testing.assert_allclose(np.asarray(m["probe/returns"]), expected, rtol=1e-5, atol=1e-4)
            assert int(m["probe/env_steps"]) == snapshot_steps
            checked += 1
            snapshot, snapshot_steps = (ts.probe.actor, ts.probe.obs_stats), int(ts.probe.started_at)
    assert checked == 3  # windows close at vectorised steps 50, 100, 150 (16 of them during the prefill)
    # The later snapshots are of a learning actor, so the check covers restarted probe episodes too.
    assert snapshot_steps == 150 * n


def test_probes_leave_training_unchanged():
    _, start_p, epoch_p = compiled(PROBED)
    _, start_0, epoch_0 = compiled(PROBED.replace(eval_inline=False))
    a, b = start_p(jax.random.PRNGKey(3)), start_0(jax.random.PRNGKey(3))
    for _ in range(3):
        (a, _), (b, _) = epoch_p(a), epoch_0(b)
    # Same keys, same training envs (the probes reset with their own key): only XLA's batching differs.
    nets = lambda ts: jax.tree.leaves((ts.actor, ts.critic, ts.adversary))
    for x, y in zip(nets(a), nets(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)
    assert int(a.env_steps) == int(b.env_steps)
    np.testing.assert_array_equal(np.asarray(a.buffer.data.reward), np.asarray(b.buffer.data.reward))


def test_evaluation_due_takes_probe_windows_and_ends_with_a_separate_evaluation():
    """The host loop's choice (runner and sweep): a probe row whenever a window closed during the epoch, the
    separate evaluator on the final policy; without probes, every eval_every epochs and at the end."""
    from arjax.loop import evaluation_due
    windows_per_epoch = [0, 1, 1, 2, 2]  # windows closed by the end of each of 5 epochs (per member in a sweep)
    seen, sources = 0, []
    for e, w in enumerate(windows_per_epoch):
        source, seen = evaluation_due(PROBED, e, 5, {"probe/windows": np.asarray([w, w])}, seen)
        sources.append(source)
    assert sources == [None, "probe", None, "probe", "separate"]
    plain = PROBED.replace(eval_inline=False, eval_every=2)
    assert [evaluation_due(plain, e, 5, {}, 0)[0] for e in range(5)] == [None, "separate", None, "separate",
                                                                         "separate"]
    assert [evaluation_due(plain.replace(eval_every=0), e, 5, {}, 0)[0] for e in range(5)] == [None] * 5
