"""The robustness grids of the paper in one compiled call, and ``python -m arjax.evaluate``.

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
     "env_steps_per_s": float, "seconds": float}   # of the whole call: grids evaluated together share them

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

import argparse
import json
import os
import sys
import time
from typing import Optional, Sequence

import numpy as np

SCHEMA_VERSION = 1
MASS_GRID = tuple(np.round(np.r_[np.arange(0.5, 1.0, 0.05), np.arange(1.0, 2.0001, 0.1)], 4).tolist())
NOISE_GRID = tuple(np.round(np.arange(0.0, 0.5001, 0.05), 4).tolist())
MASS_NOISE_MASSES = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0)
GRIDS = {
    "mass": (MASS_GRID, (0.0,), 100),
    "noise": ((1.0,), NOISE_GRID, 100),
    "mass_noise": (MASS_NOISE_MASSES, NOISE_GRID, 10),
}


MAX_PARALLEL_EPISODES = 32768  # episodes in flight at once; ~0.6 GiB of Hopper MJX state on a GPU


class EvaluationError(ValueError):
    pass


def make_grid_evaluator(env, policy, on_progress=None):
    """``evaluate(params, key, grids, episodes, max_parallel=None) -> [returns (P, M, N, E) per grid]``: one program.

    ``grids`` is a sequence of (masses (M,), probs (N,)) pairs and ``episodes`` the matching tuple of
    episode counts (static); several grids (the paper's ``mass`` and ``mass_noise``) run as one batch of
    one compiled call. Every policy is evaluated with the same keys (common random numbers), so
    differences between policies are not noise draws; a grid's keys come from ``key`` alone, so it
    gets the same keys whether run alone or beside others. The same call repeated is bit-identical, but
    a policy's place in the batch can change its rounding, and contact-rich envs can grow that into a
    different episode: on Ant on CPU, one set of policies moved within the batch changed 2-6% of its
    episodes, by less than their seeds' spread. ``params`` is any pytree with a leading policy
    axis P; ``policy(params_one, obs, key) -> action``. With ``max_parallel`` set and P x (all grids'
    points x episodes) above it, the items run as a ``lax.map`` over chunks: still one compiled call,
    with a bounded memory peak. ``on_progress(chunk, steps_done)`` is called from inside the call, ten
    times per chunk (see ``make_batch_return``).
    """
    import jax
    import jax.numpy as jnp

    from arjax.envs import make_batch_return, map_chunks
    batch_return = make_batch_return(env, policy, on_progress)

    def grid_items(key, masses, probs, episodes):
        n_m, n_p = masses.shape[0], probs.shape[0]
        keys = jax.random.split(key, n_m * n_p * episodes)
        return keys, jnp.repeat(masses, n_p * episodes), jnp.tile(jnp.repeat(probs, episodes), n_m)

    def run_items(params, keys, mass, prob, max_parallel):
        n_policies, items = jax.tree.leaves(params)[0].shape[0], keys.shape[0]
        on_policies = lambda x: jnp.broadcast_to(x, (n_policies,) + x.shape)
        run = lambda k, m, q, chunk=0: batch_return(params, on_policies(k), on_policies(m), on_policies(q), chunk)
        n_chunks, per_chunk = chunking(n_policies, items, max_parallel)
        if n_chunks == 1:
            return run(keys, mass, prob)
        # map_chunks stacks items on the leading axis, so each chunk's (P, per_chunk) comes out transposed.
        return map_chunks(lambda i, k, m, q: run(k, m, q, i).T, per_chunk, keys, mass, prob).T

    def evaluate(params, key, grids, episodes, max_parallel=None):
        grids = [(jnp.asarray(m, jnp.float32), jnp.asarray(q, jnp.float32)) for m, q in grids]
        parts = [grid_items(key, m, q, e) for (m, q), e in zip(grids, episodes)]
        out = run_items(params, *(jnp.concatenate(x) for x in zip(*parts)), max_parallel)
        results, start = [], 0
        for (m, q), e in zip(grids, episodes):
            size = m.shape[0] * q.shape[0] * e
            results.append(out[:, start:start + size].reshape(out.shape[0], m.shape[0], q.shape[0], e))
            start += size
        return results

    return evaluate


def chunking(n_policies: int, items: int, max_parallel: Optional[int]):
    """(chunks, grid items per chunk) when at most ``max_parallel`` of P x items episodes may run at once."""
    if max_parallel is None or n_policies * items <= max_parallel:
        return 1, items
    per_chunk = max(1, max_parallel // n_policies)
    return -(-items // per_chunk), per_chunk


def call_size(n_policies: int, specs, max_parallel: Optional[int]):
    """(episodes, chunks, grid items per chunk) of one grid evaluator call over ``specs``, a (masses,
    probs, episodes) triple per grid: what ``evaluate_runs`` announces and its progress lines count."""
    items = sum(len(m) * len(q) * e for m, q, e in specs)
    return (n_policies * items, *chunking(n_policies, items, max_parallel))


def bootstrap_ci(per_seed: np.ndarray, key: int = 0, resamples: int = 2000, level: float = 0.95):
    """Mean over the leading (seed) axis and its percentile bootstrap interval."""
    rng = np.random.default_rng(key)
    n = per_seed.shape[0]
    idx = rng.integers(0, n, size=(resamples, n))
    means = per_seed[idx].mean(axis=1)
    lo, hi = np.percentile(means, [100 * (1 - level) / 2, 100 * (1 + level) / 2], axis=0)
    return per_seed.mean(axis=0), lo, hi


def method_label(config) -> str:
    """The name a method gets from its config when no label is given. The training variants are named
    too, as the experiments name their arms, so runs evaluated in separate calls can be told apart."""
    from arjax.config import DOMAIN_RANDOMISATION
    label = "DDPG" if config.method == "baseline" else f"{config.method.upper()} a={config.alpha} N={config.ratio}"
    if config.mass_range is not None:
        lo, hi = config.mass_range
        label += " domain-randomised" + ("" if (lo, hi) == DOMAIN_RANDOMISATION else f" U({lo:g}, {hi:g})")
    if config.train_action_noise_prob > 0:
        label += f" random-action noise {config.train_action_noise_prob:g}"
    if config.off_policy:
        label += " off-policy"
    if config.flipped:
        label += " MaxMin"
    return label


def load_runs(folders: Sequence[str], labels: Optional[dict] = None):
    """Group run folders into methods (same config but the seed). Returns {label: [(folder, config)]}.
    ``labels`` ({folder: label}) names a method after its first folder instead of its config."""
    from arjax import export
    from arjax.config import Config
    groups = {}
    for folder in folders:
        path = os.path.join(folder, "config.json")
        exported = os.path.join(folder, export.LATEST)
        if os.path.isfile(path):
            with open(path) as f:
                config = Config.from_dict(json.load(f)["config"])
        elif os.path.isfile(exported):  # a folder that holds only the exported policy
            config = _exported(exported).config
        else:
            raise EvaluationError(f"run folder {folder!r} has no config.json nor {export.LATEST}")
        key = json.dumps({k: v for k, v in config.to_dict().items() if k not in ("seed", "total_steps")},
                         sort_keys=True, default=str)
        groups.setdefault(key, []).append((folder, config))
    labelled = {}
    for runs in groups.values():
        label = (labels or {}).get(runs[0][0], method_label(runs[0][1]))
        while label in labelled:
            label += "'"
        labelled[label] = runs
    envs = {c.env for runs in labelled.values() for _, c in runs}
    if len(envs) != 1:
        raise EvaluationError(f"runs mix environments {sorted(envs)}: evaluate one env at a time")
    return labelled


def _exported(path):
    from arjax import export
    try:
        return export.load_exported(path)
    except export.ExportError as exc:
        raise EvaluationError(str(exc)) from exc


POLICIES = ("latest", "best")


def load_policies(runs, which: str = "latest", progress=None):
    """Stack the actors and normalisers of one method's runs. ``which``: "latest", the latest checkpoint's
    policy, read from the exported policy.npz where it is of that epoch (or the folder has no checkpoints)
    and else restored from the checkpoint; or "best", policy_best.npz, the best evaluation's during
    training. ``progress`` is told, per folder, which epoch and source were used."""
    import jax

    from arjax import checkpoint, export
    from arjax.train import make_trainer
    if which not in POLICIES:
        raise EvaluationError(f"policy must be one of {', '.join(POLICIES)}, got {which!r}")
    params = []
    trainer = None
    for folder, config in runs:
        trainer = trainer or make_trainer(config)
        ckpt = os.path.join(folder, "checkpoints")
        latest = checkpoint.latest_epoch(ckpt)
        path = os.path.join(folder, export.BEST if which == "best" else export.LATEST)
        policy = _exported(path) if which == "best" or os.path.isfile(path) else None
        if which == "latest" and policy is not None and latest is not None and policy.meta["epoch"] != latest:
            policy = None  # the export lags a checkpoint (a kill between the two): the checkpoint is newer
        if policy is not None:
            if policy.meta["digest"] != config.digest():
                raise EvaluationError(f"{path!r} holds a policy of another config than {folder!r}/config.json")
            params.append((policy.actor, policy.obs_stats))
            epoch, source = policy.meta["epoch"], os.path.basename(path)
        elif latest is None:
            raise EvaluationError(f"run folder {folder!r} has no checkpoint nor {export.LATEST}")
        else:
            abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(config.seed))
            state, epoch, _ = checkpoint.restore(ckpt, abstract, config.digest())
            params.append((state.actor, state.obs_stats))
            source = "checkpoint"
        if progress is not None:
            progress(f"  {folder}: epoch {epoch} ({source})")
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params), trainer


def grid_names(grid) -> tuple:
    """"mass" or "mass,mass_noise" (or a sequence of names) -> the grid names, checked."""
    names = tuple(g for g in (grid.split(",") if isinstance(grid, str) else grid) if g)
    unknown = [g for g in names if g not in GRIDS and g != "custom"]
    if not names or unknown:
        raise EvaluationError(f"grid must be one or more of {sorted(GRIDS) + ['custom']}, got {grid!r}")
    return names


def evaluate_runs(folders, grid, out, episodes=None, masses=None, probs=None, seed=0, progress=print, bodies=None,
                  max_parallel=MAX_PARALLEL_EPISODES, labels=None, policy="latest"):
    """Evaluate run folders on one or more grids (``"mass,mass_noise"``) and write eval_<grid>.{npz,json,png}
    into ``out``; returns {grid: results}. ``masses``/``probs``/``episodes`` override every named grid's.
    Methods whose actors have the same shape are stacked on the policy axis, so all of them and all the
    grids run in one compiled call. ``bodies`` restricts the relative mass to the named bodies (e.g.
    ("torso",)); by default all bodies scale. At most ``max_parallel`` episodes are in flight at once
    (more run as chunks of the same program). ``labels`` ({folder: label}) names the methods. ``policy``:
    "latest" or "best" (``load_policies``); each folder's epoch and source are printed."""
    import jax

    names = grid_names(grid)
    specs = {}
    for name in names:
        g_masses, g_probs, g_episodes = GRIDS.get(name, ((1.0,), (0.0,), 10))
        specs[name] = (tuple(masses or g_masses), tuple(probs or g_probs), int(episodes or g_episodes))
        if any(m <= 0 for m in specs[name][0]):
            raise EvaluationError(f"masses must be > 0, got {specs[name][0]}")
        if any(not 0 <= q <= 1 for q in specs[name][1]):
            raise EvaluationError(f"noise probabilities must be in [0, 1], got {specs[name][1]}")
    methods = load_runs(folders, labels)
    os.makedirs(out, exist_ok=True)
    returns = {}  # label -> [returns (seeds, M, N, E) per grid]
    t_all, steps_all, env_name = time.time(), 0, None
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
        out_grids = evaluate(stacked, jax.random.PRNGKey(seed), tuple((m, q) for m, q, _ in specs.values()),
                             tuple(e for _, _, e in specs.values()), max_parallel or None)
        out_grids = [np.asarray(r) for r in out_grids]
        jax.effects_barrier()  # the last progress lines print before "done"
        dt = time.time() - t0
        steps_all += n_episodes * c.episode_length
        progress(f"  done in {dt:.1f}s (compile included), {n_episodes * c.episode_length / dt:,.0f} env steps/s")
        start = 0
        for label in group:
            k = len(methods[label])
            returns[label] = [r[start:start + k] for r in out_grids]
            start += k
    seconds = time.time() - t_all
    written = {}
    for i, name in enumerate(names):
        g_masses, g_probs, g_episodes = specs[name]
        results = {"schema": SCHEMA_VERSION, "grid": name, "env": env_name, "masses": list(g_masses),
                   "noise_probs": list(g_probs), "episodes": g_episodes, "bodies": list(bodies) if bodies else "all",
                   "seed": seed,
                   "methods": {}, "seconds": seconds, "env_steps_per_s": steps_all / seconds}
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
    return written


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


def write_grid(out: str, results: dict, arrays: dict) -> None:
    """``eval_<grid>.{npz,json,png}`` of one grid's results (schema above) and its npz arrays, each file
    replaced whole."""
    from arjax.plots import plot_grid
    from arjax.runner import write_json_atomic
    name = results["grid"]
    tmp = os.path.join(out, f"eval_{name}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, os.path.join(out, f"eval_{name}.npz"))
    write_json_atomic(os.path.join(out, f"eval_{name}.json"), results)
    plot_grid(results, os.path.join(out, f"eval_{name}.png"))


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


def make_policy(env, config):
    """policy((actor, obs_stats), obs, key) -> the deterministic action of a trained run."""
    from arjax.networks import networks_of
    from arjax.train import deterministic_policy
    nets = networks_of(config, env.obs_size, env.action_size)
    return deterministic_policy(nets.policy_apply, config)


def make_adversarial_policy(env, config):
    """policy((actor, adversary, obs_stats, alpha), obs, key): the run's joint policy under its own
    criterion (PR: the adversary acts w.p. alpha; NR: the mixed action), both un-noised."""
    import jax.numpy as jnp

    from arjax import normalizer, robust
    from arjax.networks import networks_of
    nets = networks_of(config, env.obs_size, env.action_size)
    kind = config.method

    def policy(params, obs, key):
        actor, adversary, stats, alpha = params
        x = normalizer.normalize(stats, obs, config.obs_clip, config.obs_norm)
        a = jnp.clip(nets.policy_apply(actor, x), -1.0, 1.0)
        abar = jnp.clip(nets.policy_apply(adversary, x), -1.0, 1.0)
        return robust.joint_action(kind, alpha, a, abar, robust.pr_coin(key, alpha, ()))

    return policy


def best_response(folder, steps, seed=0, progress=print):
    """Freeze a run's actor, give it a fresh adversary, and train adversary and critic for ``steps`` env
    steps under the run's criterion and alpha. Returns the resulting train state (its adversary is the
    best response found)."""
    import jax

    from arjax import checkpoint
    from arjax.config import Config
    from arjax.train import make_trainer
    with open(os.path.join(folder, "config.json")) as f:
        config = Config.from_dict(json.load(f)["config"])
    if config.method == "baseline":
        raise EvaluationError(f"{folder}: a best response needs a criterion (pr or nr), not the DDPG baseline")
    trainer = make_trainer(config)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(config.seed))
    ts, _, _ = checkpoint.restore(os.path.join(folder, "checkpoints"), abstract, config.digest())
    br_config = config.replace(freeze_actor=True, exploration="none", off_policy=False,
                               total_steps=int(steps) + config.prefill_steps * config.num_envs)
    br = make_trainer(br_config, trainer.env)
    fresh = jax.jit(br.init)(jax.random.PRNGKey(10_000 + seed), config.alpha)
    ts = jax.device_put(ts)._replace(adversary=fresh.adversary, adversary_target=fresh.adversary,
                                     adversary_opt=fresh.adversary_opt, key=fresh.key,
                                     adversary_noise=fresh.adversary_noise)
    epoch = jax.jit(br.epoch)  # no donation: adversary and its target start as the same arrays
    for e in range(br_config.epochs):
        ts, m = epoch(ts)
    progress(f"{folder}: best-response adversary trained for {br_config.epochs * br_config.steps_per_epoch * br_config.num_envs} "
             f"env steps (adversary loss {float(m['training/adversary_loss']):.3g})")
    return ts, config


def evaluate_against_adversary(folders, out, episodes=100, seed=0, progress=print, best_response_steps=0) -> dict:
    """Nominal return vs the return against each run's own learned adversary (nominal mass, no noise).
    Writes eval_adversary.json: per method, per-seed means and the across-seed mean with a 95% CI."""
    import jax
    import jax.numpy as jnp

    from arjax import checkpoint
    from arjax.envs import make_batch_return
    from arjax.runner import write_json_atomic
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
            abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(cfg.seed))
            ts, _, _ = checkpoint.restore(os.path.join(folder, "checkpoints"), abstract, cfg.digest())
            nominal.append(float(np.mean(run_clean((ts.actor, ts.obs_stats), keys))))
            attacked.append(float(np.mean(run_joint((ts.actor, ts.adversary, ts.obs_stats, alpha), keys))))
            if best_response_steps:
                br, _ = best_response(folder, best_response_steps, seed, progress)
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
    from arjax.checkpoint import CheckpointError
    try:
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
    except EvaluationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except CheckpointError as exc:  # a truncated or altered checkpoint: one line, as train's resume says it
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


# ``arjax.evaluate(...)`` is the Python API's evaluate (arjax/api.py); the module stays a module.
from arjax.api import make_module_callable  # noqa: E402

make_module_callable(__name__, "evaluate")


if __name__ == "__main__":
    sys.exit(main())
