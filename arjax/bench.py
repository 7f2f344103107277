"""Throughput table: the env-only MJX floor vs AR-DDPG training at the same num_envs, in one process.

    python -m arjax.bench --env hopper --num-envs 1024,4096 --methods pr,nr [--population 25]
        [--eval-seeds 5 [--eval-progress]] [--matmul-precision bfloat16]
    python -m arjax.bench --learning hopper --lever fast --lever "fast tau=0.02" --seeds 3 --seconds 130 --peer sac

Columns: env-only steps/s (random actions, a 100-step scan: the floor), training env-steps/s, their
ratio, gradient (critic) updates/s, compile time of the first epoch, and peak device memory so far.
Every number is the median of ``--repeats`` timed calls after one warm-up/compile call.
``--learning ENV`` instead times learning against wall time (``arjax.learning_bench``).

``--population K`` adds a row for K members (alpha in {0.01, 0.05, 0.1, 0.15, 0.2}, cycled, one seed
each) trained as one vmapped epoch, as the sweep does: aggregate env-steps/s against the floor at
K x num_envs. ``--eval-seeds K`` times the paper's full evaluation (the mass and mass_noise grids,
one compiled call) of K stacked policies, compile included, next to the floor at the same number of
parallel episodes; ``--eval-progress`` times it once more with the progress callback that
``python -m arjax.evaluate`` reports through.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time

from arjax.cli import OneLineErrors, add_config_flags, config_overrides, run_command
from arjax.config import PRESETS, validate


def _peak_bytes():
    import jax
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def _timed(fn, arg, repeats, carry=lambda out: out):
    """Compile time of the first call, then the median of ``repeats`` calls, each fed carry(previous output)."""
    import jax
    t0 = time.time()
    out = jax.block_until_ready(fn(arg))
    compile_s = time.time() - t0
    times = []
    for _ in range(repeats):
        t0 = time.time()
        out = jax.block_until_ready(fn(carry(out)))
        times.append(time.time() - t0)
    return compile_s, statistics.median(times), out


def env_floor(env, num_envs, steps, repeats, key):
    """Random actions through the same batched step the trainer uses."""
    import jax
    import jax.numpy as jnp

    def rollout(carry):
        state, k = carry

        def body(c, _):
            s, kk = c
            kk, ka, ke = jax.random.split(kk, 3)
            a = jax.random.uniform(ka, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s, _ = env.step(s, a, ke)
            return (s, kk), None

        return jax.lax.scan(body, (state, k), None, steps)[0]

    state = jax.jit(env.reset)(key, jnp.ones(num_envs))
    compile_s, dt, _ = _timed(jax.jit(rollout), (state, key), repeats)
    return num_envs * steps / dt, compile_s


def training(config, env, repeats, donate=True):
    import jax

    from arjax.train import make_trainer
    trainer = make_trainer(config, env)
    ts = jax.jit(trainer.prefill)(jax.jit(trainer.init)(jax.random.PRNGKey(config.seed)))
    g0 = int(ts.grad_steps)
    # Donation lets XLA update the train state (replay buffer included) in place instead of copying it.
    epoch = jax.jit(trainer.epoch, donate_argnums=0 if donate else ())
    compile_s, dt, (ts, _) = _timed(epoch, ts, repeats, carry=lambda out: out[0])
    grads_per_epoch = (int(ts.grad_steps) - g0) / (repeats + 1)
    return config.num_envs * config.steps_per_epoch / dt, grads_per_epoch / dt, compile_s


def population_training(config, members, repeats):
    """Aggregate env-steps/s of ``members`` vmapped members, the sweep's program (its trainer too)."""
    import jax
    import jax.numpy as jnp

    from arjax.sweep import population_trainer
    trainer = population_trainer(config, members)
    alphas = jnp.asarray([POPULATION_ALPHAS[i % len(POPULATION_ALPHAS)] for i in range(members)], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(config.seed), members)
    ts = jax.jit(jax.vmap(lambda k, a: trainer.prefill(trainer.init(k, a))))(keys, alphas)
    epoch = jax.jit(jax.vmap(trainer.epoch), donate_argnums=0)
    compile_s, dt, _ = _timed(epoch, ts, repeats, carry=lambda out: out[0])
    return members * config.num_envs * config.steps_per_epoch / dt, compile_s


