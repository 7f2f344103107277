"""Learning per second: how fast a config's deterministic return rises against wall time, compile included.

    python -m arjax.bench --learning hopper --lever fast --lever "fast tau=0.02" --lever "fast backbone=td3" \
        --seeds 3 --seconds 130 [--alphas 0,0.1] [--peer sac] [--json out.json --csv out.csv --figure out.png]

Each ``--lever`` is a preset name followed by ``field=value`` overrides of its Config (the flags of
``python -m arjax.train`` without dashes). A lever's seeds (and alphas) train as one vmapped program
for ``--seconds`` of wall time (one epoch at least) counted from before its env is built: env build, init, prefill and
compile are inside the budget, the process start and JAX's own start-up are not (printed apart).

Why snapshots rather than evaluations during training: a deterministic 1000-step evaluation is a
sequential scan of ~10 s on a GPU, which would eat the budget it measures. Instead the actor and its
normaliser (a few hundred KiB) are copied on the device every ``--snapshot-every`` seconds, at no cost
worth counting, and once the clock has stopped every snapshot of every member is evaluated in one
batched call: the return at time t is exactly that of the policy that existed at time t. Evaluation
runs the default physics at nominal mass, whatever the lever trains with (``ls_iterations`` say).
Every snapshot meets the same episode starts (common random numbers), so curves differ by the policy.

``--peer sac`` adds brax's own SAC with its published settings as a reference row, timed by the same
clock after the levers (arjax/brax_peer.py).

``--target-actor`` and ``--averaged-actor SECONDS`` also evaluate, at the same snapshots and in the same
call, the actor's Polyak target and the mean of its recent snapshots: policies that make the learner no
slower, read off the same training, each as a row of its own.

``--learning-from a.json,b.json`` prints the table of earlier runs together (and ``--figure``, ``--csv``),
so levers timed in separate jobs on the same card can be shown side by side; records of several domains
get one panel each.

Reported per lever and alpha: the time to a mean (over seeds) return of each threshold (``--thresholds``,
by default the domain's: ``THRESHOLDS``), the final and best mean return, the worst fall of any seed below
its best after it first passed ``--stable-from`` (as a fraction of that best; by default 5/6 of the
domain's target), critic updates/s per member, env steps/s in all, and the env-only floor
at the same batch (every member's envs) measured in the same process after the clock stopped.
"""

from __future__ import annotations

import csv
import json
import os
import textwrap
import time
from typing import Any, List, NamedTuple, Optional, Sequence

import numpy as np

DEFAULT_THRESHOLDS = (1000.0, 2000.0, 3000.0)
# The learning targets of BENCHMARKS.md, per domain: each row's times are to a return on the way there
# and to the target itself, so a HalfCheetah row is not read against Hopper's 3000.
THRESHOLDS = {"hopper": DEFAULT_THRESHOLDS, "walker2d": DEFAULT_THRESHOLDS, "ant": DEFAULT_THRESHOLDS,
              "halfcheetah": (2000.0, 4000.0, 8000.0), "humanoid": (1000.0, 3000.0, 5000.0)}


def thresholds_of(env_name: str) -> tuple:
    return THRESHOLDS.get(env_name, DEFAULT_THRESHOLDS)


def stable_from_of(env_name: str) -> float:
    """Where a seed's fall below its best starts to count: 5/6 of the domain's target, as Hopper's 2500 of 3000."""
    return 5.0 / 6.0 * thresholds_of(env_name)[-1]


def thresholds_in(record: dict) -> tuple:
    """The thresholds a record was timed to, read from its own keys (older records included)."""
    entry = next(iter(record["by_alpha"].values()))
    return tuple(sorted(float(k) for k in entry["time_to"]))


class Snapshot(NamedTuple):
    wall: float  # seconds since the lever's start
    env_steps: int  # per member
    grad_steps: int  # critic updates per member
    epochs: int
    actor: Any  # stacked over members
    obs_stats: Any
    adversary: Any
    actor_target: Any  # the Polyak average the critic's target reads (tau per update)


