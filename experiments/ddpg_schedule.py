"""The tuned DDPG of the fair comparison: plain DDPG on Hopper at a few update schedules, each trained as
one vmapped program of its seeds. The schedule whose deterministic nominal return is highest at the end is
the one experiments.fair gives DDPG and domain-randomised DDPG on every domain, so the baseline is tuned as
PR's preset was, not left on PR's schedule.

    python -m experiments.ddpg_schedule [--rounds 8,32,88] [--explorations param,ou] [--seeds 3] [--steps 5e6]

A schedule is a number of update rounds per vectorised env step (one DDPG round is one actor and one
critic update) and an exploration scheme. The default rounds are the preset's times 1, 4 and N + 1 = 11:
under ``fast`` 8, 32 and 88, the last giving DDPG as many critic updates as PR with N = 10 makes. The
default exploration is parameter noise alone, the paper's baseline ("DDPG with parameter space noise for
exploration, which performed best in our experiments", the paper's Hyperparameter Ablation);
``--explorations param,ou`` searches OU noise too, since PR at alpha 0 on Hopper stood still under
parameter noise (BENCHMARKS.md). No grid is evaluated: the choice reads the training's own deterministic
evaluations at nominal mass.

Writes ``<out>/summary.json``. A call trains the arms of ``--arms`` (default all) and keeps the entries
of arms that earlier calls into the same ``--out`` trained, so the schedules can train in separate
device jobs, or as separate processes at the same time (the summary is re-read and written under a lock
when a call ends); once every schedule is in, the summary names the chosen one (``"chosen"``) and the rule.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Dict, Optional, Sequence

import numpy as np

from arjax.config import ConfigError
from experiments.common import (arm, arm_entry, base_config, command_line, common_parser, main_guard, parse_choices,
                                parse_counts, print_plan, runs_folder, select_arms, train_arms)

# PR's N in the fair comparison: its round is N + 1 critic updates.
PR_RATIO = 10
# Each seed's end of training is the mean of its last evaluations, so one unlucky evaluation of a policy
# that oscillates does not decide the schedule.
LAST_EVALS = 3
RULE = (f"the schedule with the highest mean over seeds of each seed's last {LAST_EVALS} deterministic "
        "evaluations at nominal mass; a schedule within 5% of that mean and with fewer critic updates wins "
        "instead, as the cheaper one that learns as well")


def default_rounds(preset_rounds: int) -> tuple:
    return preset_rounds, 4 * preset_rounds, (PR_RATIO + 1) * preset_rounds


def schedule_label(rounds: int, exploration: str = "param") -> str:
    # parameter noise, the paper's baseline, goes unnamed, so searches of rounds alone keep their labels
    return f"DDPG rounds={rounds}" + ("" if exploration == "param" else f" exploration={exploration}")


def arms_for(rounds: Sequence[int], explorations: Sequence[str] = ("param",)):
    return [arm(schedule_label(r, e), alphas=(0.0,), method="baseline", exploration=e, rounds_per_step=r)
            for e in explorations for r in rounds]


def end_return(curve: Sequence[Sequence[float]]) -> float:
    """One seed's end of training: the mean of its last LAST_EVALS evaluation returns (curve rows are
    [env_steps, critic_updates, wall_time, return])."""
    returns = [row[3] for row in curve]
    return float(np.mean(returns[-LAST_EVALS:])) if returns else float("nan")


def choose(entries: Dict[str, dict]) -> Optional[dict]:
    """RULE over the arms' summary entries: {"label", "rounds_per_step", "exploration", "end_return", "rule"}."""
    scores = {label: float(np.mean([end_return(c) for c in e["curves"]])) for label, e in entries.items()}
    if not scores or any(s != s for s in scores.values()):
        return None
    best = max(scores, key=scores.get)
    close = [label for label, s in scores.items() if s >= scores[best] - 0.05 * abs(scores[best])]
    pick = min(close, key=lambda label: (entries[label]["changes"]["rounds_per_step"], -scores[label]))
    return {"label": pick, "rounds_per_step": int(entries[pick]["changes"]["rounds_per_step"]),
            "exploration": entries[pick]["changes"].get("exploration", "param"),
            "end_return": scores[pick], "rule": RULE}


