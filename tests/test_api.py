"""The Python API: README's example runs as written, importing arjax loads no JAX, and load_policy gives the
trainer's deterministic actions bit for bit from the exported file alone."""

import os
import re
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def readme_example() -> str:
    text = open(os.path.join(ROOT, "README.md")).read()
    section = text[text.index("## Python API"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example_runs_and_load_policy_matches_the_trainer(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(compile(readme_example(), "README.md", "exec"), scope)
    run, policy, results, curve = scope["run"], scope["policy"], scope["results"], scope["curve"]
    assert len(curve) == len(run.metrics) == run.config.epochs and curve[-1][0] == run.last["env_steps"]
    assert os.path.isfile(tmp_path / "results" / "api-demo" / "eval_custom.json")
    assert len(next(iter(results["custom"]["methods"].values()))["seeds"]) == 1

    # The exported policy's actions are the trainer's, computed from the checkpoint's actor.
    import jax
    from arjax import checkpoint
    from arjax.grid import make_policy
    from arjax.train import make_trainer
    trainer = make_trainer(run.config)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    state, epoch, _ = checkpoint.restore(os.path.join(run.folder, "checkpoints"), abstract, run.config.digest())
    obs = np.random.default_rng(1).normal(size=(16, trainer.env.obs_size)).astype(np.float32) * 3
    reference = jax.jit(make_policy(trainer.env, run.config))((state.actor, state.obs_stats), obs, None)
    np.testing.assert_array_equal(np.asarray(policy.act(obs)), np.asarray(reference))
    assert policy.epoch == epoch and policy.source.endswith("policy.npz")
    assert float(np.abs(np.asarray(reference)).max()) > 0


def test_importing_arjax_imports_no_jax():
    code = "import sys, arjax; arjax.Config; arjax.PRESETS; assert 'jax' not in sys.modules, 'jax loaded'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_console_script_dispatches_to_each_command_line(capsys):
    from arjax.cli import main
    assert main(["train", "--alpha", "2"]) == 2
    assert "alpha" in capsys.readouterr().err
    assert main(["sweep", "--alphas", "0.1,,0.2", "--out", "x"]) == 2
    assert "empty element" in capsys.readouterr().err
    assert main(["fly"]) == 2 and "unknown command" in capsys.readouterr().err
    assert main([]) == 2 and "usage: arjax" in capsys.readouterr().out


def test_train_and_evaluate_are_modules_and_api_functions():
    import arjax
    import arjax.evaluate as evaluate_module
    import arjax.train as train_module
    assert arjax.train is train_module and hasattr(train_module, "make_trainer") and callable(arjax.train)
    assert arjax.evaluate is evaluate_module and hasattr(evaluate_module, "evaluate_runs") and callable(arjax.evaluate)
