"""The robustness grid: one compiled call that equals a plain loop, noise-probability extremes, mass
sensitivity, and the documented result files."""

import functools
import json
import os
import signal

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
import pytest

from arjax.envs import make_vec_env
from arjax.evaluate import EvaluationError, evaluate_against_adversary, evaluate_runs, validate_results
from arjax.grid import MASS_GRID, NOISE_GRID, make_adversarial_policy, make_episode_return, make_grid_evaluator
from arjax.stats import bootstrap_ci


@functools.lru_cache(maxsize=None)
def pendulum(episode_length=60):
    # spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
    return make_vec_env("inverted_pendulum", "spring", episode_length)


def linear_policy(params, obs, key=None):
    """A linear feedback: the evaluation's policy, with returns that depend on mass and noise."""
    return jnp.tanh(obs @ params)


# Two policies stacked (P=2), both of which drop the pole within 60 steps at a time that depends on the
# mass (seen on the spring pipeline: 36-48 and 26-41 steps at masses 1 and 2); a stabilising one scores
# 60 at every mass, and two of those would score the same.
POLICIES = jnp.array([[1.0, 0.0, 0.0, 0.0], [0.0, -3.0, 0.0, 0.0]])


def test_single_call_equals_python_loop():
    env = pendulum()
    evaluate = jax.jit(make_grid_evaluator(env, linear_policy), static_argnums=3)
    masses, probs, episodes, key = jnp.array([0.5, 2.0]), jnp.array([0.0, 0.3]), 2, jax.random.PRNGKey(3)
    (grid,) = evaluate(POLICIES, key, ((masses, probs),), (episodes,))
    grid = np.asarray(grid)
    assert grid.shape == (2, 2, 2, 2)
    one = jax.jit(make_episode_return(env, linear_policy))
    keys = jax.random.split(key, 2 * 2 * episodes).reshape(2, 2, episodes, -1)
    for p in range(2):
        for i, m in enumerate(masses):
            for j, q in enumerate(probs):
                for e in range(episodes):
                    ref = float(one(POLICIES[p], keys[i, j, e], m, q))
                    assert grid[p, i, j, e] == pytest.approx(ref, rel=1e-5), (p, i, j, e)
    assert not np.allclose(grid[:, 0], grid[:, 1])  # mass matters on this 2-D grid


def test_batch_return_restarts_after_done_without_changing_returns():
    """The flat batch restarts an episode after its first done; the single-episode reference steps the
    fallen system on. With a policy that drops the pole early, both give the same (masked) returns."""
    from arjax.grid import make_batch_return
    env = pendulum(40)
    push = lambda params, obs, key: jnp.full((env.action_size,), params)  # a constant push: falls in ~15 steps
    params = jnp.array([1.0, -1.0])
    keys = jax.random.split(jax.random.PRNGKey(4), 6).reshape(2, 3, -1)
    mass = jnp.array([[0.5, 1.0, 2.0], [0.5, 1.0, 2.0]])
    batch = np.asarray(jax.jit(make_batch_return(env, push))(params, keys, mass, jnp.zeros((2, 3))))
    one = jax.jit(make_episode_return(env, push))
    for p in range(2):
        for e in range(3):
            assert batch[p, e] == pytest.approx(float(one(params[p], keys[p, e], mass[p, e], 0.0)), rel=1e-5)
    assert np.all(batch < 40)  # every episode ended before the time limit, so the restart path ran


def test_chunked_grid_equals_one_vmap():
    """lax.map over chunks (here 5 items of 2 policies per chunk, the last chunk padded) returns what the
    all-at-once batch returns, point for point."""
    env = pendulum(30)
    evaluate = jax.jit(make_grid_evaluator(env, linear_policy), static_argnums=(3, 4))
    grids, key = ((jnp.array([0.5, 1.0, 2.0]), jnp.array([0.0, 0.3])),), jax.random.PRNGKey(5)
    (whole,) = evaluate(POLICIES, key, grids, (2,), None)
    calls = []
    reporting = jax.jit(make_grid_evaluator(env, linear_policy, lambda c, t: calls.append((int(c), int(t)))),
                        static_argnums=(3, 4))
    (chunked,) = reporting(POLICIES, key, grids, (2,), 10)  # 12 items of 2 policies: 5 per chunk, 3 chunks
    jax.effects_barrier()
    assert chunked.shape == whole.shape == (2, 3, 2, 2)
    np.testing.assert_allclose(np.asarray(chunked), np.asarray(whole), rtol=1e-5, atol=1e-5)
    # The progress callback ran from inside the call: every 3rd of the 30 steps, in each of the 3 chunks.
    assert sorted(calls) == [(c, t) for c in range(3) for t in range(3, 31, 3)]