def evaluation_timing(config, env, seeds, episodes=None, grids=("mass", "mass_noise"), with_progress=False):
    """Wall time of the paper's full evaluation (the ``mass`` and ``mass_noise`` grids in one compiled
    call, as ``python -m arjax.evaluate --grid mass,mass_noise`` runs it) for ``seeds`` stacked policies,
    compile included. ``with_progress`` adds the progress callback ``evaluate_runs`` uses (its lines are
    collected, not printed), to time what reporting from inside the call costs.

    The policies are freshly initialised: the episode scan always runs to the time limit (rewards
    after a done are masked, not skipped), so the cost does not depend on how good the policies are."""
    import jax
    import jax.numpy as jnp

    from arjax.evaluate import progress_reporter
    from arjax.grid import GRIDS, MAX_PARALLEL_EPISODES, call_size, make_grid_evaluator, make_policy
    from arjax.train import make_trainer
    trainer = make_trainer(config, env)
    inits = [jax.jit(trainer.init)(jax.random.PRNGKey(s)) for s in range(seeds)]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[(ts.actor, ts.obs_stats) for ts in inits])
    axes = tuple((GRIDS[g][0], GRIDS[g][1]) for g in grids)
    counts = tuple(episodes or GRIDS[g][2] for g in grids)
    lines, reporter = [], None
    if with_progress:
        _, n_chunks, _ = call_size(seeds, [(m, q, e) for (m, q), e in zip(axes, counts)], MAX_PARALLEL_EPISODES)
        reporter = progress_reporter(lines.append, n_chunks, config.episode_length)
    evaluate = jax.jit(make_grid_evaluator(env, make_policy(env, config), reporter), static_argnums=(3, 4))
    args = (stacked, jax.random.PRNGKey(0), axes, counts, MAX_PARALLEL_EPISODES)
    t0 = time.time()
    compiled = evaluate.lower(*args).compile()
    compile_s = time.time() - t0
    print(f"  compiled the evaluation of {'+'.join(grids)} in {compile_s:.1f} s", flush=True)
    out = jax.block_until_ready(compiled(*args[:3]))
    jax.effects_barrier()
    dt = time.time() - t0
    n = sum(r.size for r in out)
    return {"grid": "+".join(grids), "progress": with_progress, "progress_lines": len(lines), "seeds": seeds,
            "episodes": n, "seconds": dt, "compile_s": compile_s,
            "env_steps_per_s": n * config.episode_length / (dt - compile_s),
            "parallel_episodes": min(n, MAX_PARALLEL_EPISODES)}


def tabular_timing(states=1000, actions=20, repeats=3):
    """PR-PI on a random MDP of S states and A actions: seconds per solve after compile."""
    import jax

    from arjax import tabular
    P, r = tabular.random_mdp(jax.random.PRNGKey(0), states, actions)
    solve = lambda _: tabular.pr_policy_iteration(P, r, 0.95, 0.1, iters=20).value
    compile_s, dt, _ = _timed(solve, None, repeats)
    return dt, compile_s


