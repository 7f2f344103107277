"""brax's own SAC as the reference row of the learning benchmark: a stock peer timed by the same clock.

    python -m arjax.bench --learning hopper --lever fast --peer sac [--peer-seeds 3]

The peer trains with the settings brax's training notebook publishes for the env (Hopper: 128 envs, 64
updates of batch 512 per vectorised step, reward scale 30, gamma 0.997, learning rate 6e-4), on the same
unwrapped env arjax trains on, for the same wall-time budget counted from before its env is built.

Its clock leaves evaluation out, as arjax's snapshots do: brax evaluates inside its loop (a deterministic
1000-step rollout of 128 episodes every ``eval_every`` env steps), so the peer's time at an evaluation is the
wall time since its start less brax's own cumulative evaluation time (``eval/walltime``, which holds the
evaluation's first compile too). brax cannot be stopped between evaluations, so the run ends at the first
evaluation past the budget after at least one training epoch. The table's "ready" column stays empty for the
peer: brax's first training epoch cannot be seen from outside, only its start-up to the initial evaluation
(``initial_eval_s``). Seeds train one after another (brax trains one seed a call) and their curves meet on a
common grid of wall times, each seed's return at time t being that of its last evaluation at or before t.
The benchmark writes the peer's row after every evaluation, so a job cut off at its time limit keeps what
the peer had measured, marked partial.
"""

from __future__ import annotations

import contextlib
import time
from typing import Callable, Optional, Sequence

import numpy as np

# brax's training notebook, its Hopper and Walker2d SAC cells (the other envs' cells train PPO).
PUBLISHED_SAC = {
    "hopper": dict(num_timesteps=6_553_600, reward_scaling=30, episode_length=1000, normalize_observations=True,
                   action_repeat=1, discounting=0.997, learning_rate=6e-4, num_envs=128, batch_size=512,
                   grad_updates_per_step=64, max_devices_per_host=1, max_replay_size=1_048_576,
                   min_replay_size=8192),
    "walker2d": dict(num_timesteps=6_553_600, reward_scaling=5, episode_length=1000, normalize_observations=True,
                     action_repeat=1, discounting=0.997, learning_rate=6e-4, num_envs=128, batch_size=128,
                     grad_updates_per_step=32, max_devices_per_host=1, max_replay_size=1_048_576,
                     min_replay_size=8192),
}


class PeerStopped(Exception):
    """Raised from brax's progress callback once the budget is spent: brax has no other way to stop."""


@contextlib.contextmanager
def replicated_stand_in():
    """brax's pmap trainers call ``jax.device_put_replicated``, which jax >= 0.10 removed. For the duration
    of the block, a stand-in that returns what it did: one copy per device, stacked on a new leading axis and
    sharded along it. Nothing is touched where jax still has the function."""
    import jax
    import jax.numpy as jnp
    if hasattr(jax, "device_put_replicated"):
        yield
        return

    def device_put_replicated(tree, devices):
        devices = list(devices)
        sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(devices, ("d",)), jax.sharding.PartitionSpec("d"))
        return jax.tree.map(lambda x: jax.device_put(jnp.stack([jnp.asarray(x)] * len(devices)), sharding), tree)

    jax.device_put_replicated = device_put_replicated
    try:
        yield
    finally:
        del jax.device_put_replicated


def step_curve(walls: Sequence[float], values: Sequence[float], grid: Sequence[float]) -> list:
    """Each grid time's value: that of the last point at or before it (NaN before the first)."""
    walls, values = np.asarray(walls, float), np.asarray(values, float)
    idx = np.searchsorted(walls, np.asarray(grid, float), side="right") - 1
    return [float(values[i]) if i >= 0 else float("nan") for i in idx]


def common_grid(runs: Sequence[dict], every: float):
    """The seeds' evaluations on one grid of wall times, every ``every`` s from the moment all have evaluated
    their initial policy to the end of the shortest run: (grid, each seed's returns on it, mean env steps)."""
    start = max(r["walls"][0] for r in runs)
    # A seed whose start-up outlasted another's whole run holds that run's last value from there on.
    end = max(min(r["walls"][-1] for r in runs), start)
    grid = sorted(set(np.arange(start, end, every).tolist() + [end]))
    seed_curves = [step_curve(r["walls"], r["returns"], grid) for r in runs]
    steps = np.mean([step_curve(r["walls"], r["env_steps"], grid) for r in runs], axis=0)
    return grid, seed_curves, steps


def new_run(seed: int, settings: dict) -> dict:
    """One seed's run as ``sac_seed`` fills it: its evaluations' clock, env steps, return and job wall time."""
    return {"walls": [], "env_steps": [], "returns": [], "job_walls": [], "seed": seed, "settings": settings}


def add_evaluation(run: dict, clock: float, env_steps: int, ret: float, job_wall: float) -> None:
    for key, value in zip(("walls", "env_steps", "returns", "job_walls"), (clock, env_steps, ret, job_wall)):
        run[key].append(value)


