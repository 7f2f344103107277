"""The paper's experiments, one command each, writing under ``results/<figure>/``:

    python -m experiments.hopper_ablation [--full]     # Fig. 1 and appendix: alpha x N x exploration, PR and NR
    python -m experiments.domains [--envs hopper,...]  # Fig. 2 and appendix: DDPG / NR / PR on the 7 domains,
                                                       # mass and noise-probability robustness of the same runs
    python -m experiments.deeper                       # Section 6.3: off-policy action robustness, MaxMin vs MinMax
    python -m experiments.baselines                    # rivals the paper lacks: domain randomisation, noisy DDPG
    python -m experiments.report                       # RESULTS.md from every results/*/summary.json

Each takes --seeds, --steps, --preset, --num-envs, --eval-episodes, --out and --runs (see common.py).
"""
