"""The trainer: Algorithm 1's update schedule, DDPG as the baseline, checkpoints, and real learning."""

import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from arjax.config import CPU, validate
from arjax.envs import make_vec_env
from arjax.train import make_trainer

# spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
TINY = CPU.replace(env="inverted_pendulum", num_envs=8, batch_size=32, hidden=(16, 16), steps_per_epoch=4,
                   learning_starts=64, param_groups=2, eval_envs=2, replay_capacity=4096, ratio=3,
                   rounds_per_step=2, episode_length=200, backend="spring")


@functools.lru_cache(maxsize=None)
def pendulum(episode_length=200):
    return make_vec_env("inverted_pendulum", TINY.backend, episode_length)


@functools.lru_cache(maxsize=None)
def compiled(config):
    """Jitted start and epoch per config, reused across tests so that each config compiles once."""
    trainer = make_trainer(validate(config), pendulum(config.episode_length))
    start = jax.jit(lambda key: trainer.prefill(trainer.init(key)))
    return trainer, start, jax.jit(trainer.epoch)


def run_epoch(config, mutate=None):
    trainer, start, epoch = compiled(config)
    ts = start(jax.random.PRNGKey(config.seed))
    if mutate is not None:
        ts = mutate(ts)
    before = ts
    ts, metrics = epoch(ts)
    return before, ts, metrics


def adam_count(opt_state):
    is_adam = lambda x: isinstance(x, optax.ScaleByAdamState)
    return int(next(s.count for s in jax.tree.leaves(opt_state, is_leaf=is_adam) if is_adam(s)))


@pytest.mark.parametrize("method,flipped,actor_per_step,adversary_per_step", [
    ("pr", False, 2 * 3, 2 * 1), ("nr", True, 2 * 1, 2 * 3), ("baseline", False, 2 * 1, 0)])
def test_update_schedule_counts(method, flipped, actor_per_step, adversary_per_step):
    c = TINY.replace(method=method, flipped=flipped)
    before, after, _ = run_epoch(c)
    steps = c.steps_per_epoch
    assert adam_count(after.actor_opt) - adam_count(before.actor_opt) == actor_per_step * steps
    assert adam_count(after.adversary_opt) - adam_count(before.adversary_opt) == adversary_per_step * steps
    critic_per_step = actor_per_step + adversary_per_step
    assert int(after.grad_steps - before.grad_steps) == critic_per_step * steps


def test_descend_is_adam_with_torch_style_weight_decay_against_numpy():
    """Three steps of the critic's optimiser (L2 term, then Adam, then the traced step size) against a
    float64 NumPy Adam (b1 0.9, b2 0.999, eps 1e-8, bias-corrected)."""
    from arjax.train import descend
    rng = np.random.default_rng(0)
    params = {"w": rng.normal(size=(4, 3)), "b": rng.normal(size=3)}
    grads = [{k: rng.normal(size=v.shape) for k, v in params.items()} for _ in range(3)]
    lr, decay = 3e-3, 1e-2
    tx = optax.chain(optax.add_decayed_weights(decay), optax.scale_by_adam())
    p32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), params)
    opt = tx.init(p32)
    step = jax.jit(lambda p, g, o, r: descend(tx, p, g, o, r))
    ref = {k: v.copy() for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in params.items()}
    v2 = {k: np.zeros_like(v) for k, v in params.items()}
    for t, g in enumerate(grads, start=1):
        p32, opt = step(p32, jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), g), opt, jnp.float32(lr))
        for k in ref:
            d = g[k] + decay * ref[k]
            m[k] = 0.9 * m[k] + 0.1 * d
            v2[k] = 0.999 * v2[k] + 0.001 * d * d
            ref[k] = ref[k] - lr * (m[k] / (1 - 0.9 ** t)) / (np.sqrt(v2[k] / (1 - 0.999 ** t)) + 1e-8)
        for k in ref:
            np.testing.assert_allclose(np.asarray(p32[k]), ref[k], rtol=1e-5, atol=1e-6)


