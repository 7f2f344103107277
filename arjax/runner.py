"""The thin host loop of one training run, and the ``python -m arjax.train`` command line.

Per epoch the host calls one compiled epoch, then logs a progress line, appends to metrics.jsonl,
evaluates, and checkpoints. Nothing per-step happens here.

A run folder holds: config.json, metrics.jsonl (one line per epoch), checkpoints/ (orbax), curve.png, and the
exported policies policy.npz (latest checkpoint's) and policy_best.npz (best evaluation's; arjax.export).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Optional, Sequence

from arjax import __version__
from arjax.cli import (OneLineErrors, add_config_flags, add_distributed_flags, config_overrides, jax_backend,
                       run_command, start_distributed)
from arjax.config import PRESETS, Config, ConfigError, validate
from arjax.metrics_log import add_tracking_flags, tracking_from_args
from arjax.run_io import read_metrics, truncate_metrics, write_json_atomic
from arjax.loop import eta_text
from arjax.stopping import Stopped

CPU_WARNING = ("warning: no GPU found; MJX physics runs a few thousand env steps/s on 2 CPU cores (Hopper about "
               "2k), so this {env} run uses the CPU-sized preset '{preset}' and learns little (on Hopper a return "
               "of a few hundred); the fast preset on a GPU is what learns")



def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrors(prog="python -m arjax.train", description="Train AR-DDPG (PR/NR-MDP) or DDPG.")
    p.add_argument("--preset", default="auto", choices=["auto"] + sorted(PRESETS),
                   help="starting values: paper (published settings), fast (thousands of envs on a GPU), "
                        "cpu (a CPU-sized fast); auto = fast on a GPU, cpu otherwise")
    p.add_argument("--out", default=None, help="run folder (default runs/<env>-<method>-a<alpha>-s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--devices", type=int, default=None,
                   help="shard envs and replay over this many devices (default: all visible)")
    p.add_argument("--no-buffer-checkpoint", action="store_true",
                   help="leave the replay buffer out of checkpoints (resume refills it)")
    add_tracking_flags(p)
    add_distributed_flags(p)
    add_config_flags(p)
    return p


def config_from_args(args: argparse.Namespace, platform: str) -> tuple[Config, str]:
    preset = args.preset
    if preset == "auto":
        preset = "fast" if platform != "cpu" else "cpu"
    base = PRESETS[preset]
    return validate(base.replace(**config_overrides(args))), preset


def versions() -> dict:
    import importlib.metadata as md
    out = {"arjax": __version__}
    for name in ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def write_run_config(folder: str, config: Config, **extra) -> None:
    """config.json of a run folder: the config, its digest, the package versions and the device."""
    import jax
    write_json_atomic(os.path.join(folder, "config.json"), {
        "config": config.to_dict(), "digest": config.digest(), "versions": versions(),
        "platform": jax.default_backend(), "devices": [str(d) for d in jax.local_devices()], **extra})


def check_devices(config: Config, devices: Optional[int]) -> None:
    """Sharding splits envs and replay rows evenly: refuse sizes the device count does not divide."""
    import jax
    if jax.process_count() > 1 and devices is not None:
        raise ConfigError(f"devices={devices}: under {jax.process_count()} processes a run is sharded over every "
                          "process's devices; leave --devices out")
    n = jax.device_count() if jax.process_count() > 1 else len(jax.local_devices()) if devices is None else devices
    if devices is not None and not 1 <= devices <= len(jax.local_devices()):
        raise ConfigError(f"devices={devices} must be in [1, {len(jax.local_devices())}] (the visible devices)")
    # Inline-evaluation probes ride in the env batch, so they are split over the devices too.
    for name in ("num_envs", "replay_capacity") + (("eval_envs",) if config.eval_inline else ()):
        if n > 1 and getattr(config, name) % n:
            raise ConfigError(f"{name}={getattr(config, name)} must be a multiple of the {n} devices it is "
                              "sharded over (or pass --devices 1)")


# The share of a device's memory limit a single run may plan on (a sweep's is its --memory-fraction).
RUN_MEMORY_FRACTION = 0.9


def check_memory(config: Config, abstract_state, n_devices: int = 1) -> None:
    """ConfigError in one line when the run's state cannot fit one device (arjax.memory); the envs and the
    replay are split over ``n_devices``."""
    from arjax.memory import check_fits, device_memory_budget, state_terms
    terms = state_terms(abstract_state)
    for sharded in ("env", "buffer"):
        terms[sharded] = -(-terms[sharded] // n_devices)
    try:
        check_fits(terms, device_memory_budget(RUN_MEMORY_FRACTION))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def prepare_run_folder(out: str, config: Config, resume: bool) -> None:
    """Refuse to mix runs: an existing folder must hold the same config, and only with --resume. A path that
    is a file, or that cannot be created, is refused in one line too."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"out={out!r} is an existing file, not a folder: choose another --out")
    cfg_path = os.path.join(out, "config.json")
    if os.path.exists(cfg_path):
        with open(cfg_path) as f:
            old = json.load(f)
        if not resume:
            raise ConfigError(f"out={out!r} already holds a run; pass --resume to continue it or choose another --out")
        if old.get("digest") != config.digest():
            raise ConfigError(f"out={out!r} holds a run of another config (digest {old.get('digest')}, "
                              f"this one {config.digest()}); --resume needs the same config")
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"out={out!r} cannot be created ({exc.strerror}): choose another --out")