def parse_lever(spec: str):
    """'fast backbone=td3 hidden=256,256' -> a validated Config (ConfigError on a bad name or value)."""
    import argparse
    import dataclasses

    from arjax.config import PRESETS, Config, ConfigError, validate
    from arjax.cli import field_parser
    words = spec.split()
    if not words or words[0] not in PRESETS:
        raise ConfigError(f"lever={spec!r} must start with a preset, one of {', '.join(sorted(PRESETS))}")
    fields = {f.name: f for f in dataclasses.fields(Config)}
    changes = {}
    for word in words[1:]:
        name, _, text = word.partition("=")
        name = name.replace("-", "_")
        name = "total_steps" if name == "steps" else name
        if name not in fields or not text:
            raise ConfigError(f"lever={spec!r}: {word!r} must be field=value with a Config field")
        if fields[name].type in ("bool", bool):
            if text not in ("true", "false"):
                raise ConfigError(f"lever={spec!r}: {name} must be true or false")
            changes[name] = text == "true"
        else:
            try:
                changes[name] = field_parser(fields[name])(text)
            except (ValueError, TypeError, argparse.ArgumentTypeError) as exc:
                raise ConfigError(f"lever={spec!r}: {name}={text!r} is malformed ({exc})")
    return validate(PRESETS[words[0]].replace(**changes))


def time_to(walls: Sequence[float], values: Sequence[float], threshold: float) -> Optional[float]:
    """The first wall time at which ``values`` reaches ``threshold``, or None."""
    for w, v in zip(walls, values):
        if v >= threshold:
            return float(w)
    return None


def worst_fall(curve: Sequence[float], start: float) -> Optional[float]:
    """The largest drop below the running best, as a fraction of that best, after the curve first reaches
    ``start``; None if it never does."""
    best, worst, armed = -np.inf, 0.0, False
    for v in curve:
        armed = armed or v >= start
        best = max(best, v)
        if armed and best > 0:
            worst = max(worst, (best - v) / best)
    return float(worst) if armed else None


def averaged_actors(walls: Sequence[float], actors: Sequence[Any], window: float) -> List[Any]:
    """For each snapshot i, the mean of the actor parameters of the snapshots taken in (walls[i] - window,
    walls[i]]: policies read off the snapshots, with training unchanged."""
    import jax
    out = []
    for i, w in enumerate(walls):
        mine = [a for v, a in zip(walls[:i + 1], actors[:i + 1]) if v > w - window] or [actors[i]]
        out.append(jax.tree.map(lambda *xs: sum(xs) / len(xs), *mine))
    return out


