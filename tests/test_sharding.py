"""Scale-out over devices (faked on CPU with --xla_force_host_platform_device_count=2): a run whose envs
and replay are sharded over 2 devices, and a population split over them, equal their one-device runs."""

import os
import subprocess
import sys

CHILD = r"""
import jax, numpy as np
assert jax.device_count() == 2, jax.devices()
from arjax import checkpoint
from arjax.config import CPU, validate
from arjax.runner import run
from arjax.sweep import train_population
from arjax.train import make_trainer
out = sys.argv[1]
# spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
config = validate(CPU.replace(env="inverted_pendulum", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                              learning_starts=32, total_steps=72, episode_length=50, eval_envs=2, param_groups=2,
                              replay_capacity=1000, ratio=2, checkpoint_every=0, exploration="ou",
                              backend="spring"))
trainer = make_trainer(config)

def final(folder, cfg):
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    return checkpoint.restore(f"{folder}/checkpoints", abstract, cfg.digest())[0]

def close(a, b, what):
    # Sharding changes only the order of float additions (the gradient all-reduce), which RL feeds back
    # into its data: float32-level drift after these few updates, as for vmapped sweep members.
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5, err_msg=what)

# The reference is the one-device population: its members equal single runs (tests/test_sweep.py).
one = train_population(config, [0.3], [0, 1], f"{out}/pop1", progress=lambda s: None, devices=1)
said = []
two = train_population(config, [0.3], [0, 1], f"{out}/pop2", progress=said.append, devices=2)
assert any("split over 2 devices" in s for s in said), said
for member in one:
    x, y = final(*one[member]), final(*two[member])
    close((x.actor, x.critic, x.adversary), (y.actor, y.critic, y.adversary), f"member {member}")

said = []
run(config.replace(alpha=0.3), f"{out}/run", progress=said.append, devices=2)
assert any("sharded over 2 devices" in s for s in said), said
ref, got = final(*one[(0.3, 0)]), final(f"{out}/run", config.replace(alpha=0.3))
close((ref.actor, ref.critic, ref.adversary, ref.obs_stats), (got.actor, got.critic, got.adversary, got.obs_stats),
      "single run")
np.testing.assert_array_equal(np.asarray(ref.env_steps), np.asarray(got.env_steps))
print("SHARDING OK")
"""


def test_sharded_runs_equal_one_device(tmp_path):
    # JAX leaves the host device count out of its cache key: a 2-device process gets its own cache folder,
    # so one-device runs never load what it compiled.
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu",
               JAX_COMPILATION_CACHE_DIR=os.environ["JAX_COMPILATION_CACHE_DIR"] + "-2devices")
    proc = subprocess.run([sys.executable, "-c", "import sys\n" + CHILD, str(tmp_path)], capture_output=True,
                          text=True, timeout=900, env=env)
    assert proc.returncode == 0 and "SHARDING OK" in proc.stdout, proc.stderr[-3000:]