def sac_seed(env_name: str, seed: int, seconds: float, eval_every: int, settings: Optional[dict] = None,
             progress: Callable = print, env=None, on_eval: Optional[Callable[[dict], None]] = None) -> dict:
    """One seed of brax's SAC for ``seconds`` of its clock: its evaluations (clock, env steps, return, and the
    job's wall time with the evaluations, which is what a time-limited job pays). ``on_eval`` sees the run so
    far after every evaluation. ``settings`` replace the published ones and ``env`` (a brax Env) arjax's build
    of ``env_name``, for a test's tiny run."""
    from brax.training.agents.sac import train as sac

    from arjax.envs import make_brax_env
    s = dict(PUBLISHED_SAC[env_name] if settings is None else settings)
    s.setdefault("num_eval_envs", 128)
    # brax evaluates num_evals times over num_timesteps: an evaluation every ~eval_every env steps.
    s["num_evals"] = max(2, s["num_timesteps"] // eval_every + 1)
    t0 = time.time()
    env = make_brax_env(env_name) if env is None else env
    run = new_run(seed, s)

    def on_progress(step, metrics):
        job = time.time() - t0
        clock = job - float(metrics["eval/walltime"])
        add_evaluation(run, clock, int(step), float(metrics["eval/episode_reward"]), job)
        progress(f"  t {clock:6.1f} s | {int(step):>11,d} env steps | return {run['returns'][-1]:8.1f}"
                 f" | job {job:6.1f} s")
        if on_eval is not None:
            on_eval(run)
        if clock >= seconds and step > 0:  # at least one training epoch, however long the start-up took
            raise PeerStopped

    with replicated_stand_in():
        try:
            sac.train(env, seed=seed, deterministic_eval=True, progress_fn=on_progress, **s)
        except PeerStopped:
            pass
    return run


def sac_record(env_name: str, seeds: Sequence[int], seconds: float, snapshot_every: float, eval_every: int,
               settings: Optional[dict] = None, progress: Callable = print, env=None,
               on_partial: Optional[Callable[[dict], None]] = None) -> dict:
    """The peer's row in learning_bench's record format (one 'alpha' key, "0": SAC is not robust); its times
    to thresholds come from ``learning_bench.summarise``. ``on_partial`` gets the row of the evaluations so
    far (``"partial": True``) after each one past a seed's first, so a job killed at its time limit can keep
    what the peer had measured."""
    runs = []

    def partial(run):
        if len(run["walls"]) >= 2:
            on_partial(peer_record(env_name, runs + [run], seconds, snapshot_every, partial=True))

    for seed in seeds:
        progress(f"[brax sac] {env_name} seed {seed}, {seconds:g} s")
        runs.append(sac_seed(env_name, seed, seconds, eval_every, settings, progress, env,
                             on_eval=None if on_partial is None else partial))
    return peer_record(env_name, runs, seconds, snapshot_every)


def peer_record(env_name: str, runs: Sequence[dict], seconds: float, snapshot_every: float,
                partial: bool = False) -> dict:
    """The row of the seeds' runs (``sac_seed``'s)."""
    import jax

    grid, seed_curves, steps = common_grid(runs, snapshot_every)
    mean = np.mean(seed_curves, axis=0)
    # Throughput from the end of the first training epoch on (its prefill and compile excluded), as
    # arjax's levers count theirs from their first epoch.
    first = lambda r: 1 if len(r["walls"]) > 2 else 0
    train_s = np.mean([r["walls"][-1] - r["walls"][first(r)] for r in runs])
    env_rate = np.mean([(r["env_steps"][-1] - r["env_steps"][first(r)])
                        / max(r["walls"][-1] - r["walls"][first(r)], 1e-9) for r in runs])
    settings = runs[0]["settings"]
    upe = settings["grad_updates_per_step"] / settings["num_envs"]  # updates per env step
    grad_steps = [int(max(0.0, x - settings["min_replay_size"]) * upe) for x in steps]
    entry = {"mean_curve": mean.tolist(), "seed_curves": [list(c) for c in seed_curves],
             "final_mean": float(mean[-1]), "best_mean": float(mean.max()),
             "best_mean_at_s": float(grid[int(mean.argmax())])}
    # A partial row says so in its name, where the table and the figure show it.
    return {"lever": "brax sac (published settings)" + (" [partial]" if partial else ""), "peer": "sac",
            "partial": partial,
            "config": {"env": env_name, **settings},
            "members": [(0.0, int(r["seed"])) for r in runs], "seconds": seconds, "walls": grid,
            "env_steps": [int(x) for x in steps], "grad_steps": grad_steps,
            # brax's first epoch is not observable from outside: only the start-up to its initial evaluation.
            "phases": {"ready_s": None, "initial_eval_s": float(np.mean([r["walls"][0] for r in runs]))},
            "epochs": None,
            "train_s": float(train_s), "eval_s": None, "env_steps_per_s": float(env_rate),
            "updates_per_s": float(env_rate * upe), "by_alpha": {"0": entry},
            # What the peer cost the job, its evaluations included: what a time-limited job must plan for.
            "job_s": float(sum(r["job_walls"][-1] for r in runs)),
            "seed_runs": list(runs), "device": jax.devices()[0].device_kind}
