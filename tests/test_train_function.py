"""Trainer.train, the whole run as one jittable, vmappable function, ends where the host loop's run ends."""

import jax
import numpy as np

from arjax import checkpoint
from arjax.run_io import read_metrics
from arjax.runner import run
from arjax.train import make_trainer
from tiny_runner import TINY


def test_train_function_equals_the_host_loop_and_vmaps_over_seeds(tmp_path):
    c = TINY.replace(checkpoint_every=0, eval_every=0)
    trainer = make_trainer(c)
    run(c, str(tmp_path / "r"), progress=lambda s: None)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    hosted, epoch, _ = checkpoint.restore(str(tmp_path / "r" / "checkpoints"), abstract, c.digest())
    assert epoch == c.epochs
    seeds = jax.vmap(jax.random.PRNGKey)(np.arange(2))
    final, metrics = jax.jit(jax.vmap(trainer.train))(seeds)  # seeds 0 and 1 as one program
    seed0 = jax.tree.map(lambda x: x[0], final)
    for name in ("actor", "adversary", "critic", "obs_stats"):
        for a, b in zip(jax.tree.leaves(getattr(hosted, name)), jax.tree.leaves(getattr(seed0, name))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6, err_msg=name)
    assert int(seed0.env_steps) == int(hosted.env_steps) and int(seed0.grad_steps) == int(hosted.grad_steps)
    rows = read_metrics(str(tmp_path / "r" / "metrics.jsonl"))
    np.testing.assert_allclose(np.asarray(metrics["training/critic_loss"])[0],
                               [r["training/critic_loss"] for r in rows], rtol=1e-5)
    other = jax.tree.leaves(jax.tree.map(lambda x: x[1], final).actor)
    assert any(not np.allclose(np.asarray(a), np.asarray(b)) for a, b in zip(other, jax.tree.leaves(seed0.actor)))
