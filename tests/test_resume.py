"""A run stopped after an epoch and resumed from its checkpoint ends bit-identical to one uninterrupted."""

import jax
import numpy as np

from arjax import checkpoint
from arjax.config import CPU, validate
from arjax.runner import read_metrics, run
from arjax.train import make_trainer

TINY = validate(CPU.replace(env="inverted_pendulum", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                            learning_starts=32, total_steps=112, episode_length=50, eval_envs=2, param_groups=2,
                            replay_capacity=1000, ratio=2, checkpoint_every=1, exploration="param",
                            param_interval=3, eval_every=1))


def final_state(folder, config):
    trainer = make_trainer(config)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(config.seed))
    return checkpoint.restore(f"{folder}/checkpoints", abstract, config.digest())[0]


def test_resume_is_bit_identical(tmp_path):
    assert TINY.epochs == 4
    run(TINY, str(tmp_path / "whole"), progress=lambda s: None)
    run(TINY, str(tmp_path / "split"), progress=lambda s: None, max_epochs=2)  # "killed" after epoch 2
    run(TINY, str(tmp_path / "split"), resume=True, progress=lambda s: None)
    a, b = final_state(tmp_path / "whole", TINY), final_state(tmp_path / "split", TINY)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    rows_a = read_metrics(str(tmp_path / "whole" / "metrics.jsonl"))
    rows_b = read_metrics(str(tmp_path / "split" / "metrics.jsonl"))
    assert [r["epoch"] for r in rows_b] == [1, 2, 3, 4]
    assert [r["eval/return"] for r in rows_a] == [r["eval/return"] for r in rows_b]
    assert [r["training/critic_loss"] for r in rows_a] == [r["training/critic_loss"] for r in rows_b]


def test_resume_without_buffer_refills(tmp_path):
    run(TINY, str(tmp_path / "r"), progress=lambda s: None, max_epochs=1, include_buffer=False)
    said = []
    run(TINY, str(tmp_path / "r"), resume=True, progress=said.append, max_epochs=2)
    assert any("without a replay buffer" in s for s in said)
    assert len(read_metrics(str(tmp_path / "r" / "metrics.jsonl"))) == 2
