"""How much the opt-in ``--ls-iterations K`` changes an env's physics, against a converged solve.

    python -m experiments.solver_fidelity --env hopper --ls 1,2,4,6,10 [--envs 64] [--steps 200]
        [--episodes 256] [--seed 0] [--policy RUN] [--out results/solver_fidelity/hopper]

MJX's constraint solver stops after ``iterations`` Newton/CG steps, each with up to ``ls_iterations``
line-search steps. Hopper, Walker2d and HalfCheetah ship with 4 and 50; ``--ls-iterations 6`` made the
Hopper floor 3.6x faster on a GPU (docs/benchmarks-log.md), so the question is what it costs in fidelity. Three
measurements, each of the shipped settings (``default``) and of every K, all against a reference solve
with 100 iterations of up to 100 line-search steps:

- **one step**: from states visited under uniform random actions with the default physics (no resets,
  so fallen bodies in contact are included), one env step with each setting; the error of the next
  qvel against the reference's, as a fraction of the reference's change in qvel over that step, and the
  absolute error of the next qpos;
- **episodes**: the same random action sequences from the same initial states under each setting;
  the return and length to the first termination, and the first step at which qpos departs from the
  reference's trajectory by more than 1 cm / 0.01 rad (chaos makes every setting depart eventually,
  the reference's own float noise included, so this is a time scale, not a pass mark);
- **speed**: env-only steps/s of each setting through the trainer's batched step, in this process.

Random flailing is not what a trained policy does: a hopping or running gait lands harder and keeps
its contacts busier. With ``--policy RUN`` (a run folder of the same env) the run's deterministic actor
chooses every action instead, in the visited states and in the episodes, each acting on what its own
setting's physics shows it: the one-step errors are then taken on the trained gait's states, and an
episode's return minus the reference's is what a cap costs that policy.

Writes ``summary.json`` (every number above), ``one_step_errors.npz`` (the per-state errors) and
``one_step_errors.png`` (their distributions).
"""

from __future__ import annotations

import os
import sys
import time

from arjax.config import ENVS
from experiments.common import experiment_parser

REFERENCE = {"iterations": 100, "ls_iterations": 100}
DEPARTURE = 0.01  # qpos units: metres for slide joints, radians for hinges