def learning_run(config, env_name: str, alphas: Sequence[float], seeds: Sequence[int], seconds: float,
                 snapshot_every: float, eval_episodes: int, progress=print, export_dir: Optional[str] = None,
                 target_actor: bool = False, averaged_over: Optional[float] = None) -> List[dict]:
    """Train every (alpha, seed) member of ``config`` on ``env_name`` as one vmapped program for ``seconds``,
    then evaluate its snapshots. Returns the lever's record (curves, phases, throughput), then one record per
    other policy evaluated at the same snapshots: ``target_actor`` (the actor's Polyak target) and
    ``averaged_over`` (the mean of the actor's snapshots over that many seconds, ``averaged_actors``); each
    record's ``view`` names its policy. Every view runs on each snapshot's own normaliser, in the same
    batched evaluation. ``export_dir`` receives each member's last snapshot as ``a<alpha>-s<seed>/policy.npz``
    and its best-evaluated one as ``policy_best.npz`` (arjax.export), folders that ``arjax.load_policy`` and
    ``arjax.evaluate`` read; another view's go to ``export_dir-<view>``. ``summarise`` adds the times to
    thresholds and the falls."""
    import jax
    import jax.numpy as jnp

    from arjax.envs import make_vec_env
    from arjax.grid import make_batch_return
    from arjax.loop import compile_beside
    from arjax.sweep import population_trainer
    from arjax.train import deterministic_policy
    from arjax.networks import networks_of

    c = config.replace(env=env_name)  # the lever's backend, if it names one, else the env's default
    members = [(float(a), int(s)) for a in alphas for s in seeds]
    n = len(members)
    phases = {}
    t0 = time.time()
    trainer = population_trainer(c, n)
    phases["env_build_s"] = time.time() - t0

    keys = jnp.stack([jax.random.split(jax.random.PRNGKey(s))[0] for _, s in members])
    alpha_arr = jnp.asarray([a for a, _ in members], jnp.float32)
    start = jax.jit(jax.vmap(lambda k, a: trainer.prefill(trainer.init(k, a))))
    epoch = jax.jit(jax.vmap(trainer.epoch), donate_argnums=0)
    abstract = jax.eval_shape(start, keys, alpha_arr)

    ts, epoch_compiled, phases["init_prefill_s"], phases["epoch_compile_s"] = compile_beside(
        epoch, abstract, None, lambda: jax.block_until_ready(start(keys, alpha_arr)))
    phases["ready_s"] = time.time() - t0
    progress(f"  ready after {phases['ready_s']:.1f} s (env {phases['env_build_s']:.1f} s, init+prefill "
             f"{phases['init_prefill_s']:.1f} s, epoch compile {phases['epoch_compile_s']:.1f} s beside it)")

    epochs = 0

    def snapshot(ts, wall):
        copy = lambda tree: jax.tree.map(jnp.copy, tree)
        return Snapshot(wall=wall, env_steps=int(ts.env_steps[0]), grad_steps=int(ts.grad_steps[0]), epochs=epochs,
                        actor=copy(ts.actor), obs_stats=copy(ts.obs_stats), adversary=copy(ts.adversary),
                        actor_target=copy(ts.actor_target) if target_actor else None)

    snaps = [snapshot(ts, time.time() - t0)]
    env_steps0, grad_steps0, t_train0 = int(ts.env_steps[0]), int(ts.grad_steps[0]), time.time()
    while epochs == 0 or time.time() - t0 < seconds:  # one epoch at least, so throughput is measured
        ts, metrics = epoch_compiled(ts)
        jax.device_get(metrics["training/episodes"])  # the host sync that ends the epoch
        epochs += 1
        wall = time.time() - t0
        if wall - snaps[-1].wall >= snapshot_every or wall >= seconds:
            snaps.append(snapshot(ts, wall))
            progress(f"  t {wall:6.1f} s | {snaps[-1].env_steps:>11,d} env steps | "
                     f"{snaps[-1].grad_steps:>9,d} critic updates per member")
    train_s = time.time() - t_train0
    env_steps1, grad_steps1 = int(ts.env_steps[0]), int(ts.grad_steps[0])
    del ts

    # Evaluation, after the clock: every snapshot of every member and view in one flat batch, default physics.
    t = time.time()
    walls = [s.wall for s in snaps]
    views = {"actor": [s.actor for s in snaps]}
    if target_actor:
        views["target actor"] = [s.actor_target for s in snaps]
    if averaged_over:
        views[f"actor averaged over {averaged_over:g} s"] = averaged_actors(walls, views["actor"], averaged_over)
    eval_env = make_vec_env(env_name, c.resolved_backend, c.episode_length)
    policy = deterministic_policy(networks_of(c, eval_env.obs_size, eval_env.action_size).policy_apply, c)
    batch_return = jax.jit(make_batch_return(eval_env, policy))
    stack = lambda *xs: jnp.concatenate(xs)
    params = (jax.tree.map(stack, *[a for actors in views.values() for a in actors]),
              jax.tree.map(stack, *[s.obs_stats for s in snaps] * len(views)))
    n_pol = len(views) * len(snaps) * n
    episode_keys = jax.random.split(jax.random.PRNGKey(12345), eval_episodes)
    keys_all = jnp.broadcast_to(episode_keys, (n_pol,) + episode_keys.shape)
    ones = jnp.ones((n_pol, eval_episodes))
    returns = np.asarray(batch_return(params, keys_all, ones, 0.0 * ones))  # (views * snapshots * members, episodes)
    per_view = returns.mean(axis=1).reshape(len(views), len(snaps), n)  # (views, snapshots, members)
    eval_s = time.time() - t

    # What every view's record shares: the one training's curves' axes, phases and throughput.
    shared = {"config": c.to_dict(), "members": members, "seconds": seconds, "walls": walls,
              "env_steps": [s.env_steps for s in snaps], "grad_steps": [s.grad_steps for s in snaps],
              "phases": phases, "epochs": epochs, "train_s": train_s, "eval_s": eval_s,
              "env_steps_per_s": n * (env_steps1 - env_steps0) / max(train_s, 1e-9),
              "updates_per_s": (grad_steps1 - grad_steps0) / max(train_s, 1e-9),
              "device": jax.devices()[0].device_kind}
    records = []
    for (view, actors), per_member in zip(views.items(), per_view):
        if export_dir:
            export_snapshots(export_dir if view == "actor" else f"{export_dir}-{lever_slug(view)}", c, members,
                             snaps, actors, per_member)
        by_alpha = {}
        for a in sorted(set(alphas)):
            cols = [i for i, (ma, _) in enumerate(members) if ma == float(a)]
            mean = per_member[:, cols].mean(axis=1)
            by_alpha[f"{a:g}"] = {
                "mean_curve": mean.tolist(),
                "seed_curves": per_member[:, cols].T.tolist(),
                "final_mean": float(mean[-1]), "best_mean": float(mean.max()),
                "best_mean_at_s": float(walls[int(mean.argmax())]),
            }
        records.append({"view": view, **shared, "by_alpha": by_alpha})
    return records


