"""One experiment's results from arms trained and evaluated in separate calls.

    python -m experiments.assemble --experiment domains --evals EVAL_DIR,... --training SWEEP_DIR,... \\
        --out results/<figure>/<env> --device "NVIDIA H100 80GB HBM3" --command "..." [--note "..."]

When device time splits an experiment, its arms are trained as separate ``arjax.sweep`` calls and
evaluated as separate ``arjax.evaluate`` calls. This merges the ``eval_<grid>.{json,npz}`` of those calls
into one set (and redraws ``eval_<grid>.png``), then writes ``summary.json`` exactly as
``experiments.common.run_experiment`` does, so ``experiments.report`` reads it like any other.

Merging is sound because ``arjax.evaluate`` draws every episode's key from its seed and the grid point
alone (common random numbers): a policy evaluated apart meets the same episodes as it would have
together. Only float rounding can differ, from the policy's place in the batch (``make_grid_evaluator``
says how much), so a merged table is sound for the means and intervals but not bit-identical to one
call's. So the parts must agree on the env, the grid points, the episodes, the scaled bodies and the
seed, and no label may appear twice. Each grid is merged from the folders that hold it (the heatmaps'
``mass_noise`` may come from calls of their own), and every grid must end up with the same methods.

``--training`` names sweep folders holding the members (``config.json`` and ``metrics.jsonl`` each, as
``arjax.sweep`` lays them out, or gathered into one ``members.json`` by ``experiments.gather``); their configs name the arm, as ``arjax.evaluate`` names its methods,
and each must be one of the experiment's arms, trained with the seeds that were evaluated and with the
arm's settings. So the experiment's arms must be one alpha each, named as ``arjax.evaluate`` names
methods: ``domains``'s, ``baselines``'s, ``deeper``'s and ``fair``'s are, and tests hold them to it. The
exception is an alpha sweep (``hopper_ablation``), whose calls may split its alphas or its arms: its
members are "<arm> a=<alpha>" in the experiment's own evaluations, and are found by their settings.
``fair``'s DDPG arms take the tuned schedule of ``results/ddpg_schedule/summary.json``, or
``--ddpg-rounds`` where the parts were trained with that option. The summary's
``command`` is ``--command`` followed by this call (without its ``--command`` and ``--note`` texts).

``--extend FOLDER`` adds arms to a folder assembled before, whose members' folders may be gone with the
machine that trained them: its arms keep the training record of its summary.json, its grid files join the
parts, and its command and note come before the new ones. FOLDER may be ``--out`` itself.
"""

from __future__ import annotations

import dataclasses
import glob
import importlib
import json
import os
import shlex
import sys
from typing import Dict, Optional, Sequence

import numpy as np

from arjax.config import ConfigError
from arjax.run_io import split_member_label
from experiments.common import (TRAINING_RECORD, Arm, arm_entry, experiment_parser, grid_statistics, main_guard,
                                summary_name)

MATCHING_FIELDS = ("env", "masses", "noise_probs", "episodes", "bodies", "seed")
EVALUATION_SCHEDULE = ("eval_inline", "eval_every")


def merge_grid(parts: Sequence[dict], npzs: Sequence[dict]) -> tuple:
    """(results, npz arrays) of one grid from several evaluate calls' results and their npz arrays."""
    first = parts[0]
    for p in parts[1:]:
        for k in MATCHING_FIELDS:
            # ``seed`` is absent from files written before it was recorded; absent matches only absent.
            if p.get(k) != first.get(k):
                raise ConfigError(f"eval_{first['grid']}: the parts differ in {k} ({first.get(k)!r} vs "
                                  f"{p.get(k)!r}); they cannot be merged")
    merged = {k: v for k, v in first.items() if k not in ("methods", "seconds", "env_steps_per_s")}
    merged["methods"], arrays, labels = {}, {}, []
    for p, z in zip(parts, npzs):
        for j, label in enumerate(str(x) for x in z["labels"]):
            if label in merged["methods"]:
                raise ConfigError(f"eval_{first['grid']}: method {label!r} is in more than one part")
            merged["methods"][label] = p["methods"][label]
            arrays[f"returns_{len(labels)}"] = z[f"returns_{j}"]
            labels.append(label)
    # Each call's time covers all its grids, so the parts' sums are the merged set's.
    merged["seconds"] = float(sum(p["seconds"] for p in parts))
    merged["env_steps_per_s"] = float(sum(p["seconds"] * p["env_steps_per_s"] for p in parts) / merged["seconds"])
    arrays.update(masses=np.asarray(first["masses"]), noise_probs=np.asarray(first["noise_probs"]),
                  labels=np.asarray(labels))
    # Each part compared only its own methods: the pairwise probabilities are recomputed over all of them.
    from arjax.evaluate import grid_aggregates
    merged.update(grid_aggregates(merged))
    return merged, arrays


