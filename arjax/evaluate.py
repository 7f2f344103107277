"""Run folders evaluated on the paper's robustness grids in one compiled call (the kernel is arjax/grid.py,
the folders' I/O arjax/run_io.py), and ``python -m arjax.evaluate``.

    python -m arjax.evaluate runs/A runs/B --grid mass --out results/X [--episodes 100]
    python -m arjax.evaluate runs/A-s0 ... runs/A-s4 --grid mass,mass_noise --out results/X   # the paper's full evaluation

One jitted function evaluates the deterministic actor (no adversary) over relative mass x noise
probability x episodes x every stacked policy, for one or several grids at once: the episodes of all
of them form one flat batch of envs (``vmap``), ``lax.scan`` runs over time. Episodes run from a fresh
reset to the time limit; the return counts only the steps up to the first done. Run folders whose
configs differ only in the seed form one method, and their policies stack on a leading axis; methods
with the same network shapes share the call.

Outputs per grid: ``eval_<grid>.npz`` (every episode's return, shape methods x seeds x masses x probs x
episodes, plus the axes), ``eval_<grid>.json`` (schema below) and ``eval_<grid>.png``.

JSON schema (``SCHEMA_VERSION`` 1)::

    {"schema": 1, "grid": str, "env": str, "masses": [M], "noise_probs": [N], "episodes": int,
     "bodies": "all" | [body names whose mass is scaled], "seed": int,   # the episodes' key (absent from older files)
     "methods": {label: {"runs": [folder], "seeds": [int],
                         "per_seed_mean": [[[float] * N] * M] per seed,        # seeds x M x N
                         "mean": [[float] * N] * M, "ci_low": ..., "ci_high": ...},   # across seeds
                         "aggregate": {"iqm": [v, lo, hi], "mean": [v, lo, hi],       # over the whole grid
                                       "relative_iqm": [v, lo, hi] or null}}},
     "probability_of_improvement": {label: {other: [v, lo, hi]}},
     "env_steps_per_s": float, "seconds": float,   # of the whole call: grids evaluated together share them
     "device": str}   # the card or CPU that ran the episodes (absent from older files)

Aggregation is per seed first (mean over that seed's episodes), then across seeds: the mean of the
per-seed means with a 95% bootstrap interval over seeds. Episodes are never pooled across seeds.
``aggregate`` summarises a method over the whole grid (arjax.stats): the IQM and the mean of its seeds x
grid-point scores with 95% stratified bootstrap intervals (each grid point's seeds resampled), and
``relative_iqm``, the same IQM of each seed's return divided by that seed's own return at nominal mass
without noise (null where the grid lacks that point): a policy that barely moves cannot look robust by it.
``probability_of_improvement[a][b]`` is the probability that a seed of method a beats a seed of method b
at a grid point, averaged over the grid points, with its stratified bootstrap interval.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from arjax.cli import run_command
from arjax.grid import (GRIDS, MAX_PARALLEL_EPISODES, EvaluationError, call_size, grid_names, grid_spec,
                        make_adversarial_policy, make_grid_evaluator, make_policy)
from arjax.run_io import POLICIES, load_policies, load_runs, write_grid
from arjax.stats import bootstrap_ci
from arjax.stopping import sigterm_waits_once_started

SCHEMA_VERSION = 1


def evaluate_runs(folders, grid, out, episodes=None, masses=None, probs=None, seed=0, progress=print, bodies=None,
                  max_parallel=MAX_PARALLEL_EPISODES, labels=None, policy="latest", then=None):
    """Evaluate run folders on one or more grids (``"mass,mass_noise"``) and write eval_<grid>.{npz,json,png}
    into ``out``; returns {grid: results}. ``masses``/``probs``/``episodes`` override every named grid's.
    Methods whose actors have the same shape are stacked on the policy axis, so all of them and all the
    grids run in one compiled call. ``bodies`` restricts the relative mass to the named bodies (e.g.
    ("torso",)); by default all bodies scale. At most ``max_parallel`` episodes are in flight at once
    (more run as chunks of the same program). ``labels`` ({folder: label}) names the methods. ``policy``:
    "latest" or "best" (``load_policies``); each folder's epoch and source are printed. A SIGTERM after the
    first compiled call started waits until the files are written and ``then(results)`` has run (a caller's
    own files: an experiment's summary), then raises arjax.stopping.Stopped."""
    names = grid_names(grid)
    specs = {}
    for name in names:
        specs[name] = grid_spec(name, masses, probs, episodes)
        if any(m <= 0 for m in specs[name][0]):
            raise EvaluationError(f"masses must be > 0, got {specs[name][0]}")
        if any(not 0 <= q <= 1 for q in specs[name][1]):
            raise EvaluationError(f"noise probabilities must be in [0, 1], got {specs[name][1]}")
    methods = load_runs(folders, labels)
    os.makedirs(out, exist_ok=True)
    # From the first compiled call on, a SIGTERM waits for the files: the call cannot be cut short, and
    # stopping after it would throw its result away; during loading or a compile it still stops at once.
    with sigterm_waits_once_started("the evaluation") as start_waiting:
        t_all = time.time()
        returns, steps_all, env_name = _grid_returns(methods, specs, seed, bodies, max_parallel, policy, progress,
                                                     start_waiting)
        written = _write_grids(out, methods, specs, returns, env_name, seed, bodies, time.time() - t_all,
                               steps_all, progress)
        if then is not None:
            then(written)
        return written


def _grid_returns(methods, specs, seed, bodies, max_parallel, policy, progress, start_waiting):
    """({label: [returns (seeds, M, N, E) per grid]}, env steps run, env name): one compiled call per group of
    methods whose actors share a shape; ``start_waiting()`` is called once each call is compiled."""
    import jax
    names = list(specs)
    returns, steps_all, env_name = {}, 0, None
    key, grids = jax.random.PRNGKey(seed), tuple((m, q) for m, q, _ in specs.values())
    for group in _same_shape_groups(methods):
        loaded = [(label, *load_policies(methods[label], policy, progress)) for label in group]
        c = loaded[0][2].config
        env_name = c.env
        env = loaded[0][2].env
        if bodies:
            from arjax.envs import make_vec_env
            try:
                env = make_vec_env(c.env, c.resolved_backend, c.episode_length, c.ls_iterations,
                                   scaled_bodies=tuple(bodies))
            except ValueError as exc:
                raise EvaluationError(str(exc)) from exc
        stacked = jax.tree.map(lambda *xs: np.concatenate(xs), *[params for _, params, _ in loaded])
        n_policies = sum(len(methods[label]) for label in group)
        n_episodes, n_chunks, per_chunk = call_size(n_policies, specs.values(), max_parallel or None)
        chunks = f", as {n_chunks} lax.map chunks of {n_policies * per_chunk}" if n_chunks > 1 else ""
        progress(f"evaluating {', '.join(group)} ({n_policies} policies) on {', '.join(names)}: {n_episodes} "
                 f"episodes of {c.episode_length} steps ({n_episodes * c.episode_length:,} env steps) in one "
                 f"compiled call{chunks}")
        reporter = progress_reporter(progress, n_chunks, c.episode_length)
        evaluate = jax.jit(make_grid_evaluator(env, make_policy(env, c), reporter), static_argnums=(3, 4))
        t0 = time.time()
        compiled = evaluate.lower(stacked, key, grids, tuple(e for _, _, e in specs.values()),
                                  max_parallel or None).compile()
        t1 = time.time()
        start_waiting()
        out_grids = [np.asarray(r) for r in compiled(stacked, key, grids)]
        jax.effects_barrier()  # the last progress lines print before "done"
        dt = time.time() - t1
        steps_all += n_episodes * c.episode_length
        progress(f"  done in {time.time() - t0:.1f}s (compile {t1 - t0:.1f}s), "
                 f"{n_episodes * c.episode_length / dt:,.0f} env steps/s after the compile")
        start = 0
        for label in group:
            k = len(methods[label])
            returns[label] = [r[start:start + k] for r in out_grids]
            start += k
    return returns, steps_all, env_name


def _write_grids(out, methods, specs, returns, env_name, seed, bodies, seconds, steps_all, progress) -> dict:
    """eval_<grid>.{json,npz,png} for every grid of ``specs`` (the schema above); returns {grid: results}."""
    import jax
    written = {}
    for i, (name, (g_masses, g_probs, g_episodes)) in enumerate(specs.items()):
        results = {"schema": SCHEMA_VERSION, "grid": name, "env": env_name, "masses": list(g_masses),
                   "noise_probs": list(g_probs), "episodes": g_episodes, "bodies": list(bodies) if bodies else "all",
                   "seed": seed, "methods": {}, "seconds": seconds, "env_steps_per_s": steps_all / seconds,
                   "device": jax.devices()[0].device_kind}
        for label, runs in methods.items():
            per_seed = returns[label][i].mean(axis=-1)  # seeds x M x N
            mean, lo, hi = bootstrap_ci(per_seed)
            results["methods"][label] = {"runs": [f for f, _ in runs], "seeds": [cfg.seed for _, cfg in runs],
                                         "per_seed_mean": per_seed.tolist(), "mean": mean.tolist(),
                                         "ci_low": lo.tolist(), "ci_high": hi.tolist()}
        results.update(grid_aggregates(results))
        write_grid(out, results, dict(masses=np.asarray(g_masses), noise_probs=np.asarray(g_probs),
                                      labels=np.asarray(list(methods)),
                                      **{f"returns_{j}": returns[label][i] for j, label in enumerate(methods)}))
        written[name] = results
        progress(summary_table(results))
        progress(f"wrote {os.path.join(out, f'eval_{name}')}.json, .npz and .png")
    return written


def summary_table(results: dict) -> str:
    """A few lines per grid: each method's IQM over seeds x grid points with its 95% interval, and the IQM
    relative to its own nominal return where the grid has that point."""
    lines = [f"{results['grid']} grid, {results['env']}:  IQM [95% CI]   relative to own nominal"]
    for label, m in results["methods"].items():
        agg = m["aggregate"]
        v, lo, hi = agg["iqm"]
        rel = agg["relative_iqm"]
        lines.append(f"  {label:<28s} {v:9.1f} [{lo:.1f}, {hi:.1f}]"
                     + (f"   {rel[0]:.2f} [{rel[1]:.2f}, {rel[2]:.2f}]" if rel else "   -")
                     + f"   ({len(m['seeds'])} seeds)")
    return "\n".join(lines)


def grid_aggregates(results: dict) -> dict:
    """Each method's ``aggregate`` (written into results["methods"]) and the pairwise
    ``probability_of_improvement``, from the per-seed means (see the module docstring)."""
    from arjax import stats
    masses, probs = results["masses"], results["noise_probs"]
    nominal = (masses.index(1.0), probs.index(0.0)) if 1.0 in masses and 0.0 in probs else None
    scores = {}
    for label, m in results["methods"].items():
        per_seed = np.asarray(m["per_seed_mean"], np.float64)  # seeds x M x N
        flat = per_seed.reshape(per_seed.shape[0], -1)  # runs x tasks
        scores[label] = flat
        agg = {"iqm": list(stats.interval(flat, stats.iqm)), "mean": list(stats.interval(flat, stats.mean)),
               "relative_iqm": None}
        if nominal is not None:
            own = per_seed[:, nominal[0], nominal[1]][:, None]
            if np.all(own > 0):  # a ratio to a negative or zero return means nothing
                agg["relative_iqm"] = list(stats.interval(flat / own, stats.iqm))
        m["aggregate"] = agg
    poi = {a: {b: list(stats.poi_interval(scores[a], scores[b])) for b in scores if b != a} for a in scores}
    return {"probability_of_improvement": poi}


def progress_reporter(progress, n_chunks: int, episode_length: int):
    """A host function ``report(chunk, steps_done)`` for ``make_grid_evaluator`` that prints a line each
    time another tenth of the call's episode steps is done, with the time left extrapolated from the
    rate since the first report (which comes after the compile, so the estimate leaves it out)."""
    total = n_chunks * episode_length
    seen = {"tenths": 0, "first": None}  # this one call's state, kept by the closure

    def report(chunk, steps_done):
        done = int(chunk) * episode_length + int(steps_done)  # episode steps, counted per episode
        now = time.time()
        if seen["first"] is None:
            seen["first"] = (now, done)
        if 10 * done // total <= seen["tenths"]:
            return
        seen["tenths"] = 10 * done // total
        t_first, done_first = seen["first"]
        rate_known = done_first < done < total
        left = f", about {(now - t_first) / (done - done_first) * (total - done):.0f}s left" if rate_known else ""
        progress(f"  {done / total:.0%} of the episode steps{left}")

    return report


def _same_shape_groups(methods):
    """Method labels grouped so that each group's actors and envs share one compiled evaluator."""
    groups = {}
    for label, runs in methods.items():
        c = runs[0][1]
        shape = (c.resolved_backend, c.episode_length, c.ls_iterations, tuple(c.hidden), c.activation,
                 c.critic_layer_norm, c.obs_norm, c.obs_clip)
        groups.setdefault(shape, []).append(label)
    return list(groups.values())


def restored_state(folder, config, trainer):
    """The TrainState of a run folder's newest checkpoint."""
    import jax

    from arjax import checkpoint
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(config.seed))
    return checkpoint.restore(os.path.join(folder, "checkpoints"), abstract, config.digest())[0]


