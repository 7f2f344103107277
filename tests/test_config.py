"""Every bad input gives a one-line error naming the field, before JAX compiles anything."""

import subprocess
import sys

import pytest

from arjax.config import PRESETS, Config, ConfigError, validate

BAD = [
    ("alpha", 1.5), ("alpha", -0.1), ("ratio", 0), ("env", "pong"), ("method", "minimax"),
    ("exploration", "gaussian"), ("backend", "physx"), ("num_envs", 0), ("total_steps", 0),
    ("batch_size", 0), ("gamma", 1.0), ("tau", 0.0), ("mass_scale", 0.0), ("mass_range", (2.0, 1.0)),
    ("train_action_noise_prob", 1.5), ("param_groups", 3), ("hidden", ()), ("activation", "sigmoid"),
    ("critic_lr", 0.0), ("replay_capacity", 8), ("steps_per_epoch", 0), ("param_adapt", 1.0),
]


@pytest.mark.parametrize("field,value", BAD)
def test_validate_names_the_field(field, value):
    base = Config(num_envs=16, param_groups=4, replay_capacity=1000, batch_size=64)
    with pytest.raises(ConfigError, match=field):
        validate(base.replace(**{field: value}))


def test_batch_larger_than_replay():
    with pytest.raises(ConfigError, match="batch_size"):
        validate(Config(num_envs=4, param_groups=1, replay_capacity=100, batch_size=200))


def test_swimmer_needs_generalized():
    assert validate(Config(env="swimmer", num_envs=4, param_groups=1)).resolved_backend == "generalized"
    with pytest.raises(ConfigError, match="backend"):
        validate(Config(env="swimmer", backend="mjx", num_envs=4, param_groups=1))


def test_presets_are_valid_and_roundtrip():
    for name, preset in PRESETS.items():
        validate(preset)
        assert Config.from_dict(preset.to_dict()) == preset, name
        assert Config.from_dict(preset.to_dict()).digest() == preset.digest()


CLI_BAD = [
    (["--alpha", "2"], "alpha"), (["--env", "pong"], "env"), (["--ratio", "0"], "ratio"),
    (["--num-envs", "0"], "num_envs"), (["--steps", "0"], "total_steps"), (["--exploration", "x"], "exploration"),
]


@pytest.mark.parametrize("args,field", CLI_BAD)
def test_cli_rejects_before_compiling(args, field, tmp_path):
    # JAX_LOG_COMPILES would print a line per compiled computation: none may appear.
    proc = subprocess.run([sys.executable, "-m", "arjax.train", "--out", str(tmp_path / "run"), *args],
                          capture_output=True, text=True, timeout=120,
                          env={"JAX_PLATFORMS": "cpu", "JAX_LOG_COMPILES": "1", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and field in lines[0], proc.stderr
    assert "Compiling" not in proc.stderr and "Finished tracing" not in proc.stderr
    assert not (tmp_path / "run").exists()


def test_cli_refuses_an_occupied_run_folder(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text('{"digest": "someone-else"}')
    proc = subprocess.run([sys.executable, "-m", "arjax.train", "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=120, env={"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2 and "--resume" in proc.stderr


@pytest.mark.parametrize("module", ["arjax.train", "arjax.sweep"])
def test_a_platform_that_cannot_start_is_one_line(module, tmp_path):
    import importlib.util
    if importlib.util.find_spec("jax_cuda12_plugin") or importlib.util.find_spec("jax_cuda13_plugin"):
        pytest.skip("a CUDA jaxlib is installed here, so JAX_PLATFORMS=cuda may well start")
    proc = subprocess.run([sys.executable, "-m", module, "--out", str(tmp_path / "run")], capture_output=True,
                          text=True, timeout=120, env={"JAX_PLATFORMS": "cuda", "PATH": "/usr/bin:/bin"})
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith("error: JAX could not start the cuda backend") and "JAX_PLATFORMS" in lines[0]


def test_help_groups_every_config_field_and_shows_its_default():
    import dataclasses

    from arjax.cli import CONFIG_GROUPS
    from arjax.runner import build_parser
    grouped = [n for names in CONFIG_GROUPS.values() for n in names]
    assert sorted(grouped) == sorted(f.name for f in dataclasses.fields(Config)) and len(set(grouped)) == len(grouped)
    text = build_parser().format_help()
    assert all(title + ":" in text for title in CONFIG_GROUPS)
    assert "default: fast 1024, cpu 32" in text and "default 0.99" in text  # num_envs, gamma


def test_every_command_maps_errors_to_one_line_and_one_exit_status(capsys):
    """arjax.cli.run_command: bad input 2, a failed run 1, SIGTERM 143 with the resume hint only where
    there is something to resume; any other error is a bug and keeps its traceback."""
    from arjax.checkpoint import CheckpointError
    from arjax.cli import run_command
    from arjax.config import ConfigError
    from arjax.export import ExportError
    from arjax.grid import EvaluationError
    from arjax.stopping import Stopped

    def raising(exc):
        def body():
            raise exc
        return body

    cases = [(ConfigError("bad field"), 2), (EvaluationError("bad grid"), 2), (CheckpointError("damaged"), 1),
             (ExportError("truncated"), 1), (FloatingPointError("nan"), 1), (OSError(28, "No space left"), 1)]
    for exc, status in cases:
        assert run_command(raising(exc)) == status, exc
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: "), err
    assert run_command(raising(Stopped("stopped after epoch 3")), "; resume") == 143
    assert capsys.readouterr().err == "stopped after epoch 3; resume\n"
    assert run_command(raising(Stopped("nothing yet", resumable=False)), "; resume") == 143
    assert capsys.readouterr().err == "nothing yet\n"
    with pytest.raises(KeyError):
        run_command(raising(KeyError("a bug")))
    assert run_command(lambda: 0) == 0