def as_trained(a: Arm, configs: Sequence) -> Arm:
    """The arm with the evaluation schedule that its members were trained with, which the assembly lets differ
    from the arm's own, so that the summary records what was run."""
    changes = dict(a.changes)
    for k in EVALUATION_SCHEDULE:
        if k in changes:
            values = {getattr(c, k) for c in configs}
            if len(values) > 1:
                raise ConfigError(f"the members of {a.label!r} were trained with {k} in {sorted(values)}: one arm, "
                                  "one evaluation schedule")
            changes[k] = values.pop()
    return dataclasses.replace(a, changes=tuple(sorted(changes.items())))


def training_members(folders: Sequence[str]) -> tuple:
    """({label: [(member folder, config)]}, {member folder: metrics rows}) over the members of the given
    sweep folders, in member folders or gathered into members.json (arjax.run_io.gather_members)."""
    from arjax.grid import EvaluationError
    from arjax.run_io import group_runs, sweep_members
    members = [m for f in folders for m in sweep_members(f)]
    if not members:
        raise ConfigError(f"no members (folders with config.json, or members.json) under {', '.join(folders)}")
    try:
        return group_runs([(f, c) for f, c, _ in members]), {f: rows for f, _, rows in members}
    except EvaluationError as exc:
        raise ConfigError(str(exc)) from exc


def arm_and_alpha(label: str, arms: Dict[str, Arm]) -> Optional[tuple]:
    """(arm, alpha) that an evaluated method's label names: an arm of one alpha by its label, an alpha
    sweep's arm as "<label> a=<alpha>" (Arm.member_label); None for neither."""
    if label in arms and not arms[label].alpha_axis:
        return arms[label], arms[label].alphas[0]
    name, alpha = split_member_label(label)
    try:
        return (arms[name], float(alpha)) if name in arms and arms[name].alpha_axis else None
    except ValueError:
        return None


def alpha_axis_members(resolved: Dict[str, tuple], members: Dict[str, list]) -> Dict[str, list]:
    """{label: [(folder, config)]} of the alpha sweeps' labels, found by their arm's settings and alpha:
    arjax.evaluate's own grouping names methods from configs, which do not name the exploration."""
    everyone = [fc for runs in members.values() for fc in runs]
    found = {}
    for label, (a, alpha) in resolved.items():
        if a.alpha_axis:
            found[label] = [(f, c) for f, c in everyone if abs(c.alpha - alpha) < 1e-9
                            and all(getattr(c, k) == v for k, v in a.changes)]
    return {label: runs for label, runs in found.items() if runs}


def read_extended(folder: str) -> dict:
    """The summary.json of an assembled folder that ``--extend`` adds arms to."""
    path = os.path.join(folder, "summary.json")
    if not os.path.isfile(path):
        raise ConfigError(f"--extend {folder}: no summary.json there to add arms to")
    with open(path) as f:
        return json.load(f)