def export_snapshots(folder: str, config, members, snaps: Sequence[Snapshot], actors: Sequence[Any],
                     per_member: np.ndarray) -> None:
    """Each member's last snapshot as policy.npz and its best-evaluated one as policy_best.npz, with the
    snapshots' ``actors`` (one view's)."""
    import jax

    from arjax import export
    for i, (a, s) in enumerate(members):
        out = os.path.join(folder, f"a{a:g}-s{s}")
        os.makedirs(out, exist_ok=True)
        member_cfg = config.replace(alpha=a, seed=s)
        best = int(per_member[:, i].argmax())
        for name, j, value in ((export.LATEST, len(snaps) - 1, None), (export.BEST, best, per_member[best, i])):
            snap = jax.device_get(jax.tree.map(lambda x: x[i], (actors[j], snaps[j].obs_stats,
                                                                    snaps[j].adversary)))
            export.export_policy(os.path.join(out, name), *snap[:2], member_cfg, snaps[j].epochs,
                                 per_member[j, i] if value is None else value,
                                 snap[2] if config.uses_adversary else None)


def summarise(record: dict, thresholds: Sequence[float], stable_from: float) -> dict:
    """Time the mean curve of each alpha to ``thresholds`` and find each seed's worst fall after ``stable_from``.
    Both read only the stored curves, so earlier records can be summarised again (--learning-from)."""
    for entry in record["by_alpha"].values():
        entry["time_to"] = {f"{th:g}": time_to(record["walls"], entry["mean_curve"], th) for th in thresholds}
        falls = [worst_fall(curve, stable_from) for curve in entry["seed_curves"]]
        entry["worst_fall_after"] = {"from": stable_from, "per_seed": falls}
    return record


def table(records: List[dict]) -> str:
    """One row per lever and alpha; records of several domains get a block each, headed by the domain."""
    # As wide as the longest lever: levers often differ only in their last override.
    width = max([len("lever")] + [len(r["lever"]) for r in records])
    several = len({r["config"]["env"] for r in records}) > 1
    lines, shown = [], None
    for r in records:
        ths = thresholds_in(r)
        if (r["config"]["env"], ths) != shown:
            if several:
                lines.append(f"{r['config']['env']}:")
            lines.append(f"{'lever':{width}s} {'alpha':>5s} "
                         + " ".join(f"{'t>=' + format(th, 'g'):>8s}" for th in ths)
                         + f" {'final':>7s} {'best':>7s} {'fall':>5s} {'upd/s':>7s} {'env/s':>10s} {'floor/s':>10s}"
                           f" {'ratio':>5s} {'ready s':>7s}")
            shown = (r["config"]["env"], ths)
        for a, e in r["by_alpha"].items():
            reached = [e["time_to"][format(th, "g")] for th in ths]
            tt = " ".join(f"{t:8.0f}" if t is not None else f"{'-':>8s}" for t in reached)
            falls = [f for f in e.get("worst_fall_after", {}).get("per_seed", []) if f is not None]
            fall = f"{max(falls):5.2f}" if falls else f"{'-':>5s}"
            floor = r.get("floor_steps_per_s")
            lines.append(f"{r['lever']:{width}s} {a:>5s} {tt} {e['final_mean']:7.0f} {e['best_mean']:7.0f} {fall} "
                         f"{r['updates_per_s']:7,.0f} {r['env_steps_per_s']:10,.0f} "
                         + (f"{floor:10,.0f} {r['env_steps_per_s'] / floor:5.2f}" if floor else f"{'-':>10s} {'-':>5s}")
                         + (f" {r['phases']['ready_s']:7.1f}" if r["phases"].get("ready_s") is not None
                            else f" {'-':>7s}"))
    return "\n".join(lines)