def normalizer_timing(rows=4096, dims=(11, 244), repeats=5, calls=200):
    """Seconds per update and normalisation of ``rows`` observations, arjax.normalizer against brax's
    running_statistics (the observation sizes of Hopper and Humanoid): {dim: {name: seconds}}."""
    import jax
    import jax.numpy as jnp
    from brax.training.acme import running_statistics as rs

    from arjax import normalizer
    out = {}
    for dim in dims:
        batch = jax.random.normal(jax.random.PRNGKey(0), (rows, dim))
        ours = jax.jit(lambda s, x: normalizer.normalize(normalizer.update(s, x), x, 10.0))
        brax = jax.jit(lambda s, x: rs.normalize(x, rs.update(s, x), 10.0))
        for name, fn, state in (("arjax", ours, normalizer.init(dim)),
                                ("brax", brax, rs.init_state(jax.ShapeDtypeStruct((dim,), jnp.float32)))):
            # many calls per timing: one call is microseconds, below the clock's resolution
            _, dt, _ = _timed(lambda _: [fn(state, batch) for _ in range(calls)][-1], None, repeats)
            out.setdefault(dim, {})[name] = dt / calls
    return out


COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute", "reduce-scatter")


def checkpoint_timing(config, repeats=3) -> dict:
    """Seconds to save and to restore the whole train state of ``config`` (replay buffer included) as a
    one-process run does (fetched to the host, then arjax.checkpoint), the median of ``repeats``, into a
    temporary folder beside the current one; the state is freshly initialised, since only its size counts."""
    import shutil
    import tempfile

    import jax

    from arjax import checkpoint
    from arjax.train import make_trainer
    trainer = make_trainer(config)
    key = jax.random.PRNGKey(config.seed)
    ts = jax.block_until_ready(jax.jit(trainer.init)(key))
    abstract = jax.eval_shape(trainer.init, key)
    folder = tempfile.mkdtemp(prefix="arjax-bench-checkpoint-", dir=".")
    saves, restores = [], []
    try:
        for r in range(repeats + 1):  # the first save and restore warm orbax up
            t0 = time.time()
            checkpoint.save(folder, r + 1, jax.device_get(ts), config.digest())
            saves.append(time.time() - t0)
            t0 = time.time()
            checkpoint.restore(folder, abstract, config.digest())
            restores.append(time.time() - t0)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    size = sum(x.nbytes for x in jax.tree.leaves(ts))
    return {"state_mib": size / 2**20, "replay_mib": sum(x.nbytes for x in jax.tree.leaves(ts.buffer)) / 2**20,
            "save_s": statistics.median(saves[1:]), "restore_s": statistics.median(restores[1:]),
            "first_save_s": saves[0]}


def collective_counts(compiled_text: str) -> dict:
    """How many collectives of each kind a compiled program's HLO holds (async ones as their start)."""
    return {c: compiled_text.count(f" {c}(") + compiled_text.count(f" {c}-start(") for c in COLLECTIVES}


