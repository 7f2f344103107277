"""An env of brax's registry beyond the paper's seven trains: a few steps of PR on reacher."""

import math

from arjax.config import CPU, validate
from arjax.run_io import read_metrics
from arjax.runner import run


def test_reacher_trains_a_few_steps(tmp_path):
    # spring: the check is about the plumbing (sizes, mass scaling, resets), and it compiles fast
    c = validate(CPU.replace(env="reacher", backend="spring", num_envs=4, batch_size=16, hidden=(8, 8),
                             steps_per_epoch=5, learning_starts=16, total_steps=56, episode_length=20, eval_envs=2,
                             param_groups=2, replay_capacity=256, ratio=1, checkpoint_every=0, eval_every=0))
    run(c, str(tmp_path / "r"), progress=lambda s: None)
    rows = read_metrics(str(tmp_path / "r" / "metrics.jsonl"))
    assert [r["epoch"] for r in rows] == list(range(1, c.epochs + 1)) and rows[-1]["grad_steps"] > 0
    assert all(math.isfinite(r["training/critic_loss"]) for r in rows)
    assert (tmp_path / "r" / "policy.npz").exists()
