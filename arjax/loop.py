"""The host loop every training shares: a single run is a population of one member whose state is not
stacked, a sweep chunk is a population of stacked members (``arjax.sweep``), and a best response is a
population of one without a folder (``arjax.evaluate.best_response``).

Per epoch the host calls one compiled epoch, builds each member's metrics row, guards it against
non-finite values, appends it to the member's metrics.jsonl (arjax.metrics_log), evaluates when due,
exports a new best policy, and calls the caller's checkpoint function. A SIGTERM stops at the end of the
epoch in flight, after a checkpoint. Nothing per step happens here.
"""

from __future__ import annotations

import contextlib
import os
import time
from typing import NamedTuple, Optional

import numpy as np

from arjax.stopping import Stopped, sigterm_requests_stop


class Member(NamedTuple):
    """One trained policy of a population: its name in messages ("" for a single run), its run folder
    (None for a best response, which writes nothing) and its config."""
    label: str
    folder: Optional[str]
    config: object


def jit_state_fn(fn, shardings=None, donate: bool = False):
    """``fn`` (returning a train state) jitted; with ``shardings`` (arjax.sharding) its output is laid out
    over their mesh."""
    import jax
    kwargs = {} if shardings is None else {"out_shardings": shardings}
    return jax.jit(fn, donate_argnums=0 if donate else (), **kwargs)


def jit_epoch_fn(fn, shardings=None, metric_shardings=None):
    """``fn`` (state -> (state, metrics)) jitted with its state donated, its outputs laid out as
    ``shardings`` and ``metric_shardings`` where they are given."""
    import jax
    kwargs = {} if shardings is None else {"out_shardings": (shardings, metric_shardings)}
    return jax.jit(fn, donate_argnums=0, **kwargs)


def compile_beside(jitted, abstract, shardings, work):
    """``work()`` on this thread while ``jitted`` (a state -> ... function) compiles for the state shaped as
    ``abstract`` on a second one: XLA compiles without holding the GIL, so set-up and the epoch's compile
    overlap instead of adding up. ``shardings`` (or None) lay the abstract state out as the real one will be.
    Returns (work's result, the compiled function, work's seconds, the compile's seconds)."""
    import jax
    from concurrent.futures import ThreadPoolExecutor
    if shardings is not None:
        abstract = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), abstract, shardings)

    def compile_timed():
        t = time.time()
        return jitted.lower(abstract).compile(), time.time() - t

    with ThreadPoolExecutor(1) as pool:
        pending = pool.submit(compile_timed)
        t = time.time()
        result = work()
        work_s = time.time() - t
        compiled, compile_s = pending.result()
        return result, compiled, work_s, compile_s


def placer(shardings=None):
    """host state -> device state, laid out as ``shardings`` where given."""
    import jax
    return jax.device_put if shardings is None else (lambda ts: jax.device_put(ts, shardings))


def resume_state(ckpt_dir: str, abstract, digest: str, place, refill, config, progress, label: str = "",
                 stacked: bool = False, shardings=None):
    """(state, epoch) restored from the newest checkpoint in ``ckpt_dir`` that verifies
    (arjax.checkpoint.restore_newest_intact), placed on the device (straight into ``shardings`` where
    given, which a state spread over several processes needs); a checkpoint without a replay buffer is
    refilled by ``refill`` with random-action steps, as a fresh start's prefill does, and the line says so."""
    from arjax import checkpoint
    ts, epoch, had_buffer = checkpoint.restore_newest_intact(ckpt_dir, abstract, digest, progress, shardings)
    ts = place(ts)
    if not had_buffer:
        buffers = "replay buffers: refilling each" if stacked else "a replay buffer: refilling it"
        progress(f"{label}resumed epoch {epoch} without {buffers} with "
                 f"{config.prefill_steps * config.num_envs} random-action steps")
        ts = refill(ts)
    else:
        progress(f"{label}resumed from epoch {epoch}")
    return ts, epoch