def _parse(argv):
    p = experiment_parser("python -m experiments.solver_fidelity", __doc__)
    p.add_argument("--env", default="hopper", help=f"one of {', '.join(ENVS)} (not swimmer: it has no MJX model)")
    p.add_argument("--ls", default="1,2,4,6,10", help="comma-separated line-search iteration caps K to compare")
    p.add_argument("--envs", type=int, default=64, help="parallel envs that visit the one-step states")
    p.add_argument("--steps", type=int, default=200, help="random-action steps each of those envs takes")
    p.add_argument("--episodes", type=int, default=256, help="random-action episodes per setting")
    p.add_argument("--episode-steps", type=int, default=1000, help="the episodes' time limit")
    p.add_argument("--speed-envs", type=int, default=256, help="batch of the steps/s measurement (0: skip)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", default=None, help="a run folder of this env: its deterministic actor acts "
                                                  "instead of uniform random actions")
    p.add_argument("--out", default=None, help="default: results/solver_fidelity/ENV")
    args = p.parse_args(argv)
    try:
        args.ls = [int(x) for x in args.ls.split(",") if x.strip()]
    except ValueError:
        p.error(f"--ls {args.ls!r}: comma-separated integers expected")
    if args.env not in ENVS or args.env == "swimmer":
        p.error(f"--env {args.env!r}: one of {', '.join(e for e in ENVS if e != 'swimmer')}")
    if not args.ls or min(args.ls) < 1:
        p.error("--ls: at least one value, each >= 1")
    for name in ("envs", "steps", "episodes", "episode_steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.speed_envs < 0:
        p.error("--speed-envs must be >= 0")
    if args.policy is not None:
        args.policy_config = policy_config(p, args.policy, args.env)
    args.out = args.out or os.path.join("results", "solver_fidelity", args.env)
    return args


def policy_config(p, folder, env):
    """The config of run ``folder`` (read as the evaluator reads it), refused before anything compiles
    unless it is a run of ``env`` with a complete checkpoint."""
    from arjax import checkpoint
    from arjax.grid import EvaluationError
    from arjax.run_io import load_runs
    try:
        ((_, config),), = load_runs([folder]).values()
    except EvaluationError as e:
        p.error(f"--policy: {e}")
    if config.env != env:
        p.error(f"--policy {folder!r} is a run of {config.env}, not of {env}")
    if checkpoint.latest_epoch(os.path.join(folder, "checkpoints")) is None:
        p.error(f"--policy {folder!r} has no checkpoint")
    return config


def load_policy(folder, config):
    """act(obs) -> action: the deterministic actor of run ``folder``'s latest checkpoint, with its
    observation normaliser (what ``arjax.evaluate`` runs on the grids)."""
    import jax

    from arjax.grid import make_policy
    from arjax.run_io import load_policies
    stacked, trainer = load_policies([(folder, config)])
    params = jax.tree.map(lambda x: x[0], stacked)
    policy = make_policy(trainer.env, config)
    key = jax.random.PRNGKey(0)  # the deterministic policy ignores it
    return lambda obs: policy(params, obs.astype("float32"), key)


def settings(name, ls_values):
    """(label -> iteration caps, label -> brax env): one model, differing only in the solver's caps."""
    from arjax.envs import make_brax_env
    default = make_brax_env(name)
    opt = default.sys.opt
    out = {"reference": REFERENCE, "default": {"iterations": int(opt.iterations),
                                               "ls_iterations": int(opt.ls_iterations)}}
    out.update({f"ls={k}": {"iterations": int(opt.iterations), "ls_iterations": k} for k in ls_values})
    envs = {}
    for label, caps in out.items():
        e = default if label == "default" else make_brax_env(name)
        e.unwrapped.sys = e.sys.replace(opt=e.sys.opt.replace(**caps))
        envs[label] = e
    return out, envs


def visited_states(env, key, n_envs, steps, act=None):
    """(steps * n_envs) brax states and the actions taken from them, under ``env``'s physics: uniform
    random actions, or ``act(obs)``'s."""
    import jax
    k_reset, k_act = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))
    actions = jax.random.uniform(k_act, (steps, n_envs, env.action_size), minval=-1.0, maxval=1.0)

    def body(s, a):
        a = a if act is None else act(s.obs)
        return jax.vmap(env.step)(s, a), (s, a)

    _, (states, actions) = jax.lax.scan(body, state, actions)
    flat = lambda x: x.reshape((steps * n_envs,) + x.shape[2:])
    return jax.tree.map(flat, states), flat(actions)


def one_step(env, states, actions, chunk):
    """The next qpos and qvel of every (state, action), ``chunk`` states at a time. One vmap over all
    6,400 Hopper states deadlocked XLA's CPU runtime (every thread idle, the result never ready) in each
    of four runs, not always at the same setting; in chunks of 32 the same run finished."""
    import jax

    def step(sa):
        nxt = env.step(*sa)
        return nxt.pipeline_state.qpos, nxt.pipeline_state.qvel

    return jax.lax.map(step, (states, actions), batch_size=chunk)


def episodes(env, key, n, length, actions, act=None):
    """Return and length to the first termination, and the qpos trajectory, of ``n`` episodes: of the
    given action sequences, or of ``act(obs)``'s actions."""
    import jax
    import jax.numpy as jnp
    state = jax.vmap(env.reset)(jax.random.split(key, n))

    def body(carry, a):
        s, alive, total, steps = carry
        s = jax.vmap(env.step)(s, a if act is None else act(s.obs))
        total = total + alive * s.reward
        steps = steps + alive
        alive = alive * (1.0 - s.done)
        return (s, alive, total, steps), s.pipeline_state.qpos

    ones = jnp.ones(n)
    (_, _, total, steps), qpos = jax.lax.scan(body, (state, ones, 0 * ones, 0 * ones), actions[:length])
    return total, steps, qpos