def test_progress_reporter_prints_each_tenth_with_time_left():
    from arjax.evaluate import progress_reporter
    lines = []
    report = progress_reporter(lines.append, n_chunks=2, episode_length=50)
    for chunk in range(2):
        for t in range(5, 51, 5):  # 20 reports, each 1/20 of the call
            report(np.int32(chunk), np.int32(t))
    assert [line.split("%")[0].strip() for line in lines] == [str(p) for p in range(10, 101, 10)]
    assert all(line.endswith("s left") for line in lines[:-1])  # the first report (5%) set the clock
    assert lines[-1] == "  100% of the episode steps"


def test_several_grids_in_one_call_equal_each_alone():
    env = pendulum(30)
    evaluate = jax.jit(make_grid_evaluator(env, linear_policy), static_argnums=(3, 4))
    key = jax.random.PRNGKey(6)
    mass_grid = (jnp.array([0.5, 2.0]), jnp.array([0.0]))
    mass_noise = (jnp.array([0.7, 1.0, 1.4]), jnp.array([0.0, 0.2]))
    both = evaluate(POLICIES, key, (mass_grid, mass_noise), (3, 2), None)
    alone = [evaluate(POLICIES, key, (g,), (e,), None)[0] for g, e in ((mass_grid, 3), (mass_noise, 2))]
    assert [b.shape for b in both] == [(2, 2, 1, 3), (2, 3, 2, 2)]
    for b, a in zip(both, alone):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-5)


def test_repeated_call_is_bit_identical_and_reordered_policies_differ_only_by_rounding():
    env = pendulum()
    evaluate = jax.jit(make_grid_evaluator(env, linear_policy), static_argnums=3)
    grid, key = ((jnp.array([0.6, 1.3]), jnp.array([0.0, 0.25])),), jax.random.PRNGKey(9)
    (first,), (again,) = (evaluate(POLICIES, key, grid, (3,)) for _ in range(2))
    np.testing.assert_array_equal(np.asarray(first), np.asarray(again))
    # Reversed on the policy axis, each policy still meets the same keys: only its place in the batch
    # moved, which may change rounding (make_grid_evaluator's docstring) but not the episode here.
    (reordered,) = evaluate(POLICIES[::-1], key, grid, (3,))
    np.testing.assert_allclose(np.asarray(reordered)[::-1], np.asarray(first), rtol=1e-5, atol=1e-5)
    assert not np.allclose(np.asarray(reordered), np.asarray(first))  # the two policies do score differently


def test_noise_probability_extremes():
    env = pendulum()
    evaluate = jax.jit(make_grid_evaluator(env, linear_policy), static_argnums=3)
    key = jax.random.PRNGKey(0)
    (out,) = evaluate(POLICIES, key, ((jnp.array([1.0]), jnp.array([0.0, 1.0])),), (3,))
    out = np.asarray(out)
    # p = 1: every action is U(-1, 1) from the same keys, so the two policies score the same.
    np.testing.assert_array_equal(out[0, :, 1], out[1, :, 1])
    # p = 0 is clean evaluation: a rollout that never draws noise gives the same returns.
    clean = jax.jit(make_episode_return(env, lambda p, o, k: linear_policy(p, o)))
    keys = jax.random.split(key, 1 * 2 * 3).reshape(1, 2, 3, -1)
    for e in range(3):
        assert out[0, 0, 0, e] == pytest.approx(float(clean(POLICIES[0], keys[0, 0, e], 1.0, 0.0)), rel=1e-5)
    assert not np.allclose(out[0, :, 0], out[1, :, 0])  # at p = 0 the policies do differ


