"""The benchmark's evaluation timing: with --eval-progress it runs the same grid through the progress
callback evaluate_runs uses, so the two rows differ only by that callback."""

import json
import os

from arjax.bench import evaluation_timing
from arjax.config import CPU, validate
from arjax.envs import make_vec_env


def test_evaluation_timing_with_and_without_the_progress_callback():
    # spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
    config = validate(CPU.replace(env="inverted_pendulum", hidden=(8, 8), episode_length=20, num_envs=2,
                                  batch_size=8, learning_starts=8, eval_envs=2, param_groups=2, backend="spring"))
    env = make_vec_env("inverted_pendulum", config.backend, 20)
    plain = evaluation_timing(config, env, seeds=2, episodes=1, grids=("mass",))
    reported = evaluation_timing(config, env, seeds=2, episodes=1, grids=("mass",), with_progress=True)
    assert plain["episodes"] == reported["episodes"] == 2 * 21
    assert (plain["progress"], plain["progress_lines"]) == (False, 0)
    assert (reported["progress"], reported["progress_lines"]) == (True, 10)  # one line per tenth of the steps


def test_normalizer_timing_times_both_normalisers():
    from arjax.bench import normalizer_timing
    got = normalizer_timing(rows=8, dims=(3,), repeats=1, calls=2)
    assert set(got) == {3} and set(got[3]) == {"arjax", "brax"} and all(t > 0 for t in got[3].values())


def test_replay_layouts_compile_to_the_collectives_they_claim():
    """Over 2 forced CPU devices, today's ring insert gathers the env-split rows; the slots x envs insert
    writes each env's row where it lives, with no collective. Both samples combine the devices' rows."""
    import subprocess
    import sys
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu",
               JAX_COMPILATION_CACHE_DIR=os.environ.get("JAX_COMPILATION_CACHE_DIR", "/tmp/arjax-jax-cache") + "-2devices")
    code = ("from arjax.bench import replay_layout_timing; import json; "
            "print(json.dumps(replay_layout_timing(num_envs=8, capacity=64, batch=4, repeats=1, calls=2)))")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    ring, slots = got["ring, split along rows"], got["slots x envs, split along envs"]
    assert ring["insert_collectives"]["all-gather"] > 0 and not any(slots["insert_collectives"].values())
    assert all(sum(r["sample_collectives"].values()) > 0 for r in (ring, slots))
    assert ring["devices"] == slots["devices"] == 2 and ring["insert_us"] > 0 < slots["sample_us"]


def test_replay_layout_on_one_device_is_a_one_line_error(capsys):
    from arjax.bench import main
    assert main(["--num-envs", "", "--replay-layout"]) == 2
    assert "needs 2 or more devices" in capsys.readouterr().err


def test_checkpoint_timing_saves_and_restores_the_whole_state(tmp_path, monkeypatch):
    import jax
    import numpy as np

    from arjax.bench import checkpoint_timing
    from arjax.train import make_trainer
    monkeypatch.chdir(tmp_path)
    config = validate(CPU.replace(env="inverted_pendulum", backend="spring", num_envs=4, batch_size=32,
                                  hidden=(16, 16), replay_capacity=1000, eval_envs=2, param_groups=2))
    r = checkpoint_timing(config, repeats=1)
    abstract = jax.eval_shape(make_trainer(config).init, jax.random.PRNGKey(0))
    size = sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(abstract))
    replay = sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(abstract.buffer))
    assert r["state_mib"] * 2**20 == size and r["replay_mib"] * 2**20 == replay
    assert 0 < r["save_s"] and 0 < r["restore_s"]
    assert os.listdir(tmp_path) == []  # its temporary checkpoints are removed