def write_csv(path: str, records: List[dict]) -> None:
    """One row per (lever, alpha, snapshot): the long format plotting tools read."""
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["lever", "alpha", "wall_s", "env_steps", "critic_updates", "mean_return"]
                   + [f"seed{i}" for i in range(max(len(e["seed_curves"]) for r in records
                                                  for e in r["by_alpha"].values()))])
        for r in records:
            for a, e in r["by_alpha"].items():
                for i, wall in enumerate(r["walls"]):
                    w.writerow([r["lever"], a, f"{wall:.2f}", r["env_steps"][i], r["grad_steps"][i],
                                f"{e['mean_curve'][i]:.1f}"] + [f"{s[i]:.1f}" for s in e["seed_curves"]])
    os.replace(tmp, path)


def plot(path: str, records: List[dict], title: str) -> None:
    """Return against wall time, one line per lever and alpha; one panel per domain where records span several."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    envs = list(dict.fromkeys(r["config"]["env"] for r in records))
    cols = min(len(envs), 3)
    rows = -(-len(envs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(7 if cols == 1 else 4.2 * cols, 4.2 if rows == 1 else 3.4 * rows),
                             squeeze=False)
    for i, (ax, env) in enumerate(zip(axes.flat, envs)):
        mine = [r for r in records if r["config"]["env"] == env]
        for r in mine:
            for a, e in r["by_alpha"].items():
                label = textwrap.shorten(r["lever"], 60) + (f" (alpha {a})" if len(r["by_alpha"]) > 1 else "")
                line, = ax.plot(r["walls"], e["mean_curve"], label=label, lw=2)
                for s in e["seed_curves"]:
                    ax.plot(r["walls"], s, color=line.get_color(), lw=0.6, alpha=0.35)
        top = max(max(e["mean_curve"]) for r in mine for e in r["by_alpha"].values())
        for th in sorted({th for r in mine for th in thresholds_in(r)}):
            if th <= 1.2 * top:
                ax.axhline(th, color="grey", lw=0.5, ls=":")
        ax.set_xlim(0, max(r["walls"][-1] for r in mine))
        if len(envs) == 1:
            ax.set_xlabel("wall time since the lever's start, compile included (s)")
            ax.set_ylabel("deterministic return at nominal mass")
        else:
            ax.set_title(env, fontsize=9)
            ax.set_xlabel("wall time, compile included (s)", fontsize=8)
            if i % cols == 0:
                ax.set_ylabel("deterministic return, nominal mass", fontsize=8)
        ax.legend(fontsize=6, loc="upper left")
    for ax in list(axes.flat)[len(envs):]:
        ax.set_visible(False)
    (axes[0, 0].set_title if len(envs) == 1 else fig.suptitle)(title, fontsize=9)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def floor_at(env_name: str, config, total_envs: int) -> float:
    """Env-only steps/s at the lever's whole batch, with the lever's physics."""
    import jax

    from arjax.bench import env_floor
    from arjax.envs import make_vec_env
    env = make_vec_env(env_name, config.replace(env=env_name).resolved_backend, config.episode_length,
                       config.ls_iterations)
    return env_floor(env, total_envs, 50, 2, jax.random.PRNGKey(0))[0]


def merge(paths: Sequence[str], figure: Optional[str], csv_path: Optional[str],
          thresholds: Optional[Sequence[float]] = None, stable_from: Optional[float] = None) -> int:
    """The table (and figure, CSV) of records that separate runs wrote with --json, side by side, each timed
    to ``thresholds`` and ``stable_from`` (default: its own domain's)."""
    records = []
    for path in paths:
        with open(path) as f:
            records += json.load(f)
    for r in records:
        env = r["config"]["env"]
        summarise(r, thresholds or thresholds_of(env), stable_from_of(env) if stable_from is None else stable_from)
    print(table(records))
    if csv_path:
        write_csv(csv_path, records)
    if figure:
        devices = sorted({r["device"] for r in records})
        envs = ", ".join(dict.fromkeys(r["config"]["env"] for r in records))
        seeds = sorted({len(r["members"]) for r in records})
        plot(figure, records, f"{envs}, {'/'.join(map(str, seeds))} members per lever, {', '.join(devices)}")
    return 0


def lever_slug(spec: str) -> str:
    """'fast tau=0.05' -> 'fast-tau-0.05': a lever as a folder name."""
    import re
    return re.sub(r"[^A-Za-z0-9.]+", "-", spec).strip("-")


def main(args) -> int:
    """``python -m arjax.bench --learning ENV ...`` (arjax.bench parses the flags)."""
    from arjax.config import BRAX_ENVS, ConfigError, validate
    from arjax.sweep import parse_floats
    given = tuple(sorted(parse_floats(args.thresholds, "thresholds"))) if args.thresholds else None
    if args.learning_from:
        return merge(args.learning_from.split(","), args.figure, args.csv, given, args.stable_from)
    if args.learning not in BRAX_ENVS:
        raise ConfigError(f"learning={args.learning!r} must be one of {', '.join(BRAX_ENVS)}")
    thresholds = given or thresholds_of(args.learning)
    stable_from = stable_from_of(args.learning) if args.stable_from is None else args.stable_from
    # --peer without --lever times the peer alone (to be merged with --learning-from).
    levers = [(spec, validate(parse_lever(spec).replace(env=args.learning)))  # every lever checked up front
              for spec in (args.lever or ([] if args.peer else ["fast"]))]
    alphas = parse_floats(args.alphas, "alphas") if args.alphas else None
    if args.seeds < 1 or args.seconds <= 0 or args.snapshot_every <= 0 or args.learning_episodes < 1:
        raise ConfigError("seeds, seconds, snapshot-every and learning-episodes must be positive")
    if args.averaged_actor is not None and args.averaged_actor <= 0:
        raise ConfigError(f"averaged-actor={args.averaged_actor:g} must be a positive number of seconds")
    peer_seeds = args.seeds if args.peer_seeds is None else args.peer_seeds
    if args.peer:
        from arjax.brax_peer import PUBLISHED_SAC
        if args.learning not in PUBLISHED_SAC:
            raise ConfigError(f"--peer {args.peer}: brax publishes SAC settings only for "
                              f"{', '.join(sorted(PUBLISHED_SAC))}, not {args.learning}")
        if peer_seeds < 1 or args.peer_eval_every < 1:
            raise ConfigError("peer-seeds and peer-eval-every must be positive")
    t = time.time()
    import jax
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}; "
          f"backend start {time.time() - t:.1f} s", flush=True)
    records = []

    def write(records, figure=True):
        if args.json:
            tmp = args.json + ".tmp"
            with open(tmp, "w") as f:
                json.dump(records, f, indent=1)
            os.replace(tmp, args.json)
        if args.csv:
            write_csv(args.csv, records)
        if args.figure and figure:
            plot(args.figure, records, f"{args.learning}, {args.seeds} seeds, {records[0]['device']}")

    for spec, config in levers:
        lever_alphas = alphas or [config.alpha]
        print(f"[{spec}] {args.learning} {config.method} alphas {lever_alphas} x {args.seeds} seeds, "
              f"{args.seconds:g} s", flush=True)
        export_dir = os.path.join(args.export, lever_slug(spec)) if args.export else None
        mine = learning_run(config, args.learning, lever_alphas, list(range(args.seeds)), args.seconds,
                            args.snapshot_every, args.learning_episodes, export_dir=export_dir,
                            target_actor=args.target_actor, averaged_over=args.averaged_actor)
        floor = None if args.no_floor else floor_at(args.learning, config, len(mine[0]["members"]) * config.num_envs)
        for r in mine:
            r["lever"] = spec if r["view"] == "actor" else f"{spec} [{r['view']}]"
            summarise(r, thresholds, stable_from)
            if floor is not None:
                r["floor_steps_per_s"] = floor
        records += mine
        print(f"  evaluated {len(mine[0]['walls'])} snapshots of {len(mine)} "
              f"{'policies' if len(mine) > 1 else 'policy'} in {mine[0]['eval_s']:.1f} s", flush=True)
        print(table(mine), flush=True)
        write(records)
    if args.peer:  # after the levers, so it is not the one that pays the process's CUDA start-up
        from arjax.brax_peer import sac_record
        # The JSON and CSV after every evaluation (no figure: its drawing would count on the peer's clock).
        r = sac_record(args.learning, list(range(peer_seeds)), args.seconds, args.snapshot_every,
                       args.peer_eval_every,
                       on_partial=lambda p: write(records + [summarise(p, thresholds, stable_from)], figure=False))
        summarise(r, thresholds, stable_from)
        records.append(r)
        print(table([r]), flush=True)
        write(records)
    print(table(records))
    return 0