def best_response(folder, steps, seed=0, progress=print, state=None):
    """Freeze a run's actor, give it a fresh adversary, and train adversary and critic for ``steps`` env
    steps under the run's criterion and alpha. ``state`` is the run's restored TrainState, where the
    caller holds it already. Returns the resulting train state (its adversary is the best response found)
    and the run's config."""
    import jax

    from arjax.loop import Member, train_epochs
    from arjax.run_io import read_config
    from arjax.train import make_trainer
    config = read_config(folder)
    if config.method == "baseline":
        raise EvaluationError(f"{folder}: a best response needs a criterion (pr or nr), not the DDPG baseline")
    trainer = make_trainer(config)
    ts = restored_state(folder, config, trainer) if state is None else state
    br_config = config.replace(freeze_actor=True, exploration="none", off_policy=False, eval_every=0,
                               eval_inline=False, checkpoint_every=0,
                               total_steps=int(steps) + config.prefill_steps * config.num_envs)
    br = make_trainer(br_config, trainer.env)
    fresh = jax.jit(br.init)(jax.random.PRNGKey(10_000 + seed), config.alpha)
    ts = jax.device_put(ts)._replace(adversary=fresh.adversary, adversary_target=fresh.adversary,
                                     adversary_opt=fresh.adversary_opt, key=fresh.key,
                                     adversary_noise=fresh.adversary_noise)
    # no donation: the adversary and its target start as the same arrays
    ts, rows = train_epochs(br_config, [Member(folder, None, br_config)], ts, jax.jit(br.epoch), None, first=0,
                            n_epochs=br_config.epochs, stacked=False, progress=progress,
                            checkpoints=os.path.join(folder, "checkpoints"))
    progress(f"{folder}: best-response adversary trained for {br_config.epochs * br_config.steps_per_epoch * br_config.num_envs} "
             f"env steps (adversary loss {rows[-1]['training/adversary_loss']:.3g})")
    return ts, config