def assemble(experiment: str, evals: Sequence[str], training: Sequence[str], out: str, device: str,
             command: str, note: str = "", progress=print, ddpg_rounds: Optional[int] = None,
             arms: Optional[Sequence[Arm]] = None, extend: Optional[str] = None) -> dict:
    """``arms``: the arms the parts were trained as (default: the experiment's own). ``extend``: a folder this
    assembly wrote before, whose members' folders may be gone (a device's disk): its arms keep their training
    record from its summary.json, its grid files are merged as one more part, and its command and note come
    first in the new summary's."""
    from arjax.config import CPU
    from arjax.run_io import method_label, write_grid, write_json_atomic
    try:
        module = importlib.import_module(f"experiments.{experiment}")
        # An experiment whose arms depend on an earlier result (fair's tuned DDPG) builds them in a function.
        if arms is None:
            arms = module.experiment_arms(ddpg_rounds) if hasattr(module, "experiment_arms") else module.ARMS
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"experiment={experiment!r}: not an experiments module with ARMS") from exc
    arms = {a.label: a for a in arms}
    # The evaluate calls named their methods from the configs; the arms must carry those names. An alpha
    # sweep's arms name their members themselves, so only the experiment's own evaluations can hold them.
    renamed = [label for label, a in arms.items()
               if not a.alpha_axis and method_label(a.config(CPU.replace(alpha=a.alphas[0]))) != label]
    if renamed:
        raise ConfigError(f"experiments.{experiment}'s arms {renamed} are not named as arjax.evaluate names "
                          "methods from their configs, so their evaluations cannot be told apart")
    missing = [d for d in list(evals) + list(training) + ([extend] if extend else []) if not os.path.isdir(d)]
    if missing:
        raise ConfigError(f"folders {missing} do not exist")
    previous = read_extended(extend) if extend else None
    if extend and extend not in evals:
        evals = [extend] + list(evals)
    found = {d: glob.glob(os.path.join(d, "eval_*.json")) for d in evals}
    for d, files in found.items():
        if not files:
            # an experiment's --out holds one folder per env: the likeliest slip is to name the --out itself
            inner = sorted({os.path.dirname(p) for p in glob.glob(os.path.join(d, "*", "eval_*.json"))})
            raise ConfigError(f"no eval_<grid>.json in {d}" + (f"; the env folders in it are {', '.join(inner)}"
                                                               if inner else ""))
    grids = sorted({os.path.basename(p)[len("eval_"):-len(".json")] for files in found.values() for p in files})
    # Everything is read and checked before anything is written: a refused call leaves --out as it was.
    results: Dict[str, dict] = {}
    arrays: Dict[str, dict] = {}
    for grid in grids:
        # A grid comes from the folders that hold it: the heatmaps can be evaluated apart from the grids
        # that trained beside them, in calls of their own.
        paths = [p for p in (os.path.join(d, f"eval_{grid}.json") for d in evals) if os.path.isfile(p)]
        parts, npzs = [], []
        for path in paths:
            with open(path) as f, np.load(path[:-len(".json")] + ".npz") as z:
                parts.append(json.load(f))
                npzs.append(dict(z))
        results[grid], arrays[grid] = merge_grid(parts, npzs)
        # The figure names what ran the episodes: the devices the parts recorded (a grid can be evaluated on
        # another device than the one that trained), or --device where a part from an older file lacks it.
        recorded = [p.get("device") for p in parts]
        results[grid]["device"] = " + ".join(sorted(set(recorded))) if all(recorded) else device
    methods = {grid: sorted(results[grid]["methods"]) for grid in grids}
    if any(m != methods[grids[0]] for m in methods.values()):
        raise ConfigError("the grids hold different methods: " + "; ".join(f"{g}: {', '.join(m)}"
                                                                           for g, m in methods.items()))
    members, metrics = training_members(training)
    env = results[grids[0]]["env"]
    name = summary_name(experiment, env, getattr(module, "PER_ENV", False))
    kept = {}
    if previous is not None:
        if previous.get("experiment") != name:
            raise ConfigError(f"--extend {extend}: its summary is of {previous.get('experiment')!r}, not {name!r}")
        kept = previous["arms"]
    evaluated = results[grids[0]]["methods"]
    resolved = {label: arm_and_alpha(label, arms) for label in evaluated}
    unknown = sorted(label for label, found in resolved.items() if found is None)
    if unknown:
        raise ConfigError(f"methods {unknown} are not arms of experiments.{experiment} ({', '.join(arms)})")
    members.update(alpha_axis_members(resolved, members))
    twice = sorted(set(kept) & set(members))
    if twice:
        raise ConfigError(f"{twice}: in --extend {extend}'s summary and in the training folders; an arm is added once")
    untrained = sorted(set(evaluated) - set(members) - set(kept))
    if untrained:
        raise ConfigError(f"no training folders for {untrained} under {', '.join(training)}")
    # Labels name the method, not every setting: each member must also carry its arm's changes, except when it
    # was evaluated during training, which leaves what it trained unchanged (tests/test_probe.py).
    for label in [m for m in evaluated if m not in kept]:
        for folder, c in members[label]:
            a = resolved[label][0]
            wrong = {k: getattr(c, k) for k, v in a.changes if k not in EVALUATION_SCHEDULE and getattr(c, k) != v}
            if wrong:
                raise ConfigError(f"{folder} was trained with {wrong}, but experiments.{experiment}'s arm {a.label!r} "
                                  f"sets {dict(a.changes)}")
    configs = [c for label in evaluated if label not in kept for _, c in members[label]]
    steps, num_envs = {c.total_steps for c in configs}, {c.num_envs for c in configs}
    if previous is not None:
        steps.add(previous["total_steps"])
        num_envs.add(previous["preset_num_envs"])
    if len(steps) > 1 or len(num_envs) > 1:
        raise ConfigError(f"the arms differ in total_steps {sorted(steps)} or num_envs {sorted(num_envs)}")
    seeds = {c.seed for c in configs} | set(previous["seeds"] if previous else ())
    if previous is not None:
        command = f"{previous['command']}; {command}"
        note = " ".join(n for n in (previous.get("note", ""), note) if n)
        device = " + ".join(sorted({previous.get("device", device), device}))
    summary = {"experiment": name,
               "command": command, "device": device, "env": env, "seeds": sorted(seeds),
               "total_steps": steps.pop(), "preset_num_envs": num_envs.pop(), "grids": grids,
               "episodes": {g: r["episodes"] for g, r in results.items()}, "arms": {}}
    if note:
        summary["note"] = note
    # in the experiment's order, each arm's alphas ascending, as run_experiment writes them
    position = {label: i for i, label in enumerate(arms)}
    for label in sorted(evaluated, key=lambda m: (position[resolved[m][0].label], resolved[m][1])):
        entry = evaluated[label]
        if label in kept:
            if len(kept[label]["runs"]) != len(entry["seeds"]):
                raise ConfigError(f"{label}: {len(kept[label]['runs'])} runs in --extend {extend}'s summary, "
                                  f"{len(entry['seeds'])} seeds evaluated")
            summary["arms"][label] = {k: kept[label][k] for k in TRAINING_RECORD if k in kept[label]}
            summary["arms"][label].update(grid_statistics(results, label))
            continue
        runs = sorted(members[label], key=lambda fc: fc[1].seed)
        if [c.seed for _, c in runs] != sorted(entry["seeds"]) or entry["seeds"] != sorted(entry["seeds"]):
            raise ConfigError(f"{label}: trained seeds {[c.seed for _, c in runs]}, evaluated {entry['seeds']}")
        a, alpha = resolved[label]
        folders = [f for f, _ in runs]
        summary["arms"][label] = arm_entry(as_trained(a, [c for _, c in runs]), alpha, folders,
                                           [metrics[f] for f in folders], results, label, [c for _, c in runs])
    os.makedirs(out, exist_ok=True)
    for grid, merged in results.items():
        write_grid(out, merged, arrays[grid])
    write_json_atomic(os.path.join(out, "summary.json"), summary)
    if hasattr(module, "figures"):  # an experiment's own figures of its summary (hopper_ablation's alpha lines)
        module.figures(summary, out)
    progress(f"[assemble] {', '.join(summary['arms'])} on {', '.join(grids)}: wrote {out}/summary.json")
    return summary


