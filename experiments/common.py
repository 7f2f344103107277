"""What every experiment does: train its arms, evaluate them on the robustness grids, summarise.

An *arm* is one configuration (method, exploration, ratio, ...) over a list of alphas. Its alphas x
seeds train as one vmapped sweep program (``arjax.sweep.train_population``), and so do the arms that
differ only in the ratio N (``programs``: the full Hopper grid's 24 arms are 6 programs); run folders go under
``--runs`` (checkpoints included, not committed), the small outputs under ``--out``
(``results/<figure>/``): ``eval_<grid>.{json,npz,png}`` from ``arjax.evaluate`` (all arms of one
network shape, and all grids, in one compiled call) and ``summary.json``.

Re-running a command continues it: arms whose members hold final checkpoints are not trained again,
so a killed experiment resumes, and a summary that already evaluated the same runs, as they are trained
now, on the same grids is kept rather than evaluated again (``kept_summary``; delete it to evaluate again).

summary.json::

    {"experiment": str, "command": str, "device": str, "env": str, "seeds": [int], "total_steps": int,
     "preset_num_envs": int, "grids": [str], "episodes": {grid: int},
     "arms": {label: {"changes": {field: value}, "alpha": float, "runs": [folder],
                      "final_train_eval": [float] per seed,           # last eval/return in metrics.jsonl
                      "critic_updates": [int] per seed,
                      "curves": per seed [[env_steps, critic_updates, wall_time, eval_return], ...],
                      "nominal" | "mass_mean" | "mass_worst" | "noise_mean" | "noise_worst":
                          {"per_seed": [float], "mean": float, "ci_low": float, "ci_high": float},
                      "mass_grid": {"masses": [float], "per_seed": [[float] per mass] per seed},
                      "noise_grid": {"probs": [float], "per_seed": [[float] per prob] per seed}}}}

"nominal" is the mass grid's point at relative mass 1.0 (the noise grid's p = 0 when there is no mass
grid); means and worst cases are taken over the grid per seed first, then averaged across seeds with a
95% bootstrap interval over seeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shlex
import sys
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from arjax.config import ENVS, PRESETS, Config, ConfigError, validate
from arjax.memory import MEMORY_FRACTION


@dataclasses.dataclass(frozen=True)
class Arm:
    label: str
    changes: Tuple[Tuple[str, object], ...]  # Config fields set over the base, e.g. (("method", "pr"),)
    alphas: Tuple[float, ...] = (0.1,)
    # An arm of an alpha sweep names every alpha's members "<label> a=<alpha>", however many alphas a call
    # trains, so that calls split over the alphas can be merged (experiments.assemble).
    alpha_axis: bool = False

    def config(self, base: Config) -> Config:
        return validate(base.replace(**dict(self.changes)))

    def member_label(self, alpha: float) -> str:
        """The summary's label of this arm's members at ``alpha``."""
        return self.label if len(self.alphas) == 1 and not self.alpha_axis else f"{self.label} a={alpha:g}"


def arm(label: str, alphas=(0.1,), alpha_axis: bool = False, **changes) -> Arm:
    return Arm(label, tuple(sorted(changes.items())), tuple(float(a) for a in alphas), alpha_axis)


def slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=-]+", "_", label).strip("_")


def description(doc: str) -> str:
    """A module docstring's first paragraph on one line: ``--help``'s description (its first line alone
    can stop mid-sentence)."""
    return " ".join(doc.strip().split("\n\n")[0].split())


def experiment_parser(prog: str, doc: str) -> argparse.ArgumentParser:
    """An experiment's parser, described by its module docstring; a bad flag prints one line, as in arjax."""
    from arjax.cli import OneLineErrors
    return OneLineErrors(prog=prog, description=description(doc))