def departure_step(qpos, reference_qpos):
    """Per episode, the first step whose qpos departs from the reference by more than DEPARTURE
    (the episode length + 1 where it never does)."""
    import numpy as np
    off = np.max(np.abs(qpos - reference_qpos), axis=-1) > DEPARTURE  # (steps, episodes)
    return np.where(off.any(axis=0), off.argmax(axis=0) + 1, off.shape[0] + 1)


def speed(name, ls, n_envs, key):
    from arjax.bench import env_floor
    from arjax.envs import make_vec_env
    return env_floor(make_vec_env(name, "mjx", 1000, ls), n_envs, 100, 2, key)[0]


def percentiles(x):
    import numpy as np
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {k: None for k in ("median", "p90", "p99", "max")}
    return {"median": float(np.median(x)), "p90": float(np.quantile(x, 0.9)), "p99": float(np.quantile(x, 0.99)),
            "max": float(np.max(x))}


def run(args, command="", progress=print) -> dict:
    import jax
    import numpy as np

    from arjax.run_io import write_json_atomic
    from arjax.stats import bootstrap_ci
    t0 = time.time()
    caps, envs = settings(args.env, args.ls)
    action_size = envs["default"].action_size
    key = jax.random.PRNGKey(args.seed)
    k_states, k_episodes, k_actions, k_speed = jax.random.split(key, 4)
    act = load_policy(args.policy, args.policy_config) if args.policy else None
    states, actions = jax.jit(lambda k: visited_states(envs["default"], k, args.envs, args.steps, act))(k_states)
    progress(f"[solver_fidelity {args.env}] {args.envs * args.steps:,} visited states, "
             f"{'the policy of ' + args.policy if act else 'random'} actions ({time.time() - t0:.0f}s)")
    ep_actions = jax.random.uniform(k_actions, (args.episode_steps, args.episodes, action_size),
                                    minval=-1.0, maxval=1.0)
    nxt, eps = {}, {}
    for label, e in envs.items():
        q, v = jax.jit(lambda s, a, e=e: one_step(e, s, a, args.envs))(states, actions)
        nxt[label] = (np.asarray(q, np.float64), np.asarray(v, np.float64))
        total, steps, qpos = jax.jit(lambda k, a, e=e: episodes(e, k, args.episodes, args.episode_steps, a, act))(
            k_episodes, ep_actions)
        eps[label] = (np.asarray(total, np.float64), np.asarray(steps), np.asarray(qpos, np.float64))
        progress(f"[solver_fidelity {args.env}] {label} {caps[label]}: one step and {args.episodes} episodes "
                 f"({time.time() - t0:.0f}s)")
    v_prev = np.asarray(states.pipeline_state.qvel, np.float64)
    q_ref, v_ref = nxt["reference"]
    change = np.linalg.norm(v_ref - v_prev, axis=-1)
    # States whose velocity barely changes (a body at rest) would divide by ~0; they are reported apart.
    moving = change > 1e-3 * max(float(np.median(change)), 1e-12)
    summary = {"check": "solver_fidelity", "env": args.env, "device": jax.devices()[0].device_kind,
               "command": command,
               "seed": args.seed, "reference": REFERENCE, "one_step_states": int(change.size),
               "actions": "policy" if act else "uniform random", "policy": args.policy,
               "policy_ls_iterations": args.policy_config.ls_iterations if act else None,
               "states_with_velocity_change": int(moving.sum()), "departure_threshold": DEPARTURE,
               "episode_steps": args.episode_steps, "episodes": args.episodes, "settings": {}}
    errors = {}
    total_ref = eps["reference"][0]
    for label in envs:
        q, v = nxt[label]
        rel = np.linalg.norm(v - v_ref, axis=-1)[moving] / change[moving]
        errors[label] = rel
        total, steps, qpos = eps[label]
        mean, lo, hi = bootstrap_ci(total[:, None])
        diff_mean, diff_lo, diff_hi = bootstrap_ci((total - total_ref)[:, None])
        summary["settings"][label] = {
            **caps[label],
            "one_step_relative_qvel_error": percentiles(rel),
            "one_step_qpos_error": percentiles(np.max(np.abs(q - q_ref), axis=-1)),
            "episode_return": {"mean": float(mean[0]), "ci_low": float(lo[0]), "ci_high": float(hi[0])},
            "episode_return_minus_reference": {"mean": float(diff_mean[0]), "ci_low": float(diff_lo[0]),
                                               "ci_high": float(diff_hi[0])},
            "episode_length_mean": float(np.mean(steps)),
            "departure_step": percentiles(departure_step(qpos, eps["reference"][2])),
        }
    if args.speed_envs:
        for label in ["default"] + [f"ls={k}" for k in args.ls]:
            sps = speed(args.env, caps[label]["ls_iterations"] if label != "default" else None, args.speed_envs,
                        k_speed)
            summary["settings"][label]["env_steps_per_s"] = sps
            progress(f"[solver_fidelity {args.env}] {label}: {sps:,.0f} env steps/s at {args.speed_envs} envs")
        summary["speed_envs"] = args.speed_envs
    os.makedirs(args.out, exist_ok=True)
    np.savez(os.path.join(args.out, "one_step_errors.npz"), **{k.replace("=", "_"): v for k, v in errors.items()})
    plot(errors, args.env, os.path.join(args.out, "one_step_errors.png"))
    write_json_atomic(os.path.join(args.out, "summary.json"), summary)
    progress(f"[solver_fidelity {args.env}] wrote {args.out}/summary.json ({time.time() - t0:.0f}s)")
    return summary