def evaluate_against_adversary(folders, out, episodes=100, seed=0, progress=print, best_response_steps=0) -> dict:
    """Nominal return vs the return against each run's own learned adversary (nominal mass, no noise).
    Writes eval_adversary.json: per method, per-seed means and the across-seed mean with a 95% CI."""
    import jax
    import jax.numpy as jnp

    from arjax.grid import make_batch_return
    from arjax.run_io import write_json_atomic
    from arjax.train import make_trainer
    methods = load_runs(folders)
    results = {"schema": SCHEMA_VERSION, "grid": "adversary", "episodes": int(episodes), "methods": {}}
    for label, runs in methods.items():
        config = runs[0][1]
        if config.method == "baseline":
            progress(f"{label}: DDPG has no adversary; skipped")
            continue
        trainer = make_trainer(config)
        nominal, attacked, best = [], [], []
        run_clean = jax.jit(_nominal_returns(make_batch_return(trainer.env, make_policy(trainer.env, config))))
        run_joint = jax.jit(_nominal_returns(make_batch_return(trainer.env, make_adversarial_policy(trainer.env, config))))
        keys = jax.random.split(jax.random.PRNGKey(seed), int(episodes))
        alpha = jnp.float32(config.alpha)
        for folder, cfg in runs:
            ts = restored_state(folder, cfg, trainer)
            nominal.append(float(np.mean(run_clean((ts.actor, ts.obs_stats), keys))))
            attacked.append(float(np.mean(run_joint((ts.actor, ts.adversary, ts.obs_stats, alpha), keys))))
            if best_response_steps:
                br, _ = best_response(folder, best_response_steps, seed, progress, state=ts)
                best.append(float(np.mean(run_joint((ts.actor, br.adversary, ts.obs_stats, alpha), keys))))
        entry = {"runs": [f for f, _ in runs], "seeds": [c.seed for _, c in runs], "alpha": config.alpha,
                 "criterion": config.method, "per_seed_nominal": nominal, "per_seed_vs_adversary": attacked}
        if best:
            entry["per_seed_vs_best_response"] = best
            entry["best_response_steps"] = int(best_response_steps)
        for name, values in (("nominal", nominal), ("vs_adversary", attacked), ("vs_best_response", best)):
            if not values:
                continue
            mean, lo, hi = bootstrap_ci(np.asarray(values)[:, None])
            entry[name] = {"mean": float(mean[0]), "ci_low": float(lo[0]), "ci_high": float(hi[0])}
        results["methods"][label] = entry
        br_text = f", against a best response {entry['vs_best_response']['mean']:.1f}" if best else ""
        progress(f"{label}: nominal {entry['nominal']['mean']:.1f}, against its adversary "
                 f"{entry['vs_adversary']['mean']:.1f}{br_text} ({len(runs)} seed(s))")
    os.makedirs(out, exist_ok=True)
    write_json_atomic(os.path.join(out, "eval_adversary.json"), results)
    return results