def common_parser(prog: str, doc: str, default_out: str) -> argparse.ArgumentParser:
    p = experiment_parser(prog, doc)
    p.add_argument("--seeds", type=int, default=3, help="seeds 0 .. n-1 per arm (vmapped with the alphas)")
    p.add_argument("--steps", type=float, default=5e6, help="env steps per member")
    p.add_argument("--preset", default="auto", choices=["auto"] + sorted(PRESETS),
                   help="auto: fast on a GPU, cpu elsewhere")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--rounds-per-step", type=int, default=None,
                   help="update rounds per vectorised step (default: the preset's); with few envs, more rounds "
                        "keep the updates per env step up")
    p.add_argument("--replay-capacity", type=int, default=None,
                   help="replay rows per member (default: the preset's; a 4M-row Humanoid buffer is 7.6 GiB)")
    p.add_argument("--eval-episodes", type=int, default=None, help="episodes per grid point (default: the paper's)")
    p.add_argument("--eval-inline", action="store_true",
                   help="evaluate during training with probe envs in the training batch (Config.eval_inline), not "
                        "with a separate evaluation after every epoch: on a GPU the separate one costs seconds each")
    p.add_argument("--eval-every", type=int, default=None,
                   help="epochs between the separate evaluations (default: the preset's); the tuned DDPG's budget "
                        "rule needs 10 or more points, which --eval-inline's one per 1000-step window gives only "
                        "past 10M env steps")
    p.add_argument("--ls-iterations", type=int, default=None,
                   help="cap MJX's line-search iterations (opt-in: changes the physics; docs/training.md)")
    p.add_argument("--checkpoint-every", type=int, default=None,
                   help="epochs between checkpoints (default: the preset's; 0: only at the end)")
    p.add_argument("--no-buffer-checkpoint", action="store_true",
                   help="checkpoints leave the replay buffers out (a resume refills them); for jobs that never resume")
    p.add_argument("--memory-fraction", type=float, default=MEMORY_FRACTION,
                   help="share of device memory a program's chunks may plan on (arjax.sweep's option)")
    p.add_argument("--out", default=default_out, help="small outputs: summary.json, eval_*.json/npz/png")
    p.add_argument("--runs", default=None, help="run folders with checkpoints (default: runs/<out's name>)")
    p.add_argument("--plan", action="store_true",
                   help="print the vmapped programs this command would train (their arms, members and critic "
                        "updates) and exit before anything compiles")
    p.add_argument("--arms", default=None,
                   help="comma-separated arm labels or their run-folder names (e.g. PR_a=0.1_N=10) to train and "
                        "evaluate in this call (default: all); python -m experiments.assemble merges such calls")
    return p


def per_env_parser(prog: str, doc: str, default_out: str, default_envs: str) -> argparse.ArgumentParser:
    """``common_parser`` with the options of an experiment that runs over envs (``run_per_env``)."""
    p = common_parser(prog, doc, default_out)
    p.add_argument("--envs", default=default_envs, help="comma-separated (default: %(default)s)")
    p.add_argument("--grids", default="mass,noise",
                   help="comma-separated robustness grids each program evaluates after training, in one compiled "
                        "call (default: %(default)s; add mass_noise for the 11 x 11 heatmap at 10 episodes a "
                        "point, so that no later call needs the exported policies)")
    add_concurrent_option(p)
    return p


# Two programs shared one H200 at a small cost to each; four slowed each 2-4x (docs/benchmarks-log.md).
CONCURRENT_PROGRAMS = 2


def add_concurrent_option(p: argparse.ArgumentParser) -> None:
    """``--concurrent [K]``, for an experiment whose arms experiments.assemble can merge (one alpha each)."""
    p.add_argument("--concurrent", type=at_least_one, nargs="?", const=CONCURRENT_PROGRAMS, default=0, metavar="K",
                   help="train the vmapped programs (each env's) as processes of their own on the same device, at "
                        "most K at once (default %(const)s), the largest first, then assemble their parts into one "
                        "summary (experiments/concurrent.py)")