def test_paper_grids():
    assert len(MASS_GRID) == 21 and MASS_GRID[0] == 0.5 and MASS_GRID[-1] == 2.0 and 1.0 in MASS_GRID
    assert np.allclose(np.diff(MASS_GRID[:11]), 0.05) and np.allclose(np.diff(MASS_GRID[10:]), 0.1)
    assert len(NOISE_GRID) == 11 and NOISE_GRID[-1] == 0.5


def test_bootstrap_ci_brackets_the_mean():
    per_seed = np.array([[1.0, 10.0], [2.0, 10.0], [3.0, 10.0], [4.0, 10.0], [5.0, 10.0]])
    mean, lo, hi = bootstrap_ci(per_seed)
    np.testing.assert_allclose(mean, [3.0, 10.0])
    assert lo[0] < 3.0 < hi[0] and lo[1] == hi[1] == 10.0


def test_evaluate_runs_writes_the_documented_files(tmp_path):
    from arjax.config import CPU, validate
    from arjax.runner import run
    c = validate(CPU.replace(env="inverted_pendulum", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                             learning_starts=32, total_steps=60, episode_length=50, eval_envs=2, param_groups=2,
                             replay_capacity=1000, ratio=1, checkpoint_every=0, backend="spring"))
    folders = []
    for seed in (0, 1):
        folders.append(str(tmp_path / f"s{seed}"))
        run(c.replace(seed=seed), folders[-1], progress=lambda s: None)
    lines = []
    both = evaluate_runs(folders, "custom,noise", str(tmp_path / "out"), episodes=2, masses=(0.5, 1.5),
                         progress=lines.append)  # two grids in one call
    assert any(line.startswith("  100% of the episode steps") for line in lines)  # reported while it ran
    assert any(line.startswith("wrote ") and "eval_custom" in line for line in lines)  # and said where
    assert any("IQM [95% CI]" in line for line in lines)
    assert lines.index(next(x for x in lines if "100%" in x)) < lines.index(next(x for x in lines if "done in" in x))
    results = both["custom"]
    validate_results(results)
    validate_results(both["noise"])
    assert np.load(tmp_path / "out" / "eval_noise.npz")["returns_0"].shape == (2, 2, len(NOISE_GRID), 2)
    np.testing.assert_allclose(both["noise"]["methods"][next(iter(both["noise"]["methods"]))]["per_seed_mean"],
                               np.load(tmp_path / "out" / "eval_noise.npz")["returns_0"].mean(-1), rtol=1e-6)
    on_disk = json.loads((tmp_path / "out" / "eval_custom.json").read_text())
    validate_results(on_disk)
    (label,) = on_disk["methods"]
    assert on_disk["methods"][label]["seeds"] == [0, 1]
    npz = np.load(tmp_path / "out" / "eval_custom.npz")
    assert npz["returns_0"].shape == (2, 2, 1, 2)
    per_seed = npz["returns_0"].mean(-1)
    np.testing.assert_allclose(on_disk["methods"][label]["per_seed_mean"], per_seed, rtol=1e-6)
    assert (tmp_path / "out" / "eval_custom.png").stat().st_size > 1000
    agg = on_disk["methods"][label]["aggregate"]
    assert agg["iqm"][0] == pytest.approx(scipy.stats.trim_mean(per_seed.ravel(), 0.25), rel=1e-6)
    assert agg["relative_iqm"] is None  # these grids have no nominal point (masses 0.5 and 1.5)
    lines = []
    pole = evaluate_runs(folders, "custom", str(tmp_path / "pole"), episodes=2, masses=(0.5, 2.0), probs=(0.0,),
                         progress=lines.append, bodies=("pole",), max_parallel=3)["custom"]
    validate_results(pole)
    assert pole["bodies"] == ["pole"]
    # 2 policies x 4 items with at most 3 episodes in flight: 4 chunks of one item, and the progress lines
    # count those chunks (not ceil(8 / 3) = 3 of them), ending at exactly 100%.
    assert "as 4 lax.map chunks of 2" in next(x for x in lines if "lax.map chunks" in x)
    assert [x.split("%")[0].strip() for x in lines if "% of the episode" in x][-1] == "100"
    # A SIGTERM while the grid runs (sent from inside the call, by its progress callback) waits for the
    # files, then stops; before the compiled call it stops at once.
    from arjax.stopping import Stopped
    term = lambda line: os.kill(os.getpid(), signal.SIGTERM) if "% of the episode" in line else None
    handler = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Stopped, match="during the evaluation"):
        evaluate_runs(folders, "custom", str(tmp_path / "stopped"), episodes=2, masses=(0.5, 2.0), probs=(0.0,),
                      progress=term, bodies=("pole",), max_parallel=3)
    assert signal.getsignal(signal.SIGTERM) == handler
    assert json.loads((tmp_path / "stopped" / "eval_custom.json").read_text())["methods"] == pole["methods"]
    with pytest.raises(Stopped, match="outside a training epoch"):
        evaluate_runs(folders, "custom", str(tmp_path / "early"), episodes=2, masses=(0.5, 2.0), probs=(0.0,),
                      progress=lambda line: term("  0% of the episode") if line.startswith("evaluating") else None,
                      bodies=("pole",), max_parallel=3)
    assert not (tmp_path / "early" / "eval_custom.json").exists()
    with pytest.raises(EvaluationError, match="head"):
        evaluate_runs(folders, "custom", str(tmp_path / "x"), episodes=1, masses=(1.0,), probs=(0.0,),
                      progress=lambda s: None, bodies=("head",))
    adv = evaluate_against_adversary(folders, str(tmp_path / "out"), episodes=2, progress=lambda s: None)
    entry = adv["methods"][label]
    assert len(entry["per_seed_vs_adversary"]) == 2 and np.all(np.isfinite(entry["per_seed_vs_adversary"]))
    assert entry["nominal"]["ci_low"] <= entry["nominal"]["mean"] <= entry["nominal"]["ci_high"]
    assert (tmp_path / "out" / "eval_adversary.json").exists()
    broken = dict(on_disk, masses=[1.0])
    with pytest.raises(EvaluationError):
        validate_results(broken)


