"""Rivals the paper lacks: domain-randomised DDPG (each env's relative mass re-drawn from U(0.5, 2)
at every reset) and DDPG trained under the same alpha of uniform random action noise (w.p. 0.1 the
executed action is U(-1, 1)), next to plain DDPG and PR-DDPG (alpha 0.1, N 10, parameter noise).

    python -m experiments.baselines [--envs hopper] [--seeds 3] [--steps 5e6]

Writes ``results/baselines/<env>/`` (see experiments/common.py).
"""

from __future__ import annotations

import sys

from arjax.config import DOMAIN_RANDOMISATION
from experiments.common import arm, main_guard, per_env_parser, run_per_env

# Runs over --envs (run_per_env): its summaries are named per env (experiments.common.summary_name).
PER_ENV = True

ARMS = (
    arm("DDPG", alphas=(0.0,), method="baseline", exploration="param"),
    arm("DDPG domain-randomised", alphas=(0.0,), method="baseline", exploration="param",
        mass_range=DOMAIN_RANDOMISATION),
    arm("DDPG random-action noise 0.1", alphas=(0.0,), method="baseline", exploration="param",
        train_action_noise_prob=0.1),
    arm("PR a=0.1 N=10", method="pr", exploration="param", ratio=10),
)


def main(argv=None) -> int:
    p = per_env_parser("python -m experiments.baselines", __doc__, "results/baselines", "hopper")
    args = p.parse_args(argv)
    return main_guard(lambda: run_per_env("baselines", args, ARMS, argv))


if __name__ == "__main__":
    sys.exit(main())