def at_least_one(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= 1")
    return value


def parse_counts(text: str, name: str) -> tuple:
    """A comma-separated list of distinct integers >= 1 (update rounds, ratios N), checked in one line."""
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values or min(values) < 1 or len(set(values)) != len(values):
        raise ConfigError(f"{name}={text!r}: a comma-separated list of distinct integers >= 1")
    return values


def parse_choices(text: str, name: str, allowed: Sequence[str]) -> tuple:
    """A comma-separated list of distinct names, each one of ``allowed``, checked in one line."""
    values = tuple(v.strip() for v in text.split(",") if v.strip())
    if not values or len(set(values)) != len(values) or set(values) - set(allowed):
        raise ConfigError(f"{name}={text!r}: a comma-separated list of distinct values, each one of "
                          f"{', '.join(allowed)}")
    return values


def select_arms(arms: Sequence[Arm], text: Optional[str]) -> List[Arm]:
    """``--arms``: the listed arms in the experiment's order, so that arms can run in calls of their own
    (a call that trains every arm before evaluating any loses all the grids when it is cut short)."""
    if text is None:
        return list(arms)
    by_name = {**{a.label: a for a in arms}, **{slug(a.label): a for a in arms}}
    wanted = [w.strip() for w in text.split(",") if w.strip()]
    bad = [w for w in wanted if w not in by_name]
    if not wanted or bad:
        unknown = f" ({', '.join(map(repr, bad))} unknown)" if bad else ""
        raise ConfigError(f"arms={text!r}{unknown}: each arm must be one of {', '.join(repr(a.label) for a in arms)} "
                          f"or its run-folder name ({', '.join(slug(a.label) for a in arms)})")
    chosen = {by_name[w].label for w in wanted}
    return [a for a in arms if a.label in chosen]


def command_line(module: str, argv: Optional[Sequence[str]]) -> str:
    """The command that regenerates an experiment, as summary.json and RESULTS.md quote it."""
    return " ".join(["python", "-m", module] + [shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)])


def base_config(args, env: str) -> Config:
    """The preset for this platform with the experiment's budget. Validated, so bad input stops here."""
    if args.seeds < 1:
        raise ConfigError(f"seeds={args.seeds!r}: seeds must be >= 1")
    if not 0 < getattr(args, "memory_fraction", MEMORY_FRACTION) <= 1:
        raise ConfigError(f"memory_fraction={args.memory_fraction!r}: must be in (0, 1]")
    if env not in ENVS:
        raise ConfigError(f"env={env!r} is out of range: env must be one of {', '.join(ENVS)}")
    preset = args.preset
    if preset == "auto":
        if getattr(args, "concurrent", False):
            # This process only waits on its programs (experiments/concurrent.py), and asking JAX for its
            # backend must not take most of the card's memory from them.
            os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
        import jax
        preset = "fast" if jax.default_backend() != "cpu" else "cpu"
    base = PRESETS[preset].replace(env=env, total_steps=int(args.steps))
    if args.num_envs is not None:
        base = base.replace(num_envs=args.num_envs, param_groups=min(base.param_groups, args.num_envs),
                            replay_capacity=max(base.replay_capacity, args.num_envs))
    for field in ("rounds_per_step", "replay_capacity", "ls_iterations", "checkpoint_every", "eval_every"):
        if getattr(args, field, None) is not None:
            base = base.replace(**{field: getattr(args, field)})
    if getattr(args, "eval_inline", False):
        if getattr(args, "eval_every", None) is not None:
            raise ConfigError("--eval-every sets the separate evaluations, which --eval-inline replaces: give one")
        base = base.replace(eval_inline=True)
    return validate(base)


def parse_envs(text: str) -> List[str]:
    envs = [e for e in text.split(",") if e]
    bad = [e for e in envs if e not in ENVS]
    if not envs or bad:
        raise ConfigError(f"envs={text!r}: every env must be one of {', '.join(ENVS)}")
    return envs


def runs_folder(args) -> str:
    """--runs, or runs/<the name of --out>."""
    return args.runs or os.path.join("runs", os.path.basename(os.path.normpath(args.out)))


def summary_name(experiment: str, env: str, per_env: bool) -> str:
    """The ``experiment`` a summary.json records, which experiments.report matches on: "<experiment>/<env>"
    for an experiment run over --envs (``run_per_env``; its module says ``PER_ENV``), the bare name else."""
    return f"{experiment}/{env}" if per_env else experiment


