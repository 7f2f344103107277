"""The Hopper ablation (the paper's Fig. 1 and appendix): PR and NR over alpha x N x exploration.

    python -m experiments.hopper_ablation [--full] [--seeds 3] [--steps 5e6]
        [--methods pr,nr] [--ratios 1,2,5,10,20] [--explorations none,ou,param] [--alphas 0,0.1]

Default (reduced) grid: alpha in {0, 0.01, 0.05, 0.1, 0.15, 0.2} x N = 10 x parameter noise, PR and NR.
``--full``: alpha x N in {1, 2, 5, 10, 20} x exploration in {none, ou, param}, PR and NR, 5 seeds. The
paper's grid is alpha in {0.01, ..., 0.2} and N in {2, 5, 10, 20}; alpha 0 adds each arm's non-robust twin
on the same schedule, and N 1 the ratio of NR's main runs. ``--methods``, ``--ratios``, ``--explorations``
and ``--alphas`` replace one axis of the grid (e.g. N at alpha 0.1 alone: ``--ratios 1,2,5,10,20
--alphas 0.1``); the alpha figure and the check of PR's best alpha need two alphas or more.
The whole grid (methods x explorations x N x alphas x seeds) trains as one vmapped program: each member
carries its own criterion, exploration, N and alpha (experiments.common.fuse_criteria). Writes
``results/hopper_ablation/``: summary.json, ``alpha_ablation.png`` (nominal return vs alpha, one line
per method/N/exploration, 95% CI over seeds) and the evaluation grids (see experiments/common.py).
"""

from __future__ import annotations

import os
import sys

from arjax.config import EXPLORATIONS, ConfigError
from arjax.run_io import split_member_label
from experiments.common import (arm, base_config, command_line, common_parser, main_guard, parse_choices,
                                parse_counts, print_plan, run_experiment, runs_folder, select_arms)

ALPHAS = (0.0, 0.01, 0.05, 0.1, 0.15, 0.2)
METHODS = ("pr", "nr")


def arms(full: bool, methods=METHODS, ratios=None, explorations=None, alphas=ALPHAS):
    """The grid's arms: ``full`` or the reduced one, with any axis given replacing its default."""
    ratios = ratios or ((1, 2, 5, 10, 20) if full else (10,))
    explorations = explorations or (("none", "ou", "param") if full else ("param",))
    return [arm(f"{m.upper()} N={n} {x}", alphas=alphas, alpha_axis=True, method=m, ratio=n, exploration=x)
            for m in methods for n in ratios for x in explorations]


# Every arm the command can train, for experiments.assemble: calls split over the alphas or the arms merge.
ARMS = arms(full=True)


def parse_alphas(text: str) -> tuple:
    """``--alphas``: distinct numbers (arjax.sweep.parse_floats), each a probability or mixture weight in [0, 1]."""
    from arjax.sweep import parse_floats
    alphas = tuple(parse_floats(text, "alphas"))
    if any(not 0 <= a <= 1 for a in alphas):
        raise ConfigError(f"alphas={text!r}: a comma-separated list of distinct numbers in [0, 1]")
    return alphas


def ablation_table(summary: dict) -> dict:
    """{arm: {alphas, mean, ci_low, ci_high}} of the nominal return, for plots.plot_alpha_ablation."""
    table = {}
    for label, entry in summary["arms"].items():
        name = split_member_label(label)[0]
        row = table.setdefault(name, {"alphas": [], "mean": [], "ci_low": [], "ci_high": []})
        row["alphas"].append(entry["alpha"])
        for k in ("mean", "ci_low", "ci_high"):
            row[k].append(entry["nominal"][k])
    return table


def figures(summary: dict, out: str) -> None:
    """``out/alpha_ablation.png`` where an arm has two alphas or more (a line needs two points)."""
    from arjax.plots import plot_alpha_ablation
    table = ablation_table(summary)
    if any(len(row["alphas"]) > 1 for row in table.values()):
        plot_alpha_ablation(table, os.path.join(out, "alpha_ablation.png"))


def main(argv=None) -> int:
    p = common_parser("python -m experiments.hopper_ablation", __doc__, "results/hopper_ablation")
    p.add_argument("--full", action="store_true", help="N in {2,5,10,20} x exploration in {none,ou,param}, 5 seeds")
    p.add_argument("--env", default="hopper")
    p.add_argument("--methods", default=None, help="comma-separated, of pr, nr (default both)")
    p.add_argument("--ratios", default=None, help="the Ns, e.g. 1,2,5,10,20 (default 10, or --full's)")
    p.add_argument("--explorations", default=None, help=f"of {', '.join(EXPLORATIONS)} (default param, or --full's)")
    p.add_argument("--alphas", default=None, help="default " + ",".join(f"{a:g}" for a in ALPHAS))
    args = p.parse_args(argv)
    if args.full and args.seeds == p.get_default("seeds"):
        args.seeds = 5

    def go():
        base = base_config(args, args.env)
        grid = arms(args.full, parse_choices(args.methods, "methods", METHODS) if args.methods else METHODS,
                    parse_counts(args.ratios, "ratios") if args.ratios else None,
                    parse_choices(args.explorations, "explorations", EXPLORATIONS) if args.explorations else None,
                    parse_alphas(args.alphas) if args.alphas else ALPHAS)
        chosen = select_arms(grid, args.arms)
        if print_plan(args, "hopper_ablation", {args.env: base}, chosen):
            return 0
        runs = runs_folder(args)
        summary = run_experiment("hopper_ablation", base, chosen, list(range(args.seeds)), runs, args.out,
                                 ("mass",), args.eval_episodes,
                                 command=command_line("experiments.hopper_ablation", argv),
                                 include_buffer=not args.no_buffer_checkpoint,
                                 memory_fraction=args.memory_fraction)
        figures(summary, args.out)
        return 0

    return main_guard(go)


if __name__ == "__main__":
    sys.exit(main())