def kept_summary(path: str, plan: dict, device: str) -> Optional[dict]:
    """The summary that earlier calls wrote to ``path`` (None if none), after checking that it is a search
    of the same ``plan`` on the same card: schedules compared by their budget belong on one card."""
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        kept = json.load(f)
    if {k: kept.get(k) for k in plan} != plan:
        raise ConfigError(f"{path} holds a search of {({k: kept.get(k) for k in plan})}, not {plan}: "
                          "give this one another --out")
    if kept.get("device") not in (None, device):
        raise ConfigError(f"{path} was trained on {kept['device']}, this call runs on {device}: "
                          "schedules compared by wall time or budget belong on one card; give this one another --out")
    return kept


def search(args, argv, progress=print) -> dict:
    from arjax.run_io import read_metrics, write_json_atomic
    from arjax.stats import bootstrap_ci
    base = base_config(args, args.env)
    rounds = list(parse_counts(args.rounds, "rounds")) if args.rounds else list(default_rounds(base.rounds_per_step))
    from arjax.config import EXPLORATIONS
    explorations = list(parse_choices(args.explorations, "explorations", EXPLORATIONS))
    all_arms = arms_for(rounds, explorations)
    arms = select_arms(all_arms, args.arms)
    for a in arms:
        a.config(base)
    if print_plan(args, "ddpg_schedule", {base.env: base}, arms):
        return {}
    seeds = list(range(args.seeds))
    path = os.path.join(args.out, "summary.json")
    # what every schedule of one search must share, so that only the schedule differs between its arms
    plan = {"env": base.env, "seeds": seeds, "total_steps": base.total_steps, "preset_num_envs": base.num_envs,
            "ls_iterations": base.ls_iterations, "eval_inline": base.eval_inline}
    import jax
    device = jax.devices()[0].device_kind
    command = command_line("experiments.ddpg_schedule", argv)
    kept_summary(path, plan, device)  # a mismatch fails here, before anything trains
    members = train_arms("ddpg_schedule", base, arms, seeds, runs_folder(args), progress,
                         include_buffer=not args.no_buffer_checkpoint,
                         memory_fraction=args.memory_fraction)
    trained = {}
    for label, (a, alpha, runs) in members.items():
        entry = arm_entry(a, alpha, runs, [read_metrics(os.path.join(f, "metrics.jsonl")) for f in runs], {}, label)
        ends = np.asarray([end_return(c) for c in entry["curves"]], np.float64)
        mean, lo, hi = bootstrap_ci(ends[:, None])
        entry["end_return"] = {"per_seed": ends.tolist(), "mean": float(mean[0]), "ci_low": float(lo[0]),
                               "ci_high": float(hi[0])}
        trained[label] = entry
    # Calls into one --out may run at the same time (one schedule per process on a shared card), so the
    # summary is read again and written under a lock: each call adds its arms to whatever is there by then.
    from arjax.folder_lock import LOCK_NAME, held_lock
    with held_lock(os.path.join(args.out, LOCK_NAME)):  # the lock file's name is the one .gitignore lists
        kept = kept_summary(path, plan, device)
        summary = {"experiment": "ddpg_schedule", **plan, "device": device, "arms": {},
                   "commands": list(dict.fromkeys((kept or {}).get("commands", []) + [command]))}
        previous = (kept or {}).get("arms", {})
        for a in all_arms:  # in the order of --rounds, this call's entries replacing earlier ones
            if a.label in trained or a.label in previous:
                summary["arms"][a.label] = trained.get(a.label, previous.get(a.label))
        if len(summary["arms"]) == len(all_arms):
            summary["chosen"] = choose(summary["arms"])
        write_json_atomic(path, summary)
    for label, e in summary["arms"].items():
        progress(f"[ddpg_schedule] {label}: end return {e['end_return']['mean']:.0f} "
                 f"[{e['end_return']['ci_low']:.0f}, {e['end_return']['ci_high']:.0f}], "
                 f"{e['critic_updates'][0]:,} critic updates")
    missing = [a.label for a in all_arms if a.label not in summary["arms"]]
    progress(f"[ddpg_schedule] chosen: {summary['chosen']['label']}" if summary.get("chosen") else
             f"[ddpg_schedule] still to train: {', '.join(missing)}")
    progress(f"[ddpg_schedule] wrote {path}")
    return summary


def parser():
    p = common_parser("python -m experiments.ddpg_schedule", __doc__, "results/ddpg_schedule")
    p.add_argument("--env", default="hopper")
    p.add_argument("--rounds", default=None,
                   help="comma-separated update rounds per vectorised step (default: the preset's x 1, 4 and 11)")
    p.add_argument("--explorations", default="param",
                   help="comma-separated exploration schemes, each searched at every --rounds (default: param, "
                        "the paper's baseline)")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)

    def run() -> int:
        search(args, argv)
        return 0
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