def run_per_env(name: str, args, arms: Sequence[Arm], argv) -> int:
    """``run_experiment`` for every env of ``--envs`` on the grids of ``--grids``, into ``<out>/<env>/``;
    every env's arm configs are validated before the first compile."""
    from arjax.grid import GRIDS
    grids = parse_choices(args.grids, "grids", list(GRIDS))
    bases = {env: base_config(args, env) for env in parse_envs(args.envs)}
    arms = select_arms(arms, args.arms)
    for a in arms:
        for base in bases.values():
            a.config(base)
    if print_plan(args, name, bases, arms):
        return 0
    if getattr(args, "concurrent", False):
        from experiments.concurrent import run_concurrently
        return run_concurrently(name, args, argv, bases, arms, per_env=True)
    for env, base in bases.items():
        run_experiment(summary_name(name, env, per_env=True), base, arms, list(range(args.seeds)),
                       os.path.join(runs_folder(args), env), os.path.join(args.out, env), grids, args.eval_episodes,
                       command=command_line(f"experiments.{name}", argv), include_buffer=not args.no_buffer_checkpoint,
                       memory_fraction=args.memory_fraction)
    return 0


def print_plan(args, name: str, bases: Dict[str, Config], arms: Sequence[Arm]) -> bool:
    """Under ``--plan``, print ``plan_lines`` and return True: the command then exits before it compiles."""
    if not args.plan:
        return False
    for line in plan_lines(name, bases, arms, args.seeds, getattr(args, "concurrent", 0)):
        print(line)
    return True


def plan_lines(name: str, bases: Dict[str, Config], arms: Sequence[Arm], seeds: int, at_once: int = 0) -> List[str]:
    """One line per vmapped program of every env: its arms, members, env steps and critic updates; and with
    ``at_once`` (``--concurrent K``) the order in which the programs would start."""
    lines = []
    for env, base in bases.items():
        groups = programs(arms, base)
        for i, group in enumerate(groups):
            members = program_members(group, seeds)
            updates = "/".join(f"{n:,}" for n in dict.fromkeys(c.critic_updates for _, c in group))
            lines.append(f"[{name} {env}] program {i + 1} of {len(groups)}: {', '.join(a.label for a, _ in group)}: "
                         f"{members} members, {group[0][1].total_steps:,} env steps and {updates} critic updates each")
        if at_once:
            order = ", ".join(str(i + 1) for i in largest_first(groups, seeds))
            lines.append(f"[{name} {env}] --concurrent {at_once}: {min(at_once, len(groups))} at once, the largest "
                         f"first: programs {order}")
    return lines


def largest_first(groups: Sequence[Sequence[Tuple[Arm, Config]]], seeds: int) -> List[int]:
    """The programs' indices in the order ``--concurrent`` starts them: the most members first, then the most
    critic updates, so that the last to start are short and no long one runs alone at the end."""
    size = lambda i: (program_members(groups[i], seeds), max(c.critic_updates for _, c in groups[i]))
    return sorted(range(len(groups)), key=size, reverse=True)


def programs(arms: Sequence[Arm], base: Config) -> List[List[Tuple[Arm, Config]]]:
    """The arms grouped into vmapped programs, in order of first appearance. Arms whose configs differ
    only in the ratio N, the mass range (domain randomisation) and the alpha train as one program
    (``train_population``'s ``ratios``, ``mass_ranges`` and ``alphas``) where together they are every
    (N, mass range, alpha) cell of their Ns, ranges and alphas, so the program trains no member that no arm
    asked for: the same-schedule twin at alpha 0 shares its robust arm's program, and domain-randomised DDPG
    shares DDPG's. Other arms of one config but for N and the range train one program per list of alphas.
    Validates every config, so bad input stops before anything compiles."""
    groups: Dict[Config, List[Tuple[Arm, Config]]] = {}
    for a in arms:
        config = a.config(base)
        same = groups.setdefault(config.replace(ratio=1, mass_range=None), [])
        if any(c.ratio == config.ratio and c.mass_range == config.mass_range and set(b.alphas) & set(a.alphas)
               for b, c in same):
            raise ConfigError(f"arms {same[0][0].label!r} and {a.label!r} have the same config")
        same.append((a, config))
    out = []
    for group in groups.values():
        cells = {(c.ratio, c.mass_range, alpha) for a, c in group for alpha in a.alphas}
        if cells == {(n, m, alpha) for n in program_ratios(group) for m in program_mass_ranges(group)
                     for alpha in program_alphas(group)}:
            out.append(group)
            continue
        by_alphas: Dict[tuple, List[Tuple[Arm, Config]]] = {}
        for a, c in group:
            by_alphas.setdefault(a.alphas, []).append((a, c))
        out.extend(by_alphas.values())
    return fuse_criteria(out)