def test_grid_aggregates_against_numpy():
    from arjax.evaluate import grid_aggregates
    rng = np.random.default_rng(0)
    a, b = rng.uniform(100, 200, size=(5, 3, 2)), rng.uniform(50, 150, size=(5, 3, 2))
    results = {"masses": [0.5, 1.0, 2.0], "noise_probs": [0.0, 0.2],
               "methods": {"PR": {"per_seed_mean": a.tolist()}, "DDPG": {"per_seed_mean": b.tolist()}}}
    poi = grid_aggregates(results)["probability_of_improvement"]
    agg = results["methods"]["PR"]["aggregate"]
    assert agg["iqm"][0] == pytest.approx(scipy.stats.trim_mean(a.ravel(), 0.25))
    assert agg["mean"][0] == pytest.approx(a.mean()) and agg["iqm"][1] <= agg["iqm"][0] <= agg["iqm"][2]
    relative = a / a[:, 1:2, 0:1]  # each seed over its own return at mass 1.0, noise 0.0
    assert agg["relative_iqm"][0] == pytest.approx(scipy.stats.trim_mean(relative.ravel(), 0.25))
    pairs = np.mean([[np.mean(a[:, i, j][:, None] > b[:, i, j][None, :]) for j in range(2)] for i in range(3)])
    assert poi["PR"]["DDPG"][0] == pytest.approx(pairs)
    assert poi["PR"]["DDPG"][0] + poi["DDPG"]["PR"][0] == pytest.approx(1.0)


def test_missing_run_folder_is_a_clear_error(tmp_path):
    from arjax.evaluate import main
    assert main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2