def timed_epoch(epoch_fn, ts):
    """One compiled epoch and its wall time: (state, training metrics, ``probe/*`` metrics, seconds). Fetching
    the metrics is the epoch's one host sync, so the time covers the device work."""
    import jax
    t0 = time.time()
    ts, m = epoch_fn(ts)
    m = jax.device_get(m)
    dt = time.time() - t0
    probe = {k: m.pop(k) for k in list(m) if k.startswith("probe/")}
    return ts, m, probe, dt


def evaluation_due(config, e: int, n_epochs: int, probe: dict, windows_seen: int) -> tuple:
    """(source, windows_seen) after epoch index ``e``: source is "probe" where an inline-evaluation window
    closed during the epoch (its returns are in ``probe``), "separate" where the separate evaluator runs
    (every ``eval_every`` epochs, or only on the final policy under ``eval_inline``), else None. ``probe``
    holds the epoch's ``probe/*`` metrics, with a leading member axis in a sweep (members share windows)."""
    last = e + 1 == n_epochs
    if config.eval_inline:
        windows = int(np.asarray(probe["probe/windows"]).reshape(-1)[0])
        if last:
            return "separate", windows
        return ("probe" if windows > windows_seen else None), windows
    due = config.eval_every and ((e + 1) % config.eval_every == 0 or last)
    return ("separate" if due else None), windows_seen


def nonfinite_quantity(row: dict) -> Optional[str]:
    """What is non-finite in an epoch's metrics row, in words, or None. training/return is NaN by design
    in an epoch where no episode ended."""
    for k, v in row.items():
        if k.startswith("health/nonfinite_") and v > 0:
            return f"{int(v)} non-finite {k[len('health/nonfinite_'):].replace('_', ' ')}"
        if isinstance(v, float) and not np.isfinite(v) and k != "training/return":
            return f"non-finite {k} = {v}"
    return None


def eta_text(seconds_left: float) -> str:
    """'ETA 1h02m', 'ETA 4m05s' or 'ETA 12s'."""
    s = int(round(seconds_left))
    if s >= 3600:
        return f"ETA {s // 3600}h{s % 3600 // 60:02d}m"
    return f"ETA {s // 60}m{s % 60:02d}s" if s >= 60 else f"ETA {s}s"


def member_of(tree, i: Optional[int]):
    """Member ``i`` of a stacked population's tree, or the tree itself (``i`` None: a state not stacked)."""
    if i is None:
        return tree
    import jax
    return jax.tree.map(lambda x: x[i], tree)


def epoch_rows(config, e: int, ts, metrics: dict, probe: dict, source, returns, n_members: int, seconds: float,
               wall_time: float) -> list:
    """One metrics row per member after epoch index ``e``; ``returns`` (members x episodes, or None) are
    the evaluation's. A state that is not stacked is member 0."""
    env_steps, grad_steps = np.asarray(ts.env_steps).reshape(-1), np.asarray(ts.grad_steps).reshape(-1)
    rows = []
    for i in range(n_members):
        row = {"epoch": e + 1, "env_steps": int(env_steps[i]), "grad_steps": int(grad_steps[i]),
               "wall_time": wall_time, "steps_per_sec": config.num_envs * config.steps_per_epoch / seconds}
        row.update({k: float(np.asarray(v).reshape(-1)[i]) for k, v in metrics.items()})
        if source == "probe":
            row["eval/env_steps"] = int(np.asarray(probe["probe/env_steps"]).reshape(-1)[i])
        if returns is not None:
            row["eval/return"] = float(returns[i].mean())
            row["eval/return_std"] = float(returns[i].std())
        rows.append(row)
    return rows