def run(config: Config, out: str, resume: bool = False, include_buffer: bool = True, progress=print,
        max_epochs: Optional[int] = None, devices: Optional[int] = None, on_epoch=None,
        tracking=None) -> dict:
    """Train ``config`` into run folder ``out``; return the last epoch's metrics. With more than one
    device (all visible ones, or the first ``devices``) the envs and the replay buffer are sharded. The
    folder is locked for the whole run: a second process on it is refused (ConfigError). Under several
    processes (--distributed) every process calls ``run`` alike, the run is sharded over all their devices
    and process 0 locks and writes the folder (arjax.sharding). ``on_epoch(row)``
    is called with each epoch's metrics row once it is written. ``tracking`` (arjax.metrics_log.Tracking)
    also logs the rows to Weights & Biases."""
    from arjax.cli import wait_for_every_process
    from arjax.folder_lock import lock_folder, unlock_folder
    from arjax.sharding import writes_files
    validate(config)
    check_devices(config, devices)
    prepare_run_folder(out, config, resume)  # the file and read-only cases before the lock file is made
    wait_for_every_process(f"arjax-run-checked:{os.path.abspath(out)}")  # before process 0 writes there
    if not writes_files():
        return _train_into(config, out, resume, include_buffer, lambda line: None, max_epochs, devices, on_epoch,
                           tracking)
    from arjax.checkpoint import disk_full_is_one_line
    lock = lock_folder(out)
    try:
        prepare_run_folder(out, config, resume)  # again under the lock: a run that ended meanwhile is kept
        with disk_full_is_one_line(os.path.join(out, "checkpoints")):
            return _train_into(config, out, resume, include_buffer, progress, max_epochs, devices, on_epoch,
                               tracking)
    finally:
        unlock_folder(lock)