def _nominal_returns(batch_return):
    """(params, keys (E,)) -> the returns of E episodes of one policy at nominal mass, without noise."""
    import jax
    import jax.numpy as jnp

    def returns(params, keys):
        ones = jnp.ones((1, keys.shape[0]))
        return batch_return(jax.tree.map(lambda x: x[None], params), keys[None], ones, 0.0 * ones)[0]
    return returns


def validate_results(results: dict) -> None:
    """Check a results dict against the documented schema (raises EvaluationError)."""
    need = {"schema": int, "grid": str, "env": str, "masses": list, "noise_probs": list, "episodes": int,
            "methods": dict, "seconds": float, "env_steps_per_s": float}
    for k, t in need.items():
        if not isinstance(results.get(k), t):
            raise EvaluationError(f"results[{k!r}] must be {t.__name__}")
    M, N = len(results["masses"]), len(results["noise_probs"])
    for label, m in results["methods"].items():
        for k in ("mean", "ci_low", "ci_high"):
            if np.shape(m[k]) != (M, N):
                raise EvaluationError(f"{label}.{k} has shape {np.shape(m[k])}, want {(M, N)}")
        if np.shape(m["per_seed_mean"]) != (len(m["seeds"]), M, N):
            raise EvaluationError(f"{label}.per_seed_mean has the wrong shape")
        if not np.all(np.asarray(m["ci_low"]) <= np.asarray(m["ci_high"]) + 1e-9):
            raise EvaluationError(f"{label}: ci_low above ci_high")