def replay_layout_timing(num_envs=1024, capacity=1 << 20, row_floats=27, batch=1024, repeats=5, calls=100):
    """The replay buffer split over every visible device, two layouts: arjax.replay's ring of ``capacity``
    rows split along its rows (today's layout under arjax.sharding), and slots x envs, each env's rows
    on the device that steps it. Per layout: seconds per insert of ``num_envs`` env-split rows and per
    sample of ``batch`` rows, and the collectives XLA compiled into each. Rows of 27 float32 are
    Hopper's transition (obs, action, reward, next obs, discount)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from arjax import replay
    from arjax.config import ConfigError
    devices = jax.devices()
    if len(devices) < 2 or num_envs % len(devices) or capacity % num_envs:
        raise ConfigError(f"--replay-layout needs 2 or more devices dividing num_envs={num_envs} (found "
                          f"{len(devices)}; on a CPU: XLA_FLAGS=--xla_force_host_platform_device_count=4)")
    mesh = Mesh(np.asarray(devices), ("d",))
    by_env, rows_split = NamedSharding(mesh, PartitionSpec("d")), NamedSharding(mesh, PartitionSpec(None, "d"))
    rows = jax.device_put(jnp.ones((num_envs, row_floats)), by_env)
    ring = replay.init(jnp.zeros(row_floats), capacity)
    ring = ring._replace(data=jax.device_put(ring.data, by_env))
    slots = jax.device_put(jnp.zeros((capacity // num_envs, num_envs, row_floats)), rows_split)

    def ring_insert(buffer, step, new):  # the ring keeps its own write pointer
        return replay.insert(buffer, new)

    def slot_insert(data, step, new):
        return jax.lax.dynamic_update_index_in_dim(data, new, step % data.shape[0], 0)

    def slot_sample(data, key):
        i = jax.random.randint(key, (batch,), 0, capacity)
        return data[i // num_envs, i % num_envs]

    layouts = {"ring, split along rows": (ring, jax.jit(ring_insert, donate_argnums=0),
                                          jax.jit(lambda b, k: replay.sample(b, k, batch))),
               "slots x envs, split along envs": (slots, jax.jit(slot_insert, donate_argnums=0),
                                                  jax.jit(slot_sample))}
    out = {}
    for name, (buffer, insert, sample) in layouts.items():
        insert_hlo = insert.lower(buffer, jnp.int32(0), rows).compile().as_text()
        sample_hlo = sample.lower(buffer, jax.random.PRNGKey(0)).compile().as_text()

        # Each call waits for the last: many collective programs in flight can deadlock the CPU backend's
        # forced devices on a machine of fewer cores, and the latency of one call is what is compared.
        def inserts(state):
            for k in range(calls):
                state = jax.block_until_ready(insert(state, jnp.int32(k), rows))
            return state

        def samples(_):
            return [jax.block_until_ready(sample(buffer, jax.random.PRNGKey(k))) for k in range(calls)][-1]
        _, insert_s, buffer = _timed(inserts, buffer, repeats)
        _, sample_s, _ = _timed(samples, None, repeats)
        out[name] = {"insert_us": 1e6 * insert_s / calls, "sample_us": 1e6 * sample_s / calls,
                     "insert_collectives": collective_counts(insert_hlo),
                     "sample_collectives": collective_counts(sample_hlo), "devices": len(devices),
                     "device": devices[0].device_kind, "num_envs": num_envs, "capacity": capacity, "batch": batch}
    return out


POPULATION_ALPHAS = (0.01, 0.05, 0.1, 0.15, 0.2)


def main(argv=None):
    p = OneLineErrors(prog="python -m arjax.bench", description=__doc__.split("\n")[0])
    p.add_argument("--env", default="hopper")
    p.add_argument("--num-envs", default="1024,4096")
    p.add_argument("--methods", default="pr,nr")
    p.add_argument("--preset", default="fast", choices=sorted(PRESETS))
    p.add_argument("--steps-per-epoch", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-donate", action="store_true",
                   help="do not donate the train state to the epoch (the donation lever's 'before')")
    p.add_argument("--population", type=int, default=0, help="also time a vmapped population of this many members")
    p.add_argument("--population-envs", type=int, default=4096, help="num_envs of each population member")
    p.add_argument("--eval-seeds", type=int, default=0, help="also time the mass + mass_noise grids for this many seeds")
    p.add_argument("--eval-progress", action="store_true",
                   help="time the evaluation a second time with its progress callback, to show what it costs")
    p.add_argument("--eval-episodes", type=int, default=None, help="episodes per grid point (default: the paper's)")
    p.add_argument("--matmul-precision", default=None, choices=["bfloat16", "tensorfloat32", "float32"],
                   help="jax_default_matmul_precision for the networks (a speed lever; default: XLA's)")
    p.add_argument("--tabular", action="store_true", help="also time PR-PI for S=1000, A=20")
    p.add_argument("--replay-layout", action="store_true",
                   help="time the replay buffer's insert and sample split over every device, in today's ring "
                        "layout and in slots x envs, with the collectives each compiles to (2+ devices)")
    p.add_argument("--checkpoint", type=int, default=0, metavar="NUM_ENVS",
                   help="also time saving and restoring the train state (replay included) at this many envs")
    p.add_argument("--normalizer", action="store_true",
                   help="also time the observation normaliser against brax's running_statistics")
    p.add_argument("--json", default=None, help="write the rows to this file too")
    g = p.add_argument_group("learning speed (--learning ENV; see arjax/learning_bench.py)")
    g.add_argument("--learning", default=None, metavar="ENV",
                   help="time the deterministic return against wall time instead of the throughput table")
    g.add_argument("--lever", action="append", default=None,
                   help="'PRESET field=value ...', repeatable: each trains as its own program (default: fast, "
                        "or none with --peer)")
    g.add_argument("--seeds", type=int, default=3, help="seeds per lever, trained as one vmapped program")
    g.add_argument("--alphas", default=None, help="alphas of every lever, members of the same program "
                                                  "(default: each lever's own)")
    g.add_argument("--seconds", type=float, default=130.0, help="wall-time budget per lever, compile included")
    g.add_argument("--snapshot-every", type=float, default=5.0, help="seconds between policy snapshots")
    g.add_argument("--learning-episodes", type=int, default=32, help="evaluation episodes per snapshot and member")
    g.add_argument("--thresholds", default=None, metavar="R,R,...",
                   help="returns to time the mean to (default: the domain's, e.g. Hopper 1000,2000,3000, "
                        "HalfCheetah 2000,4000,8000, Humanoid 1000,3000,5000)")
    g.add_argument("--stable-from", type=float, default=None,
                   help="the return after which a seed's fall below its best is reported (default: 5/6 of the "
                        "domain's last threshold, Hopper 2500)")
    g.add_argument("--no-floor", action="store_true", help="skip the env-only floor at each lever's batch")
    g.add_argument("--target-actor", action="store_true",
                   help="also evaluate each snapshot's target actor (the Polyak average the critic's target reads), "
                        "as a row of its own; training is unchanged")
    g.add_argument("--averaged-actor", type=float, default=None, metavar="SECONDS",
                   help="also evaluate, at each snapshot, the mean of the actor's snapshots over the last SECONDS, "
                        "as a row of its own; training is unchanged")
    g.add_argument("--peer", default=None, choices=["sac"],
                   help="also train brax's SAC with its published settings, timed by the same clock")
    g.add_argument("--peer-seeds", type=int, default=None, help="seeds of the peer, one after another "
                                                               "(default: --seeds)")
    g.add_argument("--peer-eval-every", type=int, default=50_000,
                   help="env steps between the peer's evaluations (brax evaluates inside its loop)")
    g.add_argument("--csv", default=None, help="learning curves in long format")
    g.add_argument("--export", default=None, metavar="DIR",
                   help="write each member's last and best snapshot as DIR/<lever>/a<alpha>-s<seed>/policy*.npz")
    g.add_argument("--figure", default=None, help="return against wall time, one line per lever (PNG)")
    g.add_argument("--learning-from", default=None, metavar="JSON,...",
                   help="no training: the table, --figure and --csv of earlier --learning --json files together")
    # Any other Config field overrides the preset of the timed runs, as in `python -m arjax.train`
    # (--replay-capacity is raised to 4 x num_envs where it is smaller).
    add_config_flags(p, skip=("env", "num_envs", "method", "steps_per_epoch"))
    args = p.parse_args(argv)
    if args.learning is not None or args.learning_from:
        from arjax.learning_bench import main as learning_main
        return run_command(lambda: learning_main(args))
    return run_command(lambda: throughput(args, p))


def throughput(args, p) -> int:
    """The throughput table: env-only floor against training, per batch size and method."""
    sizes = [int(x) for x in args.num_envs.split(",") if x]
    methods = [m for m in args.methods.split(",") if m]
    base = PRESETS[args.preset].replace(**config_overrides(args))
    configs = {(n, m): validate(base.replace(env=args.env, num_envs=n, method=m, steps_per_epoch=args.steps_per_epoch,
                                            replay_capacity=max(base.replay_capacity, 4 * n),
                                            param_groups=min(base.param_groups, n)))
               for n in sizes for m in methods}

    if args.population < 0 or args.eval_seeds < 0 or args.checkpoint < 0 or any(n < 1 for n in sizes):
        p.error("--num-envs, --population, --eval-seeds and --checkpoint must be positive")
    import jax
    if args.matmul_precision:
        jax.config.update("jax_default_matmul_precision", args.matmul_precision)

    from arjax.envs import make_vec_env
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
    env = make_vec_env(args.env, base.replace(env=args.env).resolved_backend, base.episode_length, base.ls_iterations)
    rows = []
    header = f"{'env':10s} {'envs':>6s} {'method':6s} {'floor/s':>11s} {'train/s':>11s} {'ratio':>6s} " \
             f"{'grads/s':>9s} {'compile s':>9s} {'peak MiB':>9s}"
    for n in sizes:
        floor, floor_compile = env_floor(env, n, 100, args.repeats, jax.random.PRNGKey(0))
        for m in methods:
            sps, gps, compile_s = training(configs[(n, m)], env, args.repeats, donate=not args.no_donate)
            peak = _peak_bytes()
            rows.append({"env": args.env, "num_envs": n, "method": m, "floor_steps_per_s": floor,
                         "train_steps_per_s": sps, "ratio": sps / floor, "grads_per_s": gps,
                         "compile_s": compile_s, "peak_mib": None if peak is None else peak / 2**20,
                         "device": jax.devices()[0].device_kind, "preset": args.preset,
                         "rounds_per_step": base.rounds_per_step, "eval_inline": base.eval_inline,
                         "replay_capacity": configs[(n, m)].replay_capacity,
                         "donate": not args.no_donate, "matmul_precision": args.matmul_precision,
                         "xla_flags": os.environ.get("XLA_FLAGS", "")})
            print(f"  measured {args.env} {n} {m}: floor {floor:,.0f}/s train {sps:,.0f}/s", flush=True)
            _dump(args.json, rows)
    if args.population:
        n = args.population_envs
        cfg = validate(base.replace(env=args.env, num_envs=n, steps_per_epoch=args.steps_per_epoch,
                                    param_groups=min(base.param_groups, n),
                                    replay_capacity=max(base.replay_capacity, 4 * n)))
        total = args.population * n
        floor, _ = env_floor(env, total, 100, args.repeats, jax.random.PRNGKey(0))
        sps, compile_s = population_training(cfg, args.population, args.repeats)
        peak = _peak_bytes()
        rows.append({"env": args.env, "num_envs": total, "method": f"{cfg.method}x{args.population}",
                     "floor_steps_per_s": floor, "train_steps_per_s": sps, "ratio": sps / floor, "grads_per_s": None,
                     "compile_s": compile_s, "peak_mib": None if peak is None else peak / 2**20,
                     "device": jax.devices()[0].device_kind, "preset": args.preset,
                     "rounds_per_step": base.rounds_per_step})
        print(f"  measured population {args.population} x {n}: floor {floor:,.0f}/s train {sps:,.0f}/s", flush=True)
        _dump(args.json, rows)
    if args.eval_seeds:
        cfg = base.replace(env=args.env)
        for with_progress in (False, True) if args.eval_progress else (False,):
            r = evaluation_timing(cfg, env, args.eval_seeds, args.eval_episodes, with_progress=with_progress)
            floor, _ = env_floor(env, r["parallel_episodes"], 100, args.repeats, jax.random.PRNGKey(0))
            rows.append({"evaluation": r["grid"], **r, "floor_steps_per_s": floor})
            print(f"  measured evaluation {r['grid']}{' with progress' if with_progress else ''}: "
                  f"{r['seconds']:.1f} s, {r['env_steps_per_s']:,.0f} steps/s", flush=True)
            _dump(args.json, rows)
    if args.tabular:
        dt, compile_s = tabular_timing()
        rows.append({"tabular": "pr_policy_iteration S=1000 A=20 iters=20", "seconds": dt, "compile_s": compile_s})
    if args.replay_layout:
        for name, r in replay_layout_timing().items():
            rows.append({"replay_layout": name, **r})
    if args.checkpoint:
        cfg = validate(base.replace(env=args.env, num_envs=args.checkpoint, steps_per_epoch=args.steps_per_epoch,
                                    param_groups=min(base.param_groups, args.checkpoint),
                                    replay_capacity=max(base.replay_capacity, 4 * args.checkpoint)))
        r = checkpoint_timing(cfg, args.repeats)
        rows.append({"checkpoint": args.env, "num_envs": cfg.num_envs, "replay_capacity": cfg.replay_capacity,
                     "checkpoint_every": cfg.checkpoint_every, **r})
        _dump(args.json, rows)
    if args.normalizer:
        for dim, times in normalizer_timing().items():
            rows.append({"normalizer": f"update + normalise, 4096 rows of {dim}",
                         **{f"{k}_us": v * 1e6 for k, v in times.items()}})
    if any("floor_steps_per_s" in r and "method" in r for r in rows):
        print(header)
    for r in rows:
        if "replay_layout" in r:
            named = lambda counts: ", ".join(f"{v} {k}" for k, v in counts.items() if v) or "none"  # noqa: E731
            print(f"replay {r['replay_layout']} over {r['devices']} devices ({r['num_envs']} envs, "
                  f"{r['capacity']:,} rows): insert {r['insert_us']:.1f} us (collectives: "
                  f"{named(r['insert_collectives'])}), sample {r['batch']} {r['sample_us']:.1f} us (collectives: "
                  f"{named(r['sample_collectives'])})")
            continue
        if "checkpoint" in r:
            print(f"checkpoint {r['checkpoint']} {r['num_envs']} envs, {r['replay_capacity']:,}-row replay: "
                  f"{r['state_mib']:.0f} MiB ({r['replay_mib']:.0f} of it replay), save {r['save_s']:.2f} s, "
                  f"restore {r['restore_s']:.2f} s (first save {r['first_save_s']:.2f} s)")
            continue
        if "normalizer" in r:
            print(f"{r['normalizer']}: arjax {r['arjax_us']:.1f} us, brax running_statistics {r['brax_us']:.1f} us")
            continue
        if "tabular" in r:
            print(f"{r['tabular']}: {r['seconds']:.3f} s after a {r['compile_s']:.1f} s compile")
            continue
        if "evaluation" in r:
            tag = f" with progress ({r['progress_lines']} lines)" if r.get("progress") else ""
            print(f"evaluation {r['grid']}{tag}: {r['seeds']} seeds, {r['episodes']} episodes in {r['seconds']:.1f} s "
                  f"({r['compile_s']:.1f} s of it compiling), {r['env_steps_per_s']:,.0f} env steps/s after compile; "
                  f"floor at "
                  f"{r['parallel_episodes']} envs {r['floor_steps_per_s']:,.0f}/s")
            continue
        peak = "n/a" if r["peak_mib"] is None else f"{r['peak_mib']:.0f}"
        grads = "n/a" if r["grads_per_s"] is None else f"{r['grads_per_s']:,.0f}"
        print(f"{r['env']:10s} {r['num_envs']:6d} {r['method']:6s} {r['floor_steps_per_s']:11,.0f} "
              f"{r['train_steps_per_s']:11,.0f} {r['ratio']:6.2f} {grads:>9s} "
              f"{r['compile_s']:9.1f} {peak:>9s}")
    _dump(args.json, rows)
    return 0


def _dump(path, rows):
    """Rows so far, written atomically after each measurement, so a cut run keeps what it measured."""
    if path:
        with open(path + ".tmp", "w") as f:
            json.dump(rows, f, indent=2)
        os.replace(path + ".tmp", path)


if __name__ == "__main__":
    sys.exit(main())
