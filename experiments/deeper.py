"""Diving deeper (the paper's Section 6.3): off-policy action robustness (act with the actor alone,
learn the robust criterion) and MaxMin vs MinMax (N adversary updates per actor update, ``flipped``).

    python -m experiments.deeper [--env hopper] [--methods pr,nr] [--seeds 3] [--steps 5e6]

Arms per method: the MinMax run (PR: parameter noise; NR: OU noise; alpha 0.1, N 10 for both, since
with N = 1 MaxMin would only reorder one actor and one adversary update), its off-policy twin, and its
MaxMin twin. Writes ``results/deeper/`` (see
experiments/common.py).
"""

from __future__ import annotations

import sys

from arjax.config import ConfigError
from experiments.common import (add_concurrent_option, arm, base_config, command_line, common_parser, main_guard,
                                print_plan, run_experiment, runs_folder, select_arms)

SETTINGS = {"pr": {"exploration": "param", "ratio": 10}, "nr": {"exploration": "ou", "ratio": 10}}


def arms(methods):
    out = []
    for m in methods:
        s = SETTINGS[m]
        name = f"{m.upper()} a=0.1 N={s['ratio']}"
        out += [arm(name, method=m, **s),
                arm(f"{name} off-policy", method=m, off_policy=True, **s),
                arm(f"{name} MaxMin", method=m, flipped=True, **s)]
    return out


ARMS = tuple(arms(tuple(SETTINGS)))  # every arm; --methods picks among them


def main(argv=None) -> int:
    p = common_parser("python -m experiments.deeper", __doc__, "results/deeper")
    p.add_argument("--env", default="hopper")
    p.add_argument("--methods", default="pr,nr")
    add_concurrent_option(p)
    args = p.parse_args(argv)

    def go():
        methods = [m for m in args.methods.split(",") if m]
        if not methods or any(m not in SETTINGS for m in methods):
            raise ConfigError(f"methods={args.methods!r}: each method must be pr or nr")
        base = base_config(args, args.env)
        runs = runs_folder(args)
        chosen = select_arms(arms(methods), args.arms)
        if print_plan(args, "deeper", {args.env: base}, chosen):
            return 0
        if args.concurrent:
            from experiments.concurrent import run_concurrently
            return run_concurrently("deeper", args, argv, {args.env: base}, chosen, per_env=False)
        run_experiment("deeper", base, chosen, list(range(args.seeds)), runs, args.out, ("mass", "noise"),
                       args.eval_episodes, command=command_line("experiments.deeper", argv),
                       include_buffer=not args.no_buffer_checkpoint,
                       memory_fraction=args.memory_fraction)
        return 0

    return main_guard(go)


if __name__ == "__main__":
    sys.exit(main())