@pytest.mark.parametrize("method,alpha", [("pr", 0.0), ("pr", 1.0), ("nr", 0.5)])
def test_adversarial_policy_is_the_joint_policy(method, alpha):
    from arjax import normalizer
    from arjax.config import CPU
    from arjax.networks import make_networks
    env = pendulum()
    c = CPU.replace(env="inverted_pendulum", method=method, hidden=(8,))
    nets = make_networks(env.obs_size, env.action_size, c.hidden, c.activation, c.critic_layer_norm)
    actor, adversary = nets.policy_init(jax.random.PRNGKey(0)), nets.policy_init(jax.random.PRNGKey(1))
    stats = normalizer.init(env.obs_size)
    obs = jax.random.normal(jax.random.PRNGKey(2), (env.obs_size,))
    joint = make_adversarial_policy(env, c)((actor, adversary, stats, jnp.float32(alpha)), obs, jax.random.PRNGKey(3))
    a, abar = nets.policy_apply(actor, obs), nets.policy_apply(adversary, obs)
    want = {("pr", 0.0): a, ("pr", 1.0): abar, ("nr", 0.5): 0.5 * a + 0.5 * abar}[(method, alpha)]
    np.testing.assert_allclose(joint, want, rtol=1e-6)
    assert not np.allclose(a, abar)


def test_a_grid_figures_legend_lies_below_its_axes_not_over_the_curves(tmp_path, monkeypatch):
    # Robust arms' upper bands reach the corner where matplotlib's "best" legend lands (results/fair/hopper).
    import matplotlib.pyplot as plt
    from arjax import plots
    drawn = []
    monkeypatch.setattr(plots.plt, "close", lambda fig: drawn.append(fig))
    methods = {f"arm {i}": {"mean": [[100.0 * i + m] for m in range(5)], "ci_low": [[0.0]] * 5,
                            "ci_high": [[1000.0]] * 5, "seeds": [0, 1]} for i in range(6)}
    plots.plot_grid({"env": "hopper", "grid": "mass", "episodes": 3, "masses": [0.5, 1.0, 1.2, 1.5, 2.0],
                     "noise_probs": [0.0], "methods": methods}, str(tmp_path / "eval_mass.png"))
    (fig,) = drawn
    (ax,) = fig.axes
    assert ax.get_legend() is None and len(fig.legends) == 1
    fig.canvas.draw()
    legend_box = fig.legends[0].get_window_extent()
    assert legend_box.y1 <= ax.get_window_extent().y0  # wholly under the axes (the x label's side)
    assert len(fig.legends[0].get_texts()) == 6
    plt.close(fig)


def test_an_alpha_ablations_curves_get_a_panel_per_arm_once_they_outnumber_the_colours(tmp_path, monkeypatch):
    # Twelve curves on one axes repeat the colour cycle, so two arms' curves would look alike.
    import matplotlib.pyplot as plt
    from arjax import plots
    drawn = []
    monkeypatch.setattr(plots.plt, "close", lambda fig: drawn.append(fig))
    grid = lambda labels: {"env": "hopper", "grid": "mass", "episodes": 3, "masses": [0.5, 1.0, 2.0],
                           "noise_probs": [0.0], "methods": {label: {"mean": [[1.0]] * 3, "ci_low": [[0.0]] * 3,
                                                                     "ci_high": [[2.0]] * 3, "seeds": [0]}
                                                             for label in labels}}
    sweep = [f"{m} N=10 param a={a:g}" for m in ("PR", "NR") for a in (0, 0.01, 0.05, 0.1, 0.15, 0.2)]
    plots.plot_grid(grid(sweep), str(tmp_path / "sweep.png"))
    plots.plot_grid(grid([f"arm {i}" for i in range(12)]), str(tmp_path / "arms.png"))
    plots.plot_grid(grid(sweep[:6]), str(tmp_path / "one.png"))
    by_panels, one_axes, one_arm = drawn
    assert [ax.get_title() for ax in by_panels.axes] == ["PR N=10 param", "NR N=10 param"]
    for ax in by_panels.axes:
        assert [t.get_text() for t in ax.get_legend().get_texts()] == [
            f"a={a:g} (1 seeds)" for a in (0, 0.01, 0.05, 0.1, 0.15, 0.2)]
        assert len({line.get_color() for line in ax.get_lines()}) == 6
    assert len(one_axes.axes) == 1 and len(one_arm.axes) == 1  # not sweeps, or within the colours
    monkeypatch.undo()
    for fig in drawn:
        plt.close(fig)