def _floats(text):
    return tuple(float(x) for x in text.split(",") if x)


def main(argv=None):
    from arjax.cli import OneLineErrors
    p = OneLineErrors(prog="python -m arjax.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", help="run folders (several seeds of one config form one method)")
    p.add_argument("--grid", default="mass",
                   help=f"one or more of {', '.join(sorted(GRIDS) + ['custom'])}, comma-separated; several run as "
                        "one compiled call (the paper's full evaluation: mass,mass_noise)")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--masses", type=_floats, default=None, help="custom relative masses, e.g. 0.5,1,2")
    p.add_argument("--noise-probs", type=_floats, default=None, help="custom noise probabilities")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", default="latest", choices=POLICIES,
                   help="latest: the latest checkpoint's policy; best: the best evaluation's during training "
                        "(policy_best.npz)")
    p.add_argument("--bodies", default=None, help="scale only these bodies' mass, e.g. torso or torso,thigh")
    p.add_argument("--max-parallel", type=int, default=MAX_PARALLEL_EPISODES,
                   help="episodes in flight at once; a larger grid runs as lax.map chunks of one compiled call")
    p.add_argument("--against-adversary", action="store_true",
                   help="also compare the nominal return with the return against each run's learned adversary")
    p.add_argument("--best-response-steps", type=int, default=0,
                   help="with --against-adversary: also train a fresh adversary against the frozen actor for "
                        "this many env steps and evaluate against it")
    args = p.parse_args(argv)
    return run_command(lambda: _main(args))


def _main(args) -> int:
    for folder in args.runs:
        if not os.path.isdir(folder):
            raise EvaluationError(f"run folder {folder!r} does not exist")
    if args.masses and any(m <= 0 for m in args.masses):
        raise EvaluationError(f"masses must be > 0, got {args.masses}")
    if args.noise_probs and any(not 0 <= q <= 1 for q in args.noise_probs):
        raise EvaluationError(f"noise probabilities must be in [0, 1], got {args.noise_probs}")
    if args.max_parallel < 1:
        raise EvaluationError(f"max_parallel must be >= 1, got {args.max_parallel}")
    bodies = tuple(b for b in args.bodies.split(",") if b) if args.bodies else None
    evaluate_runs(args.runs, grid_names(args.grid), args.out, args.episodes, args.masses, args.noise_probs, args.seed,
                  bodies=bodies, max_parallel=args.max_parallel, policy=args.policy)
    if args.against_adversary:
        evaluate_against_adversary(args.runs, args.out, args.episodes or 100, args.seed,
                                   best_response_steps=args.best_response_steps)
    return 0


# ``arjax.evaluate(...)`` is the Python API's evaluate (arjax/api.py); the module stays a module.
from arjax.api import make_module_callable  # noqa: E402

make_module_callable(__name__, "evaluate")


if __name__ == "__main__":
    sys.exit(main())