def train_epochs(config, members, ts, epoch_fn, evaluate, *, first: int, n_epochs: int, stacked: bool,
                 logs=None, save=None, progress_line=None, progress=print, wall_before: float = 0.0,
                 t_start: Optional[float] = None, checkpoints: str = "", on_epoch=None):
    """Epochs ``first`` .. ``n_epochs - 1`` of a population; returns (state, the last epoch's rows).

    ``members`` are the real members, the first of the state's stacked members (a padded chunk has copies
    after them); ``evaluate(ts, e)`` returns the separate evaluator's returns (members x episodes, or the
    episodes of a state not stacked). ``logs`` (arjax.metrics_log.MetricsLog, one per member, entered here)
    receive the rows. ``save(epoch, ts, rows, reason)`` is called where a checkpoint is due, with reason
    "periodic" (every ``checkpoint_every`` epochs), "last" (epoch ``n_epochs``) or "stop" (a SIGTERM, after
    which Stopped is raised). ``progress_line(e, rows, returns, seconds, mean_epoch_seconds)`` makes the
    epoch's line. ``checkpoints`` names the checkpoint folder in the non-finite and SIGTERM messages."""
    import jax

    from arjax import export
    from arjax.sharding import any_process
    t_start = time.time() if t_start is None else t_start
    windows_seen = int(np.asarray(ts.probe.windows).reshape(-1)[0]) if config.eval_inline else 0
    best = [export.best_return(m.folder) if m.folder else -np.inf for m in members]
    rows = []
    t_loop = time.time()
    with contextlib.ExitStack() as open_logs, sigterm_requests_stop() as stop_requested:
        for log in logs or ():
            open_logs.enter_context(log)
        for e in range(first, n_epochs):
            ts, m, probe, dt = timed_epoch(epoch_fn, ts)
            source, windows_seen = evaluation_due(config, e, n_epochs, probe, windows_seen)
            returns = None
            if source == "probe":
                returns = np.asarray(probe["probe/returns"])
            elif source == "separate":
                returns = np.asarray(evaluate(ts, e))
            if returns is not None and not stacked:
                returns = returns[None]
            rows = epoch_rows(config, e, ts, m, probe, source, returns, len(members), dt,
                              wall_before + time.time() - t_start)
            for member, row, log in zip(members, rows, logs or [None] * len(members)):
                bad = nonfinite_quantity(row)
                if bad:
                    who = f"member {member.label}, " if member.label else ""
                    raise FloatingPointError(f"{who}epoch {e + 1}: {bad}; stopping, the last good checkpoint in "
                                             f"{checkpoints} is kept")
                if log is not None:
                    log.append(row)
            if progress_line is not None:
                progress(progress_line(e, rows, returns, dt, (time.time() - t_loop) / (e + 1 - first)))
            if on_epoch is not None:
                for row in rows:
                    on_epoch(row)
            if source == "separate":  # probes evaluate a snapshot, not the members' current actors
                improved = [i for i, mb in enumerate(members) if mb.folder and returns[i].mean() > best[i]]
                if improved:
                    policies = jax.device_get((ts.actor, ts.obs_stats, ts.adversary))
                for i in improved:
                    best[i] = float(returns[i].mean())
                    actor, stats, adversary = member_of(policies, i if stacked else None)
                    cfg = members[i].config
                    export.export_policy(os.path.join(members[i].folder, export.BEST), actor, stats, cfg, e + 1,
                                         best[i], adversary if cfg.uses_adversary else None)
            # A SIGTERM in the last epoch stops too, once its checkpoint is saved: the caller's next step (an
            # evaluation, the next chunk) would run past the deadline the signal announced.
            stopping = any_process(stop_requested())
            periodic = config.checkpoint_every and (e + 1) % config.checkpoint_every == 0
            reason = "stop" if stopping else "last" if e + 1 == n_epochs else "periodic" if periodic else None
            if reason and save is not None:
                save(e + 1, ts, rows, reason)
                stopping = any_process(stop_requested())  # also one that arrived during the save, now done
            if stopping:
                raise Stopped(f"SIGTERM: stopped after epoch {e + 1}" + (", the last" if e + 1 == n_epochs else "")
                              + (f", checkpointed in {checkpoints}" if save is not None else ""))
    return ts, rows

