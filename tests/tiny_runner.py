"""The tiny single-run config of tests/test_resume.py and tests/test_reliability.py. It is one object so that
the two files compile the same programs; they run on one xdist worker (conftest.py), so the second file's
compiles come from that worker's cache."""

import dataclasses

from arjax.config import CPU, Config, validate
from arjax.cli import config_flag

# spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
TINY = validate(CPU.replace(env="inverted_pendulum", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                            learning_starts=32, total_steps=112, episode_length=50, eval_envs=2, param_groups=2,
                            replay_capacity=1000, ratio=2, checkpoint_every=1, exploration="param",
                            param_interval=3, eval_every=1, backend="spring"))


def cli_flags(config: Config) -> list:
    """``python -m arjax.train`` flags that rebuild ``config`` over the cpu preset: a CLI test runs the
    config a library test compiled, so it reuses those programs."""
    flags = ["--preset", "cpu"]
    for f in dataclasses.fields(Config):
        value = getattr(config, f.name)
        if value == getattr(CPU, f.name):
            continue
        flag = config_flag(f.name)
        if isinstance(value, bool):
            flags.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, tuple):
            flags += [flag, ",".join(str(v) for v in value)]
        else:
            flags += [flag, str(value)]
    return flags