def _train_into(config: Config, out: str, resume: bool, include_buffer: bool, progress,
                max_epochs: Optional[int], devices: Optional[int], on_epoch, tracking) -> dict:
    """``run``'s body, with the config checked and the folder locked: a population of one member whose
    state is not stacked (arjax.loop). A process other than process 0 writes only its checkpoint shards."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    from arjax import checkpoint, export
    from arjax.loop import Member, compile_beside, jit_epoch_fn, jit_state_fn, placer, resume_state, train_epochs
    from arjax.metrics_log import MetricsLog, Tracking
    from arjax.plots import plot_curve
    from arjax.sharding import make_mesh, train_state_shardings, writes_files
    from arjax.train import make_trainer

    ckpt_dir = os.path.join(out, "checkpoints")
    metrics_path = os.path.join(out, "metrics.jsonl")
    writer, spread = writes_files(), jax.process_count() > 1
    if writer:
        write_run_config(out, config)

    t_start = time.time()
    trainer = make_trainer(config)
    key = jax.random.PRNGKey(config.seed)
    k_init, k_eval = jax.random.split(key)
    mesh = make_mesh(devices)
    abstract = jax.eval_shape(trainer.init, k_init)  # shapes only: the memory check, shardings and restore
    check_memory(config, abstract, 1 if mesh is None else mesh.devices.size)
    # envs and replay split over the devices, the rest replicated (arjax.sharding)
    shardings = None if mesh is None else train_state_shardings(abstract, mesh)
    replicated = None if mesh is None else NamedSharding(mesh, PartitionSpec())
    init, prefill = jit_state_fn(trainer.init, shardings), jit_state_fn(trainer.prefill, shardings)
    epoch_fn = jit_epoch_fn(trainer.epoch, shardings, replicated)
    # replicated returns: every process reads them
    evaluate = jax.jit(trainer.evaluate, **({} if mesh is None else {"out_shardings": replicated}))

    latest = checkpoint.latest_epoch(ckpt_dir) if resume else None
    resuming = latest is not None

    def start_state():
        if not resuming:
            return jax.block_until_ready(prefill(init(k_init))), 0
        ts, epoch = resume_state(ckpt_dir, abstract, config.digest(), placer(shardings), prefill, config,
                                 progress, shardings=shardings if spread else None)
        return jax.block_until_ready(ts), epoch

    env_s = time.time() - t_start
    if resuming and latest >= config.epochs:
        (ts, start_epoch), epoch_compiled = start_state(), epoch_fn  # nothing left to train: nothing to compile
        beside = ""
    else:
        (ts, start_epoch), epoch_compiled, work_s, compile_s = compile_beside(epoch_fn, abstract, shardings,
                                                                              start_state)
        beside = (f" (env and trainer {env_s:.1f}s, {'resume' if resuming else 'init+prefill'} {work_s:.1f}s "
                  f"with the epoch's {compile_s:.1f}s compile beside it)")
    wall_before, kept_rows = 0.0, None
    if resuming:
        if start_epoch >= config.epochs:
            progress(f"already finished at epoch {start_epoch}: the results are in {out} "
                     f"(metrics.jsonl, curve.png, {export.LATEST}, checkpoints/)")
        if writer:
            wall_before = truncate_metrics(metrics_path, start_epoch)
            kept_rows = read_metrics(metrics_path)
    progress(f"[{config.env} {config.method} alpha={config.alpha} N={config.ratio} {config.exploration}] "
             f"{config.num_envs} envs, {config.epochs} epochs of {config.steps_per_epoch} steps, "
             f"{config.critic_updates:,} critic updates; "
             f"setup {time.time() - t_start:.1f}s on {jax.default_backend()}{beside}"
             + (f", sharded over {mesh.devices.size} devices" if mesh is not None else ""))

    n_epochs = config.epochs if max_epochs is None else min(config.epochs, max_epochs)

    def save(epoch, ts, rows, reason):
        # A state spread over processes is saved as it lies, each process writing its shards; one process's
        # state is fetched first, so that its fingerprint is NumPy's and needs no compile.
        checkpoint.save(ckpt_dir, epoch, ts if spread else jax.device_get(ts), config.digest(), include_buffer)
        if writer:
            actor, obs_stats, adversary = jax.device_get((ts.actor, ts.obs_stats, ts.adversary))
            export.export_policy(os.path.join(out, export.LATEST), actor, obs_stats, config, epoch,
                                 rows[0].get("eval/return"), adversary if config.uses_adversary else None)

    def line(e, rows, returns, seconds, epoch_seconds):
        return _progress_line(rows[0], n_epochs - e - 1, epoch_seconds)

    logs = [MetricsLog(out, config, kept_rows, tracking or Tracking())] if writer else None
    try:
        _, rows = train_epochs(config, [Member("", out if writer else None, config)], ts, epoch_compiled,
                               lambda ts, e: evaluate(ts, jax.random.fold_in(k_eval, e)), first=start_epoch,
                               n_epochs=n_epochs, stacked=False, logs=logs, save=save, progress_line=line,
                               progress=progress, wall_before=wall_before, t_start=t_start, checkpoints=ckpt_dir,
                               on_epoch=on_epoch)
    except Stopped:
        if writer:
            progress(exported_policies(out))
        raise
    if writer:
        plot_curve(read_metrics(metrics_path), os.path.join(out, "curve.png"),
                   title=f"{config.env} {config.method} alpha={config.alpha}")
        progress(exported_policies(out))
    return rows[0] if rows else {}


def exported_policies(out: str) -> str:
    """Which exported policy is which, said where a run stops: a deterministic policy's return can swing by
    thousands between evaluations (Hopper), so the last policy is often not the best."""
    from arjax import export
    said = []
    for name, what in ((export.BEST, "the best evaluation"), (export.LATEST, "the last checkpoint")):
        try:
            meta = export.load_exported(os.path.join(out, name)).meta
        except export.ExportError:
            continue
        value = meta.get("eval_return")
        said.append(f"{os.path.join(out, name)} ({what}, epoch {meta['epoch']}"
                    + (f", return {value:.1f})" if value is not None else ")"))
    return "policies: " + "; ".join(said) if said else "policies: none exported yet"


# Flags that a config's choices make inert: (does the config ignore them, the fields, why).
IGNORED_FIELDS = (
    (lambda c: c.method == "baseline", ("alpha", "ratio", "flipped", "noisy_adversary", "adversary_lr", "off_policy"),
     "--method baseline (DDPG never consults the adversary)"),
    (lambda c: c.backbone == "ddpg", ("policy_delay", "target_noise", "target_noise_clip"), "--backbone ddpg"),
    (lambda c: c.exploration != "ou", ("ou_theta", "ou_sigma", "ou_dt"), "an exploration other than ou"),
    (lambda c: c.exploration != "param", ("param_sigma", "param_desired_sigma", "param_adapt", "param_interval",
                                          "param_adapt_every", "param_groups", "noisy_adversary"),
     "an exploration other than param"),
)


def unused_flag_notes(args, config: Config) -> list:
    """One note per flag the command line set that the config's method, backbone or exploration ignores
    (a value that changes the digest but not the run); alpha 0 under baseline is the one DDPG has anyway."""
    from arjax.cli import config_flag
    notes, named = [], set()
    for ignores, fields, why in IGNORED_FIELDS:
        if not ignores(config):
            continue
        for name in fields:
            value = getattr(args, name, None)
            if value is None or name in named or (name == "alpha" and value == 0):
                continue
            named.add(name)
            shown = f"{value:g}" if isinstance(value, float) else str(value)
            notes.append(f"note: {config_flag(name)} {shown} is unused by {why}")
    return notes


def _progress_line(row: dict, epochs_left: int = 0, epoch_seconds: float = 0.0) -> str:
    """The epoch's line; the ETA is the epochs left times the mean epoch time so far (evaluations
    and checkpoints included)."""
    ev = f" eval {row['eval/return']:8.1f}" if "eval/return" in row else ""
    tr = row.get("training/return", float("nan"))
    eta = f" | {eta_text(epochs_left * epoch_seconds)}" if epochs_left else ""
    return (f"epoch {row['epoch']:5d} | {row['env_steps']:>11,d} steps | {row['steps_per_sec']:>10,.0f} steps/s | "
            f"train {tr:8.1f}{ev} | critic {row['training/critic_loss']:.3g} | t {row['wall_time']:.0f}s{eta}")


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    hint = "; run the same command again" if args.resume else "; continue with the same command plus --resume"
    return run_command(lambda: _main(args), hint)


def _main(args: argparse.Namespace) -> int:
    try:
        tracking = tracking_from_args(args)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    start_distributed(args)  # before anything asks JAX for a backend
    platform = jax_backend()  # no compile: only asks which backend is present
    preset_name = args.preset if args.preset != "auto" else ("fast" if platform != "cpu" else "cpu")
    for note in unused_flag_notes(args, PRESETS[preset_name].replace(**config_overrides(args))):
        print(note, file=sys.stderr)  # before validation, which may refuse another field
    config, preset = config_from_args(args, platform)
    if platform == "cpu" and args.preset == "auto":
        print(CPU_WARNING.format(env=config.env, preset=preset), file=sys.stderr)
    out = args.out or os.path.join("runs", f"{config.env}-{config.method}-a{config.alpha}-s{config.seed}")
    run(config, out, resume=args.resume, include_buffer=not args.no_buffer_checkpoint, devices=args.devices,
        tracking=tracking)
    return 0
