"""A 2 alpha x 2 seed sweep is one program whose members match the same configs run alone."""

import json
import subprocess
import sys

import jax
import numpy as np
import pytest

from arjax.config import CPU, validate
from arjax.sweep import plan_chunks, summarise, train_population
from arjax.train import make_trainer

TINY = validate(CPU.replace(env="inverted_pendulum", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                            learning_starts=32, total_steps=72, episode_length=50, eval_envs=2, param_groups=2,
                            replay_capacity=1000, ratio=2, checkpoint_every=0, exploration="ou"))


def test_sweep_is_one_program_and_matches_single_runs(tmp_path):
    traces = {}
    folders = train_population(TINY, [0.0, 0.3], [0, 1], str(tmp_path), progress=lambda s: None,
                               trace_counter=traces)
    assert TINY.epochs == 2
    assert traces == {"start": 1, "epoch": 1}, traces  # one trace (one compile) for all four members
    summary = summarise({TINY.ratio: folders}, str(tmp_path))
    assert (tmp_path / "alpha_ablation.png").stat().st_size > 1000
    assert set(summary["ablation"]["N=2"]["alphas"]) == {0.0, 0.3}
    # Member (alpha 0.3, seed 1) against the same config trained alone.
    from arjax import checkpoint
    folder, cfg = folders[(0.3, 1)]
    trainer = make_trainer(cfg)
    k_init, _ = jax.random.split(jax.random.PRNGKey(1))
    ts = jax.jit(trainer.prefill)(jax.jit(trainer.init)(k_init, 0.3))
    epoch = jax.jit(trainer.epoch)
    for _ in range(cfg.epochs):
        ts, _ = epoch(ts)
    member, _, _ = checkpoint.restore(f"{folder}/checkpoints", jax.eval_shape(trainer.init, k_init), cfg.digest())
    # vmapped and unbatched kernels may round differently in float32, and RL feeds rounding back into
    # the data, so the comparison allows float32-level drift after these few updates.
    for a, b in zip(jax.tree.leaves((ts.actor, ts.critic, ts.adversary)),
                    jax.tree.leaves((member.actor, member.critic, member.adversary))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(ts.env_steps), np.asarray(member.env_steps))
    # Different alphas really produce different members.
    other, _, _ = checkpoint.restore(f"{folders[(0.0, 1)][0]}/checkpoints", jax.eval_shape(trainer.init, k_init),
                                     folders[(0.0, 1)][1].digest())
    assert not np.allclose(jax.tree.leaves(other.adversary)[0], jax.tree.leaves(member.adversary)[0])
    rows = [json.loads(l) for l in open(f"{folder}/metrics.jsonl")]
    assert len(rows) == 2 and "eval/return" in rows[-1]


def test_plan_chunks():
    assert plan_chunks(25, 10, 1000) == 25
    assert plan_chunks(25, 10, 100) == 9  # 3 equal chunks of 9 (the last padded)
    assert plan_chunks(3, 10, 5) == 1


@pytest.mark.parametrize("args,needle", [(["--alphas", "0.1,1.5"], "alpha"), (["--alphas", ""], "alphas"),
                                         (["--alphas", "0.1,x"], "alphas"), (["--seeds", "0"], "seeds"),
                                         (["--ratios", "0"], "ratio")])
def test_bad_sweep_inputs_fail_fast(args, needle, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "arjax.sweep", "--out", str(tmp_path / "s"), *args],
                          capture_output=True, text=True, timeout=120,
                          env={"JAX_PLATFORMS": "cpu", "JAX_LOG_COMPILES": "1", "PATH": "/usr/bin:/bin"})
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 2 and len(errors) == 1 and needle in errors[0], proc.stderr
    assert "Compiling" not in proc.stderr
