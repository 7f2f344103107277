"""Sweeps over alpha and seeds as one vmapped program: ``python -m arjax.sweep``.

    python -m arjax.sweep --env hopper --method pr --alphas 0.01,0.1,0.2 --seeds 5 [--ratios 2,5,10,20]
        [--exploration param] [--steps 2e7] [--preset fast] [--out runs/sweep-NAME]

Which axes are vmapped, and why:
- alpha, the seed, the learning rates and the ratio N are traced data (alpha, the learning rates and
  N live in the TrainState, the seed in its key), so every (N, alpha, seed, learning rates) member
  trains inside one ``vmap`` of the epoch function: one compile for the population. ``--actor-lrs`` and
  ``--critic-lrs`` span a grid of learning rates (the adversary learns at the actor's rate, as in the
  paper's settings). With several ratios the update scan runs the largest N and a member of smaller N
  skips the rest (``arjax.train``): every member pays for the largest N's chain of updates, and in
  exchange the ratios share one compile and run side by side instead of one after another.
- the command line takes one method and one exploration. ``train_population``'s ``criteria`` makes them
  an axis too, for PR and NR: each member's state says which it is (``make_trainer``'s
  ``criterion_varies`` and ``exploration_varies``), and every member computes the branches of all of
  them, keeping its own. The experiments use it for the alpha ablation's PR and NR and for the study of
  exploration (``experiments.common.fuse_criteria``). DDPG's update round is other code: its own program.

Memory is planned: the population is split into as few equal chunks as fit in the device's memory
(the last chunk is padded with copies of its last member, whose results are dropped), and the plan is
printed. Each member gets its own folder laid out like a single run (config.json, metrics.jsonl,
checkpoints/), and the sweep writes the alpha-ablation figure and, unless ``--no-eval``, the
mass-robustness grid over all members. ``--resume`` continues a killed sweep from the population
checkpoints under ``<out>/population/``; with several devices each chunk's members are split over them.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from typing import List, Optional, Sequence

import numpy as np

from arjax.cli import (OneLineErrors, add_config_flags, add_distributed_flags, config_overrides, jax_backend,
                       run_command, start_distributed)
from arjax.metrics_log import add_tracking_flags, tracking_from_args
from arjax.sweep_processes import die_with_parent
from arjax.config import EXPLORATIONS, PRESETS, Config, ConfigError, validate
from arjax.memory import MEMORY_FRACTION


def parse_floats(text: str, name: str) -> List[float]:
    """A comma-separated list of distinct finite numbers; an empty element (``0.1,,0.2``) or a repeated
    value is refused, since each value names a member and two members would share a folder."""
    parts = [x.strip() for x in text.split(",")]
    if parts == [""]:
        raise ConfigError(f"{name}={text!r} is empty: {name} must list at least one value")
    if "" in parts:
        raise ConfigError(f"{name}={text!r} has an empty element: {name} must be a comma-separated list of numbers")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise ConfigError(f"{name}={text!r} is malformed: {name} must be a comma-separated list of numbers")
    bad = [x for x, v in zip(parts, values) if not np.isfinite(v)]
    if bad:
        raise ConfigError(f"{name}={text!r} contains {bad[0]!r}: every value must be finite")
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise ConfigError(f"{name}={text!r} repeats {repeated[0]:g}: every value must be distinct")
    return values


def parse_shard(text: Optional[str]) -> Optional[tuple]:
    """``"I/N"`` as (I, N) with 0 <= I < N, or None."""
    if text is None:
        return None
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ConfigError(f"shard={text!r} must be I/N, e.g. 0/4") from None
    if not 0 <= i < n:
        raise ConfigError(f"shard={text!r} needs 0 <= I < N (shards count from 0)")
    return i, n


def shard_slice(items: list, shard: Optional[tuple]) -> list:
    """The ``shard`` = (i, n)-th of n contiguous slices of ``items``, as equal as they can be."""
    if shard is None:
        return items
    i, n = shard
    bounds = [len(items) * k // n for k in range(n + 1)]
    return items[bounds[i]:bounds[i + 1]]


# The sweep's own axes: every other Config field is a flag as in `python -m arjax.train` (arjax.cli).
SWEEP_AXES = ("alpha", "seed", "ratio", "actor_lr", "adversary_lr", "critic_lr")


DEFAULT_SEEDS = 5


def parse_args(argv):
    p = OneLineErrors(prog="python -m arjax.sweep", description="Train a population over alpha x seed.")
    g = p.add_argument_group("the sweep's axes, all members of one program")
    g.add_argument("--alphas", default="0.01,0.1,0.2")
    g.add_argument("--seeds", type=int, default=None, help=f"seeds 0 .. n-1 (default {DEFAULT_SEEDS})")
    g.add_argument("--ratios", default=None, help="N values, all in the same program (default: the preset's)")
    g.add_argument("--actor-lrs", default=None,
                   help="actor (and adversary) learning rates, a grid axis inside the one program "
                        "(default: the preset's)")
    g.add_argument("--critic-lrs", default=None,
                   help="critic learning rates, a grid axis inside the one program (default: the preset's)")
    p.add_argument("--preset", default="auto", choices=["auto"] + sorted(PRESETS))
    p.add_argument("--out", default=None,
                   help="the sweep's folder (default runs/sweep-<env>-<method>-a<alphas>-<n>seeds, and each "
                        "other axis given, e.g. runs/sweep-hopper-pr-a0.01_0.1_0.2-5seeds); --merge needs it")
    p.add_argument("--resume", action="store_true", help="continue a killed sweep from its population checkpoints")
    p.add_argument("--no-buffer-checkpoint", action="store_true",
                   help="leave the replay buffers out of the checkpoints (a sixth of the size for the fast "
                        "preset); a resume refills them with random-action steps and says so")
    p.add_argument("--eval-episodes", type=int, default=None, help="episodes per mass-grid point (default 100)")
    p.add_argument("--no-eval", action="store_true", help="skip the mass-robustness grid at the end")
    p.add_argument("--memory-fraction", type=float, default=MEMORY_FRACTION,
                   help="share of device memory a chunk may plan on")
    p.add_argument("--shard", default=None, metavar="I/N",
                   help="train only the I-th of N equal slices of the members (0-based), into the same --out: "
                        "one task of a job array; --merge then summarises the sweep")
    p.add_argument("--plan", action="store_true",
                   help="print the plan (members, chunks, critic updates, memory per member) and stop, before "
                        "anything is compiled or written")
    p.add_argument("--merge", action="store_true",
                   help="no training: the summary, figures and mass grid of a sweep whose shards have all "
                        "finished (needs only --out, and --no-eval or --eval-episodes)")
    add_tracking_flags(p)
    add_distributed_flags(p)
    add_config_flags(p, skip=SWEEP_AXES)  # every member's config
    return p.parse_args(argv)


def default_out(args) -> str:
    """The folder a sweep gets without --out, named by its env, method and axes so that a different sweep
    gets a different folder (the same command line always gets the same one: a resume, every shard)."""
    def values(text, name):
        return "_".join(exact_number(v) for v in parse_floats(text, name))
    parts = [f"sweep-{args.env or Config.env}-{args.method or Config.method}", "a" + values(args.alphas, "alphas"),
             f"{DEFAULT_SEEDS if args.seeds is None else args.seeds}seeds"]
    for flag, prefix in (("ratios", "n"), ("actor_lrs", "actor-lr"), ("critic_lrs", "critic-lr")):
        if getattr(args, flag):
            parts.append(prefix + values(getattr(args, flag), flag.replace("_", "-")))
    return os.path.join("runs", "-".join(parts))


def learning_rate_grid(args, base) -> List[tuple]:
    """(actor, adversary, critic) learning rates of every grid point; the adversary follows the actor
    where --actor-lrs is given."""
    actor = parse_floats(args.actor_lrs, "actor-lrs") if args.actor_lrs else None
    critic = parse_floats(args.critic_lrs, "critic-lrs") if args.critic_lrs else [base.critic_lr]
    for name, values in (("actor-lrs", actor or []), ("critic-lrs", critic)):
        if any(not v > 0 for v in values):
            raise ConfigError(f"{name} contains {min(values)!r}: every learning rate must be > 0")
    pairs = [(a, a) for a in actor] if actor else [(base.actor_lr, base.adversary_lr)]
    return [(a, adv, c) for a, adv in pairs for c in critic]


def build_configs(args, platform: str):
    """Validate every input before anything is compiled. Returns (member configs per ratio, alphas, seeds,
    learning-rate grid)."""
    alphas = parse_floats(args.alphas, "alphas")
    for a in alphas:
        if not 0.0 <= a <= 1.0:
            raise ConfigError(f"alphas contains {a!r}: every alpha must be in [0, 1]")
    if args.seeds is None:  # a default that multiplies the job's length is said out loud
        print(f"note: --seeds not given: {DEFAULT_SEEDS} seeds per alpha", file=sys.stderr)
        args.seeds = DEFAULT_SEEDS
    if args.seeds < 1:
        raise ConfigError(f"seeds={args.seeds!r}: seeds must be >= 1")
    preset = args.preset if args.preset != "auto" else ("fast" if platform != "cpu" else "cpu")
    changes = config_overrides(args)
    if "num_envs" in changes and "param_groups" not in changes:  # fewer envs than the preset's noise groups
        changes["param_groups"] = min(PRESETS[preset].param_groups, changes["num_envs"])
    base = PRESETS[preset].replace(**changes)
    ratios = [int(r) for r in parse_floats(args.ratios, "ratios")] if args.ratios else [base.ratio]
    if any(r < 1 for r in ratios):
        raise ConfigError(f"ratios={args.ratios!r}: every ratio must be an integer >= 1")
    validate(base)
    return ({r: validate(base.replace(ratio=r)) for r in ratios}, alphas, list(range(args.seeds)),
            learning_rate_grid(args, base))


def prepare_sweep_folder(out: str, configs: dict, alphas, seeds, resume: bool, learning_rates=None,
                         shard: Optional[tuple] = None, mass_ranges=None, criteria=None) -> None:
    """sweep.json names the sweep; a folder holding another sweep, or any sweep without --resume, is refused.
    A shard accepts the same sweep written by another shard (its own member folders are checked apart)."""
    from arjax.run_io import write_json_atomic
    spec = {"alphas": [float(a) for a in alphas], "seeds": list(seeds),
            "configs": {str(r): c.digest() for r, c in configs.items()}}
    if learning_rates is not None:
        spec["learning_rates"] = [list(map(float, lr)) for lr in learning_rates]
    if mass_ranges is not None:
        spec["mass_ranges"] = [None if m is None else list(map(float, m)) for m in mass_ranges]
    if criteria is not None:
        spec["criteria"] = [list(x) for x in criteria]
    path = os.path.join(out, "sweep.json")
    if os.path.exists(path):
        with open(path) as f:
            old = json.load(f)
        same = {k: old.get(k) for k in spec} == spec
        if not resume and not (shard is not None and same):
            raise ConfigError(f"out={out!r} already holds a sweep; pass --resume to continue it or choose another --out")
        if not same:
            raise ConfigError(f"out={out!r} holds a different sweep (alphas, seeds or config); --resume needs the same one")
    os.makedirs(out, exist_ok=True)
    write_json_atomic(path, spec)


def plan_chunks(n_members: int, member_bytes: int, budget: Optional[int]) -> int:
    """Members per chunk: all of them if they fit, else as many as fit (at least one)."""
    if budget is None or member_bytes * n_members <= budget:
        return n_members
    per_chunk = max(1, budget // max(member_bytes, 1))
    n_chunks = -(-n_members // per_chunk)
    return -(-n_members // n_chunks)  # equal chunks


def exact_number(x: float) -> str:
    """``x`` printed short (``%g``) where that reads back as x, else in full: distinct values that ``%g``
    prints alike (0.1 and 0.1000001) get distinct member folders."""
    short = f"{x:g}"
    return short if float(short) == x else repr(float(x))


def member_name(alpha: float, seed: int, ratio: int, several_ratios: bool, lrs=None, mass_range=None,
                criterion=None) -> str:
    """``lrs`` (actor, adversary, critic) only where the sweep spans several learning rates, ``mass_range``
    only where it spans several mass ranges (a member without one has none in its name), ``criterion``
    (method, exploration) only where it spans several."""
    return (f"a{exact_number(alpha)}-s{seed}" + (f"-N{ratio}" if several_ratios else "")
            + (f"-lr{exact_number(lrs[0])}-{exact_number(lrs[2])}" if lrs is not None else "")
            + (f"-U{exact_number(mass_range[0])}-{exact_number(mass_range[1])}" if mass_range is not None else "")
            + (f"-{criterion[0]}-{criterion[1]}" if criterion is not None else ""))


def member_list(ratios, grid, alphas, seeds, mass_ranges=(None,), criteria=(None,)) -> list:
    """Every (alpha, seed, learning rates, N, mass range, (method, exploration)) member of a sweep, in the
    order its chunks and shards take them."""
    return [(a, s, lr, n, m, x) for x in criteria for m in mass_ranges for n in ratios for lr in grid
            for a in alphas for s in seeds]


def member_finished(folder: str, epochs: int, digest: Optional[str] = None) -> bool:
    """Whether a member has trained its final epoch: its own checkpoints hold it, or, given its config's
    ``digest``, its exported final policy and the metrics of every epoch do. The second is what a member
    trained on another machine brings back without its checkpoints, and what a kill between the final
    writes leaves (the exports are written first)."""
    from arjax import checkpoint, export
    from arjax.run_io import read_metrics
    if checkpoint.latest_epoch(os.path.join(folder, "checkpoints")) == epochs:
        return True
    if digest is None:
        return False
    try:
        meta = export.load_exported(os.path.join(folder, export.LATEST)).meta
    except export.ExportError:
        return False
    metrics = os.path.join(folder, "metrics.jsonl")
    rows = read_metrics(metrics) if os.path.isfile(metrics) else []
    return meta["epoch"] == epochs and meta["digest"] == digest and bool(rows) and rows[-1]["epoch"] == epochs


def population_digest(config, members, several_mass_ranges: bool = False, several_criteria: bool = False) -> str:
    """Names one chunk's population: the program's config (alpha, seed and learning rates aside; its
    ratio the largest N) and its (alpha, seed, learning rates, N) list, with each member's mass range
    and (method, exploration) where they differ."""
    import hashlib
    text = json.dumps({"config": config.digest(),
                       "members": [[float(a), int(s)] + [float(v) for v in lr] + [int(n)]
                                   + ([None if m is None else list(map(float, m))] if several_mass_ranges else [])
                                   + ([list(x)] if several_criteria else [])
                                   for a, s, lr, n, m, x in members]})
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def population_trainer(config, members_per_device: int, ratio_varies: bool = False, mass_range_varies: bool = False,
                       criterion_varies: bool = False, exploration_varies: bool = False):
    """The trainer for ``members_per_device`` members vmapped on one device. The vmap multiplies the env
    batch that jaxlib's CPU LAPACK sees, so on a CPU backend the envs step in chunks sized for all the
    members at once (``envs.cpu_env_batch_limit``); other backends step as before."""
    from arjax.envs import make_vec_env
    from arjax.train import make_trainer
    c = config
    env = make_vec_env(c.env, c.resolved_backend, c.episode_length, c.ls_iterations, c.mass_range,
                       parallel_copies=members_per_device)
    return make_trainer(c, env, ratio_varies=ratio_varies, mass_range_varies=mass_range_varies,
                        criterion_varies=criterion_varies, exploration_varies=exploration_varies)


def train_population(config, alphas, seeds, out, progress=print, memory_fraction=MEMORY_FRACTION, trace_counter=None,
                     resume=False, max_epochs=None, devices=None, include_buffer=True, learning_rates=None,
                     ratios=None, tracking=None, shard=None, plan_only=False, mass_ranges=None, criteria=None):
    """Train every (alpha, seed) member of one config as vmapped programs. Returns member folders with
    their configs, keyed by (alpha, seed), extended by the (actor, adversary, critic) learning rates where
    ``learning_rates`` lists several such triples, by N where ``ratios`` lists several, and by the mass
    range (None: no domain randomisation) where ``mass_ranges`` lists several, and by the (method,
    exploration) pair where ``criteria`` lists several, of PR and NR (grid axes of the same program; the
    config's own mass range, method and exploration are then not used).

    Every ``checkpoint_every`` epochs the whole chunk's stacked state is saved under
    ``out/population/`` (removed once the members' own final checkpoints are written); with ``resume`` a
    chunk continues from its latest such checkpoint, a chunk whose members all finished (``member_finished``:
    final checkpoints, or final exports with their metrics) is skipped, and the result is bit-identical to an
    uninterrupted sweep. Without ``include_buffer`` the checkpoints leave the replay buffers out and a resume
    refills them as a single run's does (no longer bit-identical). ``max_epochs`` stops early (tests).
    ``tracking`` (arjax.metrics_log.Tracking) also logs every member to Weights & Biases, one W&B run per
    member grouped by the sweep folder. ``shard`` (i, n) trains only the i-th of n slices of the members
    (``shard_slice``), its population checkpoints apart from the other shards'. ``plan_only`` prints the plan
    (members, chunks, updates, memory) and returns {} before anything is compiled or written.
    """
    import jax
    import jax.numpy as jnp

    from arjax import checkpoint, export
    from arjax.memory import check_fits, device_memory_budget, state_terms
    from arjax.metrics_log import MetricsLog, Tracking
    from arjax.plots import plot_curve
    from arjax.run_io import read_metrics, truncate_metrics
    from arjax.loop import (Member, compile_beside, eta_text, jit_epoch_fn, jit_state_fn, placer, resume_state,
                            train_epochs)
    from arjax.runner import write_run_config
    from arjax.sharding import make_mesh, population_shardings
    from arjax.train import NO_MASS_RANGE, make_trainer

    ratios = sorted({int(n) for n in ratios}) if ratios else [config.ratio]
    several_ratios = len(ratios) > 1
    ranges = list(dict.fromkeys(None if m is None else tuple(map(float, m)) for m in mass_ranges)) if mass_ranges \
        else [config.mass_range]
    several_ranges = len(ranges) > 1
    crits = list(dict.fromkeys(tuple(x) for x in criteria)) if criteria else [(config.method, config.exploration)]
    several_criteria = len(crits) > 1
    if several_criteria and any(m not in ("pr", "nr") for m, _ in crits):
        raise ConfigError(f"criteria={crits!r}: one program trains PR and NR members together, not DDPG")
    varies = dict(criterion_varies=len({m for m, _ in crits}) > 1, exploration_varies=len({x for _, x in crits}) > 1)
    # the program's update scan: the largest N; where the members randomise differently, each state carries its own
    config = config.replace(ratio=ratios[-1], mass_range=None if several_ranges else config.mass_range,
                            method=crits[0][0], exploration=crits[0][1])
    trainer = make_trainer(config, ratio_varies=several_ratios, mass_range_varies=several_ranges, **varies)
    grid = learning_rates or [(config.actor_lr, config.adversary_lr, config.critic_lr)]
    several_lrs = len(grid) > 1
    members = shard_slice(member_list(ratios, [tuple(lr) for lr in grid], alphas, seeds, ranges, crits), shard)
    if not members:
        progress(f"[sweep] shard {shard[0]}/{shard[1]} has no members: there are fewer members than shards")
        return {}
    key_of = lambda a, s, lr, n, m, x: ((a, s) + ((lr,) if several_lrs else ()) + ((n,) if several_ratios else ())
                                        + ((m,) if several_ranges else ()) + ((x,) if several_criteria else ()))
    name_of = lambda a, s, lr, n, m, x: member_name(a, s, n, several_ratios, lr if several_lrs else None,
                                                    m if several_ranges else None, x if several_criteria else None)
    member_config = lambda a, s, lr, n, m, x: config.replace(
        alpha=float(a), seed=int(s), actor_lr=float(lr[0]), adversary_lr=float(lr[1]), critic_lr=float(lr[2]),
        ratio=int(n), mass_range=m, method=x[0], exploration=x[1])
    tag = "baseline" if config.method == "baseline" else "N=" + ",".join(map(str, ratios))  # DDPG has no N
    if several_criteria:
        tag += " " + ",".join(f"{m}/{x}" for m, x in crits)
    member_terms = state_terms(jax.eval_shape(trainer.init, jax.random.PRNGKey(0)))
    member_bytes = sum(member_terms.values())
    mesh = make_mesh(devices)
    n_dev = 1 if mesh is None else mesh.devices.size
    budget = device_memory_budget(memory_fraction)
    try:  # chunks of one member at least: refuse one that cannot fit, before anything is allocated
        check_fits(member_terms, budget, "one sweep member")
    except ValueError as exc:
        raise ConfigError(f"{exc} (--memory-fraction {memory_fraction:g} sets the share planned on)") from None
    per_chunk = plan_chunks(len(members), member_bytes, None if budget is None else budget * n_dev)
    per_chunk = -(-per_chunk // n_dev) * n_dev  # whole members per device
    n_chunks = -(-len(members) // per_chunk)
    if per_chunk // n_dev > 1:
        trainer = population_trainer(config, per_chunk // n_dev, several_ratios, several_ranges, **varies)
    progress(f"[sweep {tag}] {len(members)} members ({len(alphas)} alphas x {len(seeds)} seeds"
             + (f" x {len(grid)} learning-rate triples" if several_lrs else "")
             + (f" x {len(ratios)} ratios, one program scanning N={ratios[-1]}" if several_ratios else "")
             + (f" x {len(ranges)} mass ranges" if several_ranges else "")
             + (f" x {len(crits)} criteria" if several_criteria else "") + "), "
             f"{config.epochs} epochs ({config.epochs * config.steps_per_epoch * config.num_envs:,} env steps), "
             f"{'/'.join(f'{config.replace(ratio=r).critic_updates:,}' for r in ratios)} critic updates and "
             f"{member_bytes / 2**20:.0f} MiB each: {n_chunks} chunk(s) of {per_chunk}"
             + (f", split over {n_dev} devices" if n_dev > 1 else "")
             + ("" if plan_only else "; each epoch's line ends with the time left for the whole sweep"))
    if plan_only:
        return {}

    def counted(fn):
        def wrapped(*args):
            if trace_counter is not None:
                trace_counter[fn.__name__] = trace_counter.get(fn.__name__, 0) + 1
            return fn(*args)
        wrapped.__name__ = fn.__name__
        return wrapped

    def keys_of(seed):
        # The same derivation as a single run (runner.run), so members match runs alone.
        return jax.random.split(jax.random.PRNGKey(seed))

    @counted
    def start(k_init, alpha, lrs, n, mass_range, pr, exploration_index):
        return trainer.prefill(trainer.init(k_init, alpha, tuple(lrs), n, mass_range, pr, exploration_index))

    @counted
    def epoch(ts):
        return trainer.epoch(ts)

    shardings = metric_shardings = None
    if mesh is not None:  # each chunk's members split over the devices (arjax.sharding)
        shape = jax.eval_shape(jax.vmap(start), jnp.zeros((per_chunk, 2), jnp.uint32), jnp.zeros(per_chunk),
                               jnp.zeros((per_chunk, 3)), jnp.zeros(per_chunk, jnp.int32), jnp.zeros((per_chunk, 2)),
                               jnp.zeros(per_chunk, bool), jnp.zeros(per_chunk, jnp.int32))
        shardings = population_shardings(shape, mesh)
        metric_shardings = population_shardings(jax.eval_shape(jax.vmap(epoch), shape)[1], mesh)
    start_v = jit_state_fn(jax.vmap(start), shardings)
    epoch_v = jit_epoch_fn(jax.vmap(epoch), shardings, metric_shardings)
    refill_v = jit_state_fn(jax.vmap(trainer.prefill), shardings, donate=True)
    evaluate_v = jax.jit(trainer.evaluate_members)
    n_epochs = config.epochs if max_epochs is None else min(config.epochs, max_epochs)
    folders = {}
    epoch_compiled = None
    for chunk in range(n_chunks):
        part = members[chunk * per_chunk:(chunk + 1) * per_chunk]
        real = len(part)
        part = part + [part[-1]] * (per_chunk - real)  # equal chunk shapes: one compile for all chunks
        k_inits = jnp.stack([keys_of(m[1])[0] for m in part])
        k_evals = jnp.stack([keys_of(m[1])[1] for m in part])
        alphas_arr = jnp.asarray([m[0] for m in part], jnp.float32)
        lrs_arr = jnp.asarray([m[2] for m in part], jnp.float32)
        ratios_arr = jnp.asarray([m[3] for m in part], jnp.int32)
        ranges_arr = jnp.asarray([NO_MASS_RANGE if m[4] is None else m[4] for m in part], jnp.float32)
        pr_arr = jnp.asarray([m[5][0] == "pr" for m in part], bool)
        explorations_arr = jnp.asarray([EXPLORATIONS.index(m[5][1]) for m in part], jnp.int32)
        inputs = (k_inits, alphas_arr, lrs_arr, ratios_arr, ranges_arr, pr_arr, explorations_arr)
        pop_dir = os.path.join(out, "population", (f"shard{shard[0]}-of-{shard[1]}-" if shard else "")
                               + f"N{'-'.join(map(str, ratios))}-chunk{chunk}")
        pop_digest = population_digest(config, part, several_ranges, several_criteria)
        finished = resume and all(member_finished(os.path.join(out, name_of(*m)), config.epochs,
                                                  member_config(*m).digest()) for m in part[:real])
        done = checkpoint.latest_epoch(pop_dir) if resume else None
        wall_before = 0.0  # the members of a chunk share one clock
        kept_rows = {}
        for a, s, lr, n, mr, x in part[:real]:
            folder = os.path.join(out, name_of(a, s, lr, n, mr, x))
            if not resume and os.path.exists(os.path.join(folder, "config.json")):
                raise ConfigError(f"member folder {folder!r} already holds a run; pass --resume to continue it")
            os.makedirs(folder, exist_ok=True)
            member_cfg = member_config(a, s, lr, n, mr, x)
            write_run_config(folder, member_cfg, sweep={"alphas": alphas, "seeds": seeds}
                             | ({"learning_rates": [list(g) for g in grid]} if several_lrs else {})
                             | ({"ratios": ratios} if several_ratios else {})
                             | ({"mass_ranges": ranges} if several_ranges else {})
                             | ({"criteria": [list(c) for c in crits]} if several_criteria else {}))
            folders[key_of(a, s, lr, n, mr, x)] = (folder, member_cfg)
            if finished:
                continue
            metrics = os.path.join(folder, "metrics.jsonl")
            if done is not None:
                wall_before = truncate_metrics(metrics, done)
                kept_rows[(a, s, lr, n, mr, x)] = read_metrics(metrics)
        if finished:
            progress(f"[sweep {tag}] chunk {chunk} already finished: skipped")
            shutil.rmtree(pop_dir, ignore_errors=True)  # left by a kill after the members' final writes
            continue
        t_start = time.time()
        abstract = jax.eval_shape(start_v, *inputs)

        def start_state():
            if done is None:
                return jax.block_until_ready(start_v(*inputs)), 0
            return resume_state(pop_dir, abstract, pop_digest, placer(shardings), refill_v, config, progress,
                                f"[sweep {tag}] chunk {chunk} ", stacked=True)

        if epoch_compiled is None:  # every chunk has the same shapes: the first compiles for all
            (ts, first), epoch_compiled, _, _ = compile_beside(epoch_v, abstract, shardings, start_state)
        else:
            ts, first = start_state()
        group = (tracking or Tracking())._replace(group=os.path.basename(os.path.normpath(out)))
        chunk_members = [Member(name_of(*m), *folders[key_of(*m)]) for m in part[:real]]
        logs = [MetricsLog(mb.folder, mb.config, kept_rows.get(m), group if group.project else Tracking())
                for mb, m in zip(chunk_members, part[:real])]

        def save(epoch, ts, rows, reason):
            # Called inside train_epochs, so a SIGTERM during the final writes waits for them (arjax.stopping).
            host = jax.device_get(ts)
            if epoch < config.epochs:
                checkpoint.save(pop_dir, epoch, host, pop_digest, include_buffer)
            else:
                save_members(host)

        def save_members(host):
            """The final state, into each member's own checkpoints: the exported policies first (small), so
            that a kill during the checkpoints' writes still leaves every member's policy to evaluate."""
            # each as its config trained alone: the config's mass range, method and exploration
            members_now = [(m, *folders[key_of(*m)], jax.tree.map(lambda x: x[i], host)._replace(
                mass_range=None, pr=None, exploration=None)) for i, m in enumerate(part[:real])]
            for _, folder, member_cfg, member in members_now:
                export.export_policy(os.path.join(folder, export.LATEST), member.actor, member.obs_stats, member_cfg,
                                     config.epochs, adversary=member.adversary if config.uses_adversary else None)
            t_writes = time.time()
            for (a, s, lr, n, _, _), folder, member_cfg, member in members_now:
                checkpoint.save(os.path.join(folder, "checkpoints"), config.epochs, member, member_cfg.digest(),
                                include_buffer)
                plot_curve(read_metrics(os.path.join(folder, "metrics.jsonl")), os.path.join(folder, "curve.png"),
                           title=f"{config.env} {member_cfg.method} alpha={a} seed={s} N={n}"
                                 + (f" lr={lr[0]:g}/{lr[2]:g}" if several_lrs else ""))
            progress(f"[sweep {tag}] chunk {chunk}: {real} members' final checkpoints written in "
                     f"{time.time() - t_writes:.1f}s" + (" (with their replay buffers)" if include_buffer else ""))
            shutil.rmtree(pop_dir, ignore_errors=True)  # the member checkpoints now hold the final state
            population = os.path.dirname(pop_dir)
            if os.path.isdir(population) and not os.listdir(population):  # nor an empty folder once all are done
                os.rmdir(population)

        def line(e, rows, returns, seconds, epoch_seconds):
            text = (f"epoch {e + 1:5d} | population "
                    f"{per_chunk * config.num_envs * config.steps_per_epoch / seconds:>12,.0f} env steps/s")
            epochs_left = (n_epochs - e - 1) + (n_chunks - chunk - 1) * n_epochs
            if epochs_left:
                text += f" | chunk {chunk + 1}/{n_chunks} {eta_text(epochs_left * epoch_seconds)}"
            if returns is not None:
                means = returns[:real].mean(axis=1)
                text += f" | eval best {means.max():8.1f} median {np.median(means):8.1f}"
            return text

        with checkpoint.disk_full_is_one_line(pop_dir):
            ts, _ = train_epochs(config, chunk_members, ts, epoch_compiled,
                                 lambda ts, e: evaluate_v(ts, jax.vmap(jax.random.fold_in, (0, None))(k_evals, e)),
                                 first=first, n_epochs=n_epochs, stacked=True, logs=logs, save=save,
                                 progress_line=line, progress=progress, wall_before=wall_before, t_start=t_start,
                                 checkpoints=pop_dir)
    return folders


def members_by_ratio(folders):
    """``train_population``'s members (of one mass range) regrouped per N, each group keyed as a population of
    that N alone."""
    several_ratios = len({cfg.ratio for _, cfg in folders.values()}) > 1
    groups = {}
    for key, (folder, cfg) in folders.items():  # N is the last element of a key where there are several
        groups.setdefault(cfg.ratio, {})[key[:-1] if several_ratios else key] = (folder, cfg)
    return groups


def main(argv: Optional[Sequence[str]] = None) -> int:
    die_with_parent()  # a trainer that a distributed sweep's process started ends with that process
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    return run_command(lambda: _main(args, argv), "; continue with --resume")


def _main(args, argv=()) -> int:
    from arjax.folder_lock import LOCK_NAME, lock_folder, unlock_folder
    if args.out is None:
        if args.merge:
            raise ConfigError("--merge needs --out: the folder of the sweep whose shards have finished")
        args.out = default_out(args)
        print(f"note: --out not given: the sweep's folder is {args.out}", file=sys.stderr)
        argv = list(argv) + ["--out", args.out]  # the processes a distributed sweep starts get it, not re-derive it
    if args.merge:
        lock = lock_folder(args.out)
        try:
            return report(merged_members(args.out), args)
        finally:
            unlock_folder(lock)
    try:
        tracking = tracking_from_args(args)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    shard = parse_shard(args.shard)
    if args.distributed and shard is not None:
        raise ConfigError("--shard and --distributed both split the members: pass one of them")
    process, processes = start_distributed(args)  # before anything asks JAX for a backend
    if processes > 1:  # each process trains its slice; process 0 merges once all have finished
        from arjax.sweep_processes import distributed_sweep
        return distributed_sweep(args, argv, (process, processes))
    configs, alphas, seeds, learning_rates = build_configs(args, jax_backend())
    if args.plan:
        train_population(next(iter(configs.values())), alphas, seeds, args.out,
                         memory_fraction=args.memory_fraction, learning_rates=learning_rates, ratios=list(configs),
                         shard=shard, plan_only=True)
        print(f"--plan: nothing was trained or written; the same command without --plan starts it in {args.out}")
        return 0
    # before sweep.json is written: one sweep per folder at a time, or one process per shard of it
    lock = lock_folder(args.out, name=LOCK_NAME + (f"-shard{shard[0]}-of-{shard[1]}" if shard else ""))
    try:
        return _sweep_into(args, configs, alphas, seeds, learning_rates, tracking, shard)
    finally:
        unlock_folder(lock)


def _sweep_into(args, configs, alphas, seeds, learning_rates, tracking, shard=None) -> int:
    """``main``'s body, with the sweep folder (or this shard's part of it) locked."""
    prepare_sweep_folder(args.out, configs, alphas, seeds, args.resume,
                         learning_rates if len(learning_rates) > 1 else None, shard)
    folders = train_population(next(iter(configs.values())), alphas, seeds, args.out,
                               memory_fraction=args.memory_fraction, resume=args.resume,
                               include_buffer=not args.no_buffer_checkpoint, learning_rates=learning_rates,
                               ratios=list(configs), tracking=tracking, shard=shard)
    if shard is not None:
        print(f"shard {shard[0]}/{shard[1]}: {len(folders)} member(s) trained in {args.out}; once every shard "
              f"has finished, `python -m arjax.sweep --merge --out {args.out}` writes the summary")
        return 0
    return report(members_by_ratio(folders), args)


def merged_members(out: str) -> dict:
    """The members of the sweep in ``out``, grouped per N as ``members_by_ratio`` groups them, read back from
    their run folders; ConfigError in one line naming a member that is missing or has not finished."""
    from arjax.run_io import read_config
    path = os.path.join(out, "sweep.json")
    if not os.path.exists(path):
        raise ConfigError(f"out={out!r} holds no sweep (no sweep.json) to merge")
    with open(path) as f:
        spec = json.load(f)
    if spec.get("mass_ranges") or spec.get("criteria"):  # fused programs of the experiments, which summarise them
        raise ConfigError(f"the sweep in {out!r} spans several mass ranges or criteria; --merge summarises a sweep "
                          f"of one range and one criterion")
    grid = [tuple(lr) for lr in spec["learning_rates"]] if spec.get("learning_rates") else [None]
    several_ratios = len(spec["configs"]) > 1
    groups, missing = {}, []
    for a, seed, lr, ratio, _, _ in member_list(sorted(int(r) for r in spec["configs"]), grid, spec["alphas"],
                                             spec["seeds"]):
        folder = os.path.join(out, member_name(a, seed, ratio, several_ratios, lr))
        cfg = read_config(folder) if os.path.exists(os.path.join(folder, "config.json")) else None
        if cfg is None or not member_finished(folder, cfg.epochs, cfg.digest()):
            missing.append(os.path.basename(folder))
            continue
        groups.setdefault(ratio, {})[(a, seed) + ((lr,) if lr is not None else ())] = (folder, cfg)
    if missing:
        raise ConfigError(f"{len(missing)} member(s) of the sweep in {out!r} have not finished ({', '.join(missing[:4])}"
                          f"{', ...' if len(missing) > 4 else ''}): run their shards (with --resume) first")
    return groups


def report(all_folders: dict, args) -> int:
    """summary.json, the figures and, unless --no-eval, the mass grid of every member; the paths are printed."""
    from arjax.sweep_summary import summarise
    summary = summarise(all_folders, args.out)
    n_seeds = len({key[1] for folders in all_folders.values() for key in folders})
    print(json.dumps(summary["ablation"], indent=1))
    for label, curve in summary["curves"].items():
        b = curve["best"]
        print(f"{label}: best mean over {n_seeds} seeds {b['mean']:.1f} at {b['env_steps']:,} env steps "
              f"({b['wall_time']:.0f} s)")
    print(f"wrote {os.path.join(args.out, 'summary.json')}, alpha_ablation.png and learning_curves.png, and a "
          f"run folder per member in {args.out}")
    if not args.no_eval:
        from arjax.evaluate import evaluate_runs
        folders = [f for folders in all_folders.values() for f, _ in folders.values()]
        evaluate_runs(folders, "mass", os.path.join(args.out, "eval"), episodes=args.eval_episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