def plot(errors, env, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, rel in errors.items():
        if label == "reference":
            continue
        x = np.sort(np.maximum(rel, 1e-9))
        ax.plot(x, np.arange(1, x.size + 1) / x.size, label=label)
    ax.set_xscale("log")
    ax.set_xlabel("one-step qvel error / the step's qvel change, vs the reference (0 drawn at 1e-9)")
    ax.set_ylabel("fraction of visited states")
    ax.set_title(f"{env}: solver iteration caps")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _g(x):
    return "n/a" if x is None else f"{x:.2g}"


def table(summary) -> str:
    rows = ["| setting | iterations / ls | one-step qvel error (median, p99, max) | qpos error (p99, max) | return "
            "(mean, CI) | return - reference | departs at step (median) | env steps/s |",
            "|---|---|---|---|---|---|---:|---:|"]
    order = lambda label: (label != "reference", label != "default", summary["settings"][label]["ls_iterations"])
    for label, s in sorted(summary["settings"].items(), key=lambda item: order(item[0])):
        e, r, d = s["one_step_relative_qvel_error"], s["episode_return"], s["episode_return_minus_reference"]
        sps = f"{s['env_steps_per_s']:,.0f}" if "env_steps_per_s" in s else ""
        rows.append(f"| {label} | {s['iterations']} / {s['ls_iterations']} | {_g(e['median'])}, {_g(e['p99'])}, {_g(e['max'])} | "
                    f"{_g(s['one_step_qpos_error']['p99'])}, {_g(s['one_step_qpos_error']['max'])} | {r['mean']:.1f} [{r['ci_low']:.1f}, {r['ci_high']:.1f}] | "
                    f"{d['mean']:+.2f} [{d['ci_low']:+.2f}, {d['ci_high']:+.2f}] | "
                    f"{s['departure_step']['median']:.0f} | {sps} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parse(argv)
    summary = run(args, " ".join(["python -m experiments.solver_fidelity"] + list(argv)))
    print(f"actions: {summary['actions']}" + (f" ({summary['policy']})" if summary["policy"] else ""))
    print(table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