def fuse_criteria(groups: List[List[Tuple[Arm, Config]]]) -> List[List[Tuple[Arm, Config]]]:
    """PR and NR programs that differ only in the method and the exploration, with the same (N, mass range,
    alpha) cells, train as one program (``train_population``'s ``criteria``) where together they are every
    (method, exploration) pair of their methods and explorations: the alpha ablation's PR and NR, or a
    study of exploration. Other programs stay as they are."""
    merged: Dict[tuple, List[List[Tuple[Arm, Config]]]] = {}
    for group in groups:
        c = group[0][1]
        cells = frozenset((cfg.ratio, cfg.mass_range, alpha) for a, cfg in group for alpha in a.alphas)
        key = (c.replace(method="pr", exploration="param", ratio=1, mass_range=None), cells) \
            if c.uses_adversary else (id(group),)  # DDPG's update round is other code
        merged.setdefault(key, []).append(group)
    out = []
    for parts in merged.values():
        pairs = {program_criteria(g)[0] for g in parts}
        full = pairs == {(m, x) for m, _ in pairs for _, x in pairs}
        out.extend([[member for g in parts for member in g]] if len(parts) > 1 and full else parts)
    return out


def program_ratios(group: Sequence[Tuple[Arm, Config]]) -> List[int]:
    return list(dict.fromkeys(c.ratio for _, c in group))


def program_alphas(group: Sequence[Tuple[Arm, Config]]) -> List[float]:
    return list(dict.fromkeys(alpha for a, _ in group for alpha in a.alphas))


def program_mass_ranges(group: Sequence[Tuple[Arm, Config]]) -> list:
    return list(dict.fromkeys(c.mass_range for _, c in group))


def program_criteria(group: Sequence[Tuple[Arm, Config]]) -> list:
    return list(dict.fromkeys((c.method, c.exploration) for _, c in group))


def program_members(group: Sequence[Tuple[Arm, Config]], seeds: int) -> int:
    """How many members a program vmaps: each of its (method and exploration, N, mass range, alpha) cells at
    every seed."""
    return (len(program_criteria(group)) * len(program_ratios(group)) * len(program_mass_ranges(group))
            * len(program_alphas(group)) * seeds)


def train_arms(name: str, base: Config, arms: Sequence[Arm], seeds: Sequence[int], runs_dir: str,
               progress: Callable = print, include_buffer: bool = True,
               memory_fraction: float = MEMORY_FRACTION) -> Dict[str, tuple]:
    """Train (or resume) every arm, one vmapped program per group of ``programs``. Returns {label: (arm,
    alpha, [run folder per seed])}, one label per arm and alpha. ``include_buffer`` (whether checkpoints hold
    the replay buffers) and ``memory_fraction`` (the device share a program plans its chunks on) go to
    ``train_population``."""
    from arjax.sweep import prepare_sweep_folder, train_population
    members = {}
    for group in programs(arms, base):
        ranges, criteria = program_mass_ranges(group), program_criteria(group)
        several_ranges, several_criteria = len(ranges) > 1, len(criteria) > 1
        # where the members randomise differently, each carries its own range and the program's config none
        config = group[0][1].replace(mass_range=None) if several_ranges else group[0][1]
        ratios, alphas = program_ratios(group), program_alphas(group)
        arm_dir = os.path.join(runs_dir, "+".join(slug(a.label) for a, _ in group))
        prepare_sweep_folder(arm_dir, {c.ratio: c.replace(mass_range=config.mass_range, method=config.method,
                                                          exploration=config.exploration) for _, c in group},
                             alphas, seeds, resume=True, mass_ranges=ranges if several_ranges else None,
                             criteria=criteria if several_criteria else None)
        progress(f"[{name}] arm{'s' if len(group) > 1 else ''} {', '.join(a.label for a, _ in group)}: alphas "
                 f"{alphas} x {len(seeds)} seeds{f' x N in {ratios}' if len(ratios) > 1 else ''}, "
                 f"{config.total_steps:,} env steps and "
                 f"{'/'.join(f'{n:,}' for n in dict.fromkeys(c.critic_updates for _, c in group))} critic updates each")
        trained = train_population(config, alphas, list(seeds), arm_dir, progress=progress, resume=True, ratios=ratios,
                                   include_buffer=include_buffer, memory_fraction=memory_fraction,
                                   mass_ranges=ranges if several_ranges else None,
                                   criteria=criteria if several_criteria else None)
        cell = lambda c, alpha, seed: (c.method, c.exploration, c.ratio, c.mass_range, float(alpha), seed)
        folder_of = {cell(mc, mc.alpha, mc.seed): folder for folder, mc in trained.values()}
        for a, c in group:
            for alpha in a.alphas:
                members[a.member_label(alpha)] = (a, alpha, [folder_of[cell(c, alpha, s)] for s in seeds])
    return members


