"""The paper's claims measured on equal terms, one domain at a time: PR (alpha 0.1, N 10, parameter
noise) and NR (alpha 0.1, N 1, OU noise) as in the paper, each beside its twin at alpha 0, which has
the same update schedule, nets and exploration and trains in the same vmapped program; DDPG on its own
tuned schedule (experiments.ddpg_schedule); and domain-randomised DDPG (mass re-drawn at every reset
from U(0.5, 2), the evaluation's mass range) on that schedule.

    python -m experiments.fair [--envs hopper,walker2d,...] [--seeds 5] [--steps 5e6] [--arms ...]

At alpha 0 both criteria are the non-robust one (tests/test_td3.py holds the critic target and the actor
gradient to it), so a twin differs from its robust arm only in alpha. The tuned schedule (rounds per step
and exploration) is read from ``results/ddpg_schedule/summary.json`` (``--ddpg-schedule``) unless
``--ddpg-rounds`` (and ``--ddpg-exploration``) give it.

Writes ``results/fair/<env>/`` per env (see experiments/common.py); experiments.report adds the IQM,
the relative robustness and the probability of improvement of each robust arm over each baseline.
"""

from __future__ import annotations

import json
import os
import sys
from typing import List, Optional, Tuple

from arjax.config import DOMAIN_RANDOMISATION, ENVS, EXPLORATIONS, Config, ConfigError
from experiments.common import Arm, arm, base_config, main_guard, parse_envs, per_env_parser, run_per_env

# Runs over --envs (run_per_env): its summaries are named per env (experiments.common.summary_name).
PER_ENV = True
DDPG_SCHEDULE = os.path.join("results", "ddpg_schedule", "summary.json")


# The budget rule reads the tuned DDPG's curve and needs 10 or more evaluations (experiments/report.py), which
# the inline probes (one a 1000-step window) give only past 10M env steps of 1024 envs; so that arm always
# evaluates separately, every 5 epochs: 10 evaluations at 5M env steps of the `fast` preset. DR-DDPG evaluates
# alike, so that the two baselines are one program (experiments.common.programs) evaluated the same way.
DDPG_EVALUATION = {"eval_inline": False, "eval_every": 5}


def arms_for(ddpg_rounds: int, ddpg_exploration: str = "param") -> List[Arm]:
    """The six arms, named as arjax.evaluate names their configs (experiments.assemble relies on it)."""
    return [
        arm("DDPG", alphas=(0.0,), method="baseline", exploration=ddpg_exploration, rounds_per_step=ddpg_rounds,
            **DDPG_EVALUATION),
        arm("DDPG domain-randomised", alphas=(0.0,), method="baseline", exploration=ddpg_exploration,
            rounds_per_step=ddpg_rounds, mass_range=DOMAIN_RANDOMISATION, **DDPG_EVALUATION),
        arm("NR a=0.0 N=1", alphas=(0.0,), method="nr", exploration="ou", ratio=1),
        arm("NR a=0.1 N=1", method="nr", exploration="ou", ratio=1),
        arm("PR a=0.0 N=10", alphas=(0.0,), method="pr", exploration="param", ratio=10),
        arm("PR a=0.1 N=10", method="pr", exploration="param", ratio=10),
    ]


def tuned_schedule(path: str = DDPG_SCHEDULE) -> Tuple[int, str]:
    """The update rounds per step and the exploration that experiments.ddpg_schedule chose, from its summary
    (a search of rounds alone chose parameter noise)."""
    summary = finished_search(path)
    return int(summary["chosen"]["rounds_per_step"]), summary["chosen"].get("exploration", "param")


def check_searched_setting(path: str, bases: List[Config]) -> None:
    """Refuses to train where the envs per member or the solver's iterations differ from the search's: rounds
    per step tuned at one batch and one physics say nothing about another."""
    summary = finished_search(path)
    searched = {"num_envs": summary.get("preset_num_envs"), "ls_iterations": summary.get("ls_iterations")}
    for base in bases:
        here = {"num_envs": base.num_envs, "ls_iterations": base.ls_iterations}
        if searched != here:
            raise ConfigError(f"the DDPG schedule in {path} was searched at {searched}, this call trains at {here}: "
                              "give the same --preset, --num-envs and --ls-iterations, or pass --ddpg-rounds")


def finished_search(path: str) -> dict:
    """experiments.ddpg_schedule's summary at ``path``, once it has chosen a schedule."""
    if not os.path.isfile(path):
        raise ConfigError(f"no tuned DDPG schedule at {path}: run python -m experiments.ddpg_schedule first, "
                          "or pass --ddpg-rounds")
    with open(path) as f:
        summary = json.load(f)
    if not summary.get("chosen"):
        raise ConfigError(f"the DDPG schedule search in {path} has not finished: run python -m "
                          "experiments.ddpg_schedule for its remaining arms, or pass --ddpg-rounds")
    return summary


def experiment_arms(ddpg_rounds: Optional[int] = None, schedule: str = DDPG_SCHEDULE,
                    ddpg_exploration: Optional[str] = None) -> List[Arm]:
    """The arms with the tuned schedule (experiments.assemble calls this with no arguments); ``ddpg_rounds``
    and ``ddpg_exploration`` override its parts (rounds alone: parameter noise)."""
    rounds, exploration = tuned_schedule(schedule) if ddpg_rounds is None else (ddpg_rounds, "param")
    return arms_for(rounds, ddpg_exploration or exploration)


def main(argv=None) -> int:
    p = per_env_parser("python -m experiments.fair", __doc__, "results/fair", ",".join(ENVS))
    p.set_defaults(seeds=5)
    p.add_argument("--ddpg-rounds", type=int, default=None,
                   help="DDPG's update rounds per vectorised step (default: the tuned one of --ddpg-schedule)")
    p.add_argument("--ddpg-exploration", default=None,
                   help="DDPG's exploration (default: the tuned one, or param with --ddpg-rounds)")
    p.add_argument("--ddpg-schedule", default=DDPG_SCHEDULE, help="experiments.ddpg_schedule's summary.json")
    args = p.parse_args(argv)

    def run() -> int:
        if args.ddpg_rounds is not None and args.ddpg_rounds < 1:
            raise ConfigError(f"ddpg_rounds={args.ddpg_rounds!r}: must be >= 1")
        if args.ddpg_exploration is not None and args.ddpg_exploration not in EXPLORATIONS:
            raise ConfigError(f"ddpg_exploration={args.ddpg_exploration!r}: must be one of {', '.join(EXPLORATIONS)}")
        if args.ddpg_rounds is None:
            check_searched_setting(args.ddpg_schedule, [base_config(args, env) for env in parse_envs(args.envs)])
        return run_per_env("fair", args, experiment_arms(args.ddpg_rounds, args.ddpg_schedule,
                                                         args.ddpg_exploration), argv)
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