def test_learning_rates_in_the_state_act_as_the_configs():
    """init(learning_rates=...) trains exactly as a config holding those rates (the sweep's grid relies on
    it), and the rates reach the optimisers: a near-zero actor rate leaves the actor where it started."""
    c = TINY.replace(actor_lr=2e-3, adversary_lr=5e-4, critic_lr=4e-3)
    _, by_config, _ = run_epoch(c)
    trainer, _, epoch = compiled(TINY)
    ts = jax.jit(lambda key: trainer.prefill(trainer.init(key, TINY.alpha, (2e-3, 5e-4, 4e-3))))(
        jax.random.PRNGKey(c.seed))
    by_state, _ = epoch(ts)
    for a, b in zip(jax.tree.leaves(by_config), jax.tree.leaves(by_state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    still = jax.jit(lambda key: trainer.prefill(trainer.init(key, TINY.alpha, (1e-30, 1e-3, 1e-3))))(
        jax.random.PRNGKey(c.seed))
    after, _ = epoch(still)
    for a, b in zip(jax.tree.leaves(still.actor), jax.tree.leaves(after.actor)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-20)
    assert not all(np.allclose(a, b) for a, b in zip(jax.tree.leaves(still.critic), jax.tree.leaves(after.critic)))


@pytest.mark.parametrize("method", ["pr", "nr", "baseline"])
def test_critic_targets_of_stacked_batches_equal_each_batch_alone(method):
    """A round computes the targets of its N + 1 batches in one pass; each must equal its batch's own."""
    from arjax import replay
    c = TINY.replace(method=method)
    trainer, start, epoch = compiled(c)
    ts, _ = epoch(start(jax.random.PRNGKey(0)))  # target networks apart from the online ones
    batches = jax.vmap(lambda k: replay.sample(ts.buffer, k, c.batch_size))(
        jax.random.split(jax.random.PRNGKey(1), c.ratio + 1))
    targets = jax.jit(trainer.critic_targets)
    together = targets(ts, batches)
    assert together.shape == (c.ratio + 1, c.batch_size)
    for i in range(c.ratio + 1):
        alone = targets(ts, jax.tree.map(lambda x: x[i], batches))
        np.testing.assert_allclose(np.asarray(together[i]), np.asarray(alone), rtol=1e-6, atol=1e-6)
    assert float(jnp.std(together)) > 0


@pytest.mark.parametrize("adapt_every", [5, 3])
def test_param_noise_adapts_once_per_period_of_updates(adapt_every):
    # A desired distance no perturbation reaches makes every adaptation a growth by exactly the factor, so
    # sigma counts the adaptations: one per `adapt_every` critic updates, however they fall into steps
    # (8 updates per step here: periods of 3 are crossed two or three at a time).
    c = TINY.replace(param_adapt_every=adapt_every, param_desired_sigma=1e9)
    before, after, _ = run_epoch(c)
    assert int(before.grad_steps) == 0
    periods = int(after.grad_steps) // adapt_every
    np.testing.assert_allclose(float(after.actor_noise.sigma), c.param_sigma * c.param_adapt ** periods, rtol=1e-5)
    np.testing.assert_allclose(float(after.adversary_noise.sigma), c.param_sigma * c.param_adapt ** periods,
                               rtol=1e-5)


def test_baseline_never_consults_the_adversary():
    """Poison the adversary with NaN: DDPG's results must be bit-identical to a clean run."""
    c = TINY.replace(method="baseline")  # the program of test_update_schedule_counts' baseline, compiled once
    poison = lambda ts: ts._replace(adversary=jax.tree.map(lambda x: x * jnp.nan, ts.adversary),
                                    adversary_target=jax.tree.map(lambda x: x * jnp.nan, ts.adversary_target))
    _, clean, m_clean = run_epoch(c)
    _, poisoned, m_poisoned = run_epoch(c, poison)
    for a, b in zip(jax.tree.leaves((clean.actor, clean.critic, clean.buffer)),
                    jax.tree.leaves((poisoned.actor, poisoned.critic, poisoned.buffer))):
        np.testing.assert_array_equal(a, b)
    # The same poisoning breaks PR: the test can fail.
    _, pr_poisoned, _ = run_epoch(TINY.replace(method="pr"), poison)
    assert not np.all(np.isfinite(np.asarray(jax.tree.leaves(pr_poisoned.critic)[0])))


def test_off_policy_acts_with_the_actor_alone():
    """With off_policy, the stored actions do not depend on the adversary (alpha = 1 would otherwise
    hand every step to it)."""
    # alpha lives in the state, so the on-policy half runs TINY's program, compiled once for the file.
    c = TINY.replace(method="pr", off_policy=True)
    certain = lambda ts: ts._replace(alpha=jnp.ones_like(ts.alpha))
    swap = lambda ts: certain(ts)._replace(adversary=jax.tree.map(lambda x: x + 1.0, ts.adversary))
    _, a, _ = run_epoch(c, certain)
    _, b, _ = run_epoch(c, swap)
    np.testing.assert_array_equal(a.buffer.data.action, b.buffer.data.action)
    _, on_a, _ = run_epoch(c.replace(off_policy=False), certain)
    _, on_b, _ = run_epoch(c.replace(off_policy=False), swap)
    assert not np.array_equal(on_a.buffer.data.action, on_b.buffer.data.action)


def test_checkpoint_roundtrip_and_foreign_config(tmp_path):
    from arjax import checkpoint
    c = TINY
    _, ts, _ = run_epoch(c)
    checkpoint.save(str(tmp_path), 1, jax.device_get(ts), c.digest())
    trainer = make_trainer(c, pendulum(c.episode_length))
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    restored, epoch, had_buffer = checkpoint.restore(str(tmp_path), abstract, c.digest())
    assert epoch == 1 and had_buffer
    for a, b in zip(jax.tree.leaves(ts), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(checkpoint.CheckpointError, match="config"):
        checkpoint.restore(str(tmp_path), abstract, "another-digest")


def test_inverted_pendulum_pr_learns(trained_pendulum):
    """PR alpha 0.1 on CPU, about a minute (the shared ``trained_pendulum`` run). The initial near-zero
    policy keeps the pole up for under ~20 steps. Why the bar is 50 steps and 3x the start, not more: the
    run's floating-point path differs between CPUs, and so does how far it gets (seen: 1000 on one machine,
    a policy falling after ~73 steps on another); an unlearned or random policy never passes 50 (the
    pendulum falls within ~30 steps without control), so the bar tells learning from none on every
    machine seen without hinging on how much."""
    from arjax.run_io import read_metrics
    folder, _ = trained_pendulum
    evals = [r["eval/return"] for r in read_metrics(f"{folder}/metrics.jsonl")]
    assert evals[0] < 20, evals
    assert max(evals) >= 50 and max(evals) >= 3 * evals[0], evals
    cfg = json.loads(open(f"{folder}/config.json").read())
    assert cfg["versions"]["jax"] and cfg["config"]["seed"] == 0
    assert os.path.getsize(f"{folder}/curve.png") > 1000


def test_best_response_adversary_lowers_the_return(trained_pendulum, tmp_path):
    """A fresh adversary trained against the frozen actor must hurt it more than no adversary does."""
    from arjax.evaluate import evaluate_against_adversary
    folder, _ = trained_pendulum
    res = evaluate_against_adversary([folder], str(tmp_path), episodes=4, best_response_steps=2000,
                                     progress=lambda s: None)
    (entry,) = res["methods"].values()
    assert entry["vs_best_response"]["mean"] < entry["nominal"]["mean"], entry


def test_solver_fidelity_runs_a_trained_policy(trained_pendulum, tmp_path, capsys):
    """experiments.solver_fidelity --policy: the visited states' actions are the run's deterministic
    actions on those very states, and its episodes are the policy's, checked against an independent
    rollout rather than a learning threshold; a run of another env is refused before compiling."""
    from experiments import solver_fidelity as sf
    folder, config = trained_pendulum
    with pytest.raises(SystemExit) as e:
        sf.main(["--env", "hopper", "--policy", folder, "--out", str(tmp_path / "no")])
    assert e.value.code == 2 and "is a run of inverted_pendulum" in capsys.readouterr().err

    act = sf.load_policy(folder, config)
    env = sf.settings("inverted_pendulum", [])[1]["default"]
    # The shapes of the run below (2 envs x 3 steps): the same program, so its compile is cached.
    states, actions = jax.jit(lambda k: sf.visited_states(env, k, 2, 3, act))(jax.random.PRNGKey(1))
    np.testing.assert_allclose(actions, jax.jit(act)(states.obs), rtol=1e-5, atol=1e-6)

    out = tmp_path / "sf"
    assert sf.main(["--env", "inverted_pendulum", "--ls", "1", "--envs", "2", "--steps", "3", "--episodes", "4",
                    "--episode-steps", "200", "--speed-envs", "0", "--policy", folder, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["actions"] == "policy" and summary["policy"] == folder
    ref = summary["settings"]["reference"]
    assert ref["episode_return_minus_reference"]["mean"] == 0
    # The episodes are the policy's: their lengths match those of a step-by-step Python rollout of the same
    # actor from the same initial states (seed 0's episode key), whatever the fixture learned on this CPU.
    reference_env = sf.settings("inverted_pendulum", [])[1]["reference"]
    reset, step, act_one = jax.jit(reference_env.reset), jax.jit(reference_env.step), jax.jit(act)
    k_episodes = jax.random.split(jax.random.PRNGKey(0), 4)[1]
    lengths = []
    for k in jax.random.split(k_episodes, 4):
        state, n = reset(k), 0
        while n < 200:
            state, n = step(state, act_one(state.obs)), n + 1
            if float(state.done) > 0.5:
                break
        lengths.append(n)
    # Within a step an episode: a pole that reaches the termination bound within float rounding can end a step
    # apart in the batched program and in this one (seen: 536 steps in all against 537, over four episodes).
    assert ref["episode_length_mean"] == pytest.approx(np.mean(lengths), abs=1.0), (ref, lengths)