def run_experiment(name: str, base: Config, arms: Sequence[Arm], seeds: Sequence[int], runs_dir: str, out: str,
                   grids: Sequence[str] = ("mass", "noise"), episodes: Optional[int] = None,
                   progress: Callable = print, command: str = "", include_buffer: bool = True,
                   memory_fraction: float = MEMORY_FRACTION) -> dict:
    """Train (or resume) every arm, evaluate all of them on ``grids`` and write ``out/summary.json``."""
    from arjax.evaluate import evaluate_runs
    from arjax.run_io import read_metrics, write_json_atomic

    members = train_arms(name, base, arms, seeds, runs_dir, progress, include_buffer, memory_fraction)
    kept = kept_summary(out, members, grids, episodes, seeds, base.total_steps)
    if kept is not None:
        progress(f"[{name}] {os.path.join(out, 'summary.json')} evaluated these runs as they are trained now: kept")
        return kept
    labels = {f: label for label, (_, _, runs) in members.items() for f in runs}
    import jax
    summary = {"experiment": name, "command": command,
               "device": jax.devices()[0].device_kind, "env": base.env, "seeds": list(seeds),
               "total_steps": base.total_steps,
               "preset_num_envs": base.num_envs, "grids": list(grids), "episodes": {}, "arms": {}}

    def write_summary(results):  # inside the evaluation, so that a SIGTERM during it still leaves the summary
        summary["episodes"] = {g: r["episodes"] for g, r in results.items()}
        for label, (a, alpha, runs) in members.items():
            metrics = [read_metrics(os.path.join(f, "metrics.jsonl")) for f in runs]
            summary["arms"][label] = arm_entry(a, alpha, runs, metrics, results, label)
        write_json_atomic(os.path.join(out, "summary.json"), summary)
        progress(f"[{name}] wrote {os.path.join(out, 'summary.json')}")

    evaluate_runs([f for _, _, runs in members.values() for f in runs], list(grids), out, episodes,
                  progress=progress, labels=labels, then=write_summary)
    return summary


def kept_summary(out: str, members: Dict[str, tuple], grids: Sequence[str], episodes: Optional[int],
                 seeds: Sequence[int], total_steps: int) -> Optional[dict]:
    """The summary in ``out`` where it holds exactly ``members`` (train_arms's) with the training record
    their metrics give now, on ``grids`` at the episodes asked for, with every grid's files beside it; else
    None. A call cut inside a later program's evaluation then costs that program alone on the rerun."""
    from arjax.grid import grid_spec
    from arjax.run_io import read_metrics
    path = os.path.join(out, "summary.json")
    try:
        with open(path) as f:
            summary = json.load(f)
    except (OSError, ValueError):
        return None
    wanted = {g: grid_spec(g, episodes=episodes)[2] for g in grids}
    if (summary.get("grids") != list(grids) or summary.get("episodes") != wanted
            or summary.get("seeds") != list(seeds) or summary.get("total_steps") != total_steps
            or set(summary.get("arms", {})) != set(members)
            or not all(os.path.isfile(os.path.join(out, f"eval_{g}.{ext}")) for g in grids for ext in ("json", "npz"))):
        return None
    for label, (a, alpha, runs) in members.items():
        stored = summary["arms"][label]
        now = arm_entry(a, alpha, runs, [read_metrics(os.path.join(f, "metrics.jsonl")) for f in runs], {}, label)
        # JSON text, so that a NaN return compares equal to itself
        if any(json.dumps(stored.get(k)) != json.dumps(now[k]) for k in TRAINING_RECORD):
            return None
    return summary


