"""The 7 domains (the paper's Fig. 2 and appendix): DDPG with parameter noise, NR-DDPG (OU noise,
alpha 0.1, N 1) and PR-DDPG (parameter noise, alpha 0.1, N 10), each evaluated on the mass grid and,
for the same runs, the noise-probability grid.

    python -m experiments.domains [--envs hopper,walker2d,...] [--seeds 3] [--steps 5e6]

Writes ``results/domains/<env>/`` per env (see experiments/common.py).
"""

from __future__ import annotations

import sys

from arjax.config import ENVS
from experiments.common import arm, main_guard, per_env_parser, run_per_env

# Runs over --envs (run_per_env): its summaries are named per env (experiments.common.summary_name).
PER_ENV = True

ARMS = (
    arm("DDPG", alphas=(0.0,), method="baseline", exploration="param"),
    arm("NR a=0.1 N=1", method="nr", exploration="ou", ratio=1),
    arm("PR a=0.1 N=10", method="pr", exploration="param", ratio=10),
)


def main(argv=None) -> int:
    p = per_env_parser("python -m experiments.domains", __doc__, "results/domains", ",".join(ENVS))
    args = p.parse_args(argv)
    return main_guard(lambda: run_per_env("domains", args, ARMS, argv))


if __name__ == "__main__":
    sys.exit(main())