def main(argv=None) -> int:
    p = experiment_parser("python -m experiments.assemble", __doc__)
    p.add_argument("--experiment", required=True, help="the experiments module whose ARMS name the methods")
    p.add_argument("--evals", required=True, help="comma-separated arjax.evaluate output folders")
    p.add_argument("--training", required=True, help="comma-separated sweep folders holding the members")
    p.add_argument("--out", required=True)
    p.add_argument("--device", required=True,
                   help="the card the parts trained on, as summary.json records it (also a grid's device where "
                        "its evaluation files do not record one)")
    p.add_argument("--command", required=True, help="the training and evaluation commands, as run")
    p.add_argument("--note", default="")
    p.add_argument("--extend", default=None, metavar="FOLDER",
                   help="a folder assembled before (its summary.json and eval files): its arms are kept as its summary "
                        "records them, and the new parts' arms are added; FOLDER may also be --out")
    p.add_argument("--ddpg-rounds", type=int, default=None,
                   help="fair only: the DDPG schedule its parts were trained with, where it did not come from "
                        "results/ddpg_schedule/summary.json")
    args = p.parse_args(argv)

    def run():
        split = lambda text: [x for x in text.split(",") if x]  # noqa: E731
        this_call = " ".join(["python -m experiments.assemble"] + [
            f"--{k} {shlex.quote(getattr(args, k))}" for k in ("experiment", "evals", "training", "out", "device")])
        if args.extend:
            this_call += f" --extend {shlex.quote(args.extend)}"
        if args.ddpg_rounds is not None:
            if args.experiment != "fair":
                raise ConfigError(f"--ddpg-rounds is an option of experiments.fair, not of {args.experiment}")
            this_call += f" --ddpg-rounds {args.ddpg_rounds}"
        assemble(args.experiment, split(args.evals), split(args.training), args.out, args.device,
                 f"{args.command}; {this_call}", args.note, ddpg_rounds=args.ddpg_rounds, extend=args.extend)
        return 0
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