# What arm_entry reads from the runs; the rest comes from the grids.
TRAINING_RECORD = ("changes", "alpha", "runs", "final_train_eval", "critic_updates", "curves")


def arm_entry(a: Arm, alpha: float, runs: Sequence[str], metrics: Sequence[list], results: Dict[str, dict],
              label: str, configs: Optional[Sequence] = None) -> dict:
    """One arm's summary.json entry: its config changes, runs, training metrics (``metrics``, the rows of
    each run's metrics.jsonl) and grid statistics. ``configs``: the runs' configs, where their folders were
    gathered into a members.json (arjax.run_io.gather_members) and hold no config.json; else read."""
    from arjax.run_io import read_config
    finals, updates, curves = [], [], []
    for i, (folder, rows) in enumerate(zip(runs, metrics)):
        evals = [r for r in rows if "eval/return" in r]
        finals.append(evals[-1]["eval/return"] if evals else float("nan"))
        updates.append(rows[-1].get("grad_steps") if rows else None)
        inline = any("eval/env_steps" in r for r in evals)
        config = (configs[i] if configs is not None else read_config(folder)) if inline else None
        # the learning curve travels in the summary, so results/ needs no per-member files to plot it
        curves.append([[r.get("eval/env_steps", r["env_steps"]), evaluated_updates(r, config), r["wall_time"],
                        r["eval/return"]] for r in evals])
    # Critic updates per run: env steps alone do not compare budgets across presets (the `fast`
    # preset's 1024 envs x 8 rounds make 64x fewer update rounds per env step than 8 envs x 4 rounds).
    entry = {"changes": dict(a.changes), "alpha": alpha, "runs": list(runs), "final_train_eval": finals,
             "critic_updates": updates, "curves": curves}
    entry.update(grid_statistics(results, label))
    return entry


def evaluated_updates(row: dict, config) -> Optional[int]:
    """The critic updates of the policy a metrics row's evaluation scored. An inline evaluation scores the
    snapshot taken at its eval/env_steps, a window before the row: the updates made by then, not the row's."""
    return config.critic_updates_at(row["eval/env_steps"]) if "eval/env_steps" in row else row.get("grad_steps")


def grid_statistics(results: Dict[str, dict], label: str) -> dict:
    """Per-seed nominal / mean / worst returns over the mass and noise grids, then the across-seed CI; and
    the per-seed grids themselves (``mass_grid``, ``noise_grid``), from which experiments.report draws
    the IQM, the relative robustness and the probability of improvement."""
    from arjax.stats import bootstrap_ci
    per_seed, grids = {}, {}
    if "mass" in results:
        r = results["mass"]
        grid = np.asarray(r["methods"][label]["per_seed_mean"])[:, :, 0]  # seeds x masses (p = 0)
        per_seed["nominal"] = grid[:, int(np.argmin(np.abs(np.asarray(r["masses"]) - 1.0)))]
        per_seed["mass_mean"], per_seed["mass_worst"] = grid.mean(axis=1), grid.min(axis=1)
        grids["mass_grid"] = {"masses": [float(m) for m in r["masses"]], "per_seed": grid.tolist()}
    if "noise" in results:
        r = results["noise"]
        grid = np.asarray(r["methods"][label]["per_seed_mean"])[:, 0, :]  # seeds x probs (m = 1)
        per_seed.setdefault("nominal", grid[:, int(np.argmin(np.asarray(r["noise_probs"])))])
        per_seed["noise_mean"], per_seed["noise_worst"] = grid.mean(axis=1), grid.min(axis=1)
        grids["noise_grid"] = {"probs": [float(p) for p in r["noise_probs"]], "per_seed": grid.tolist()}
    out = {}
    for k, values in per_seed.items():
        mean, lo, hi = bootstrap_ci(np.asarray(values, np.float64)[:, None])
        out[k] = {"per_seed": [float(v) for v in values], "mean": float(mean[0]), "ci_low": float(lo[0]),
                  "ci_high": float(hi[0])}
    out.update(grids)
    return out


def main_guard(fn: Callable[[], int]) -> int:
    """One `error:` line and exit status 2 for bad input, 1 for a failed run, as the other commands do
    (arjax.cli.run_command); after SIGTERM, one line and 143."""
    from arjax.cli import run_command
    return run_command(fn, "; the same command continues from there")
