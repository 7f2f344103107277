"""CPU-only test settings, applied before JAX is imported anywhere: a persistent compilation cache in a
temp dir (so re-runs skip XLA compiles) and float64 available for the NumPy-reference comparisons.

The suite's time is XLA compiles, and the physics step is the largest part of every program. The tests of
the trainer, sweep, evaluation and checkpoint logic, which hold whatever the dynamics, run InvertedPendulum
on brax's spring pipeline: its programs compile in about half MJX's time on a CPU (docs/benchmarks-log.md). The env
tests, the learning test and the solver-fidelity tests keep MJX, the pipeline the project trains on."""

import json
import os
import subprocess
import sys
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Each pytest-xdist worker compiles into its own cache folder: no entry is ever read by one process while
# another writes or evicts it, and entries left by older layouts are never read. The root is pinned in the
# controller, so the workers it spawns derive their folders from the same one. (The worker aborts seen in
# fresh-clone runs happened inside jaxlib's executable serialization, not in a read: tests/suite.py.)
root = os.environ.setdefault("ARJAX_TEST_CACHE_ROOT", os.environ.get(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "arjax-jax-cache")))
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.join(root, "tests-" + os.environ.get("PYTEST_XDIST_WORKER", "main"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
# A size limit makes JAX lock the cache (filelock) around reads and writes, for the subprocesses a test
# starts beside its worker.
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(8 * 2**30))
os.environ.setdefault("MUJOCO_GL", "disable")
# The tests step tiny batches a few times, so LLVM's optimisation of each program and XLA's newer CPU fusion
# emitters cost more compile time than they save (docs/benchmarks-log.md, the test suite sections).
CHEAP_CODEGEN = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                 "--xla_cpu_use_fusion_emitters=false")
if CHEAP_CODEGEN not in os.environ.get("XLA_FLAGS", ""):  # the xdist workers inherit the controller's
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + CHEAP_CODEGEN).strip()


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def trained_pendulum(tmp_path_factory):
    """One short PR (alpha 0.1) InvertedPendulum run on CPU, shared by the learning and best-response
    tests (about a minute, in a child process: run_optimised). OU noise: in 8000 steps it learns more than
    parameter noise does (see the demo): seen 1000 from 6,200 steps on. Returns (run folder, config)."""
    from arjax.config import CPU, validate
    config = validate(CPU.replace(env="inverted_pendulum", method="pr", alpha=0.1, ratio=2, rounds_per_step=4,
                                  num_envs=4, batch_size=128, hidden=(64, 64), steps_per_epoch=50,
                                  learning_starts=400, total_steps=8000, eval_envs=4, param_groups=4,
                                  exploration="ou", checkpoint_every=0, eval_every=1))
    folder = str(tmp_path_factory.mktemp("pendulum") / "run")
    run_optimised(config, folder)
    return folder, config


RUN_CODE = """import json, sys
from arjax.config import Config
from arjax.runner import run
run(Config.from_dict(json.loads(sys.argv[1])), sys.argv[2], progress=lambda s: None)
"""


# The learning run's codegen: LLVM's first optimisation level without XLA's newer CPU fusion emitters took 0.79 of
# the default's wall time for that run, compile and updates together (docs/benchmarks-log.md).
TRAINING_CODEGEN = "--xla_backend_optimization_level=1 --xla_cpu_use_fusion_emitters=false"


def run_optimised(config, folder):
    """Train ``config`` into ``folder`` in a child process whose programs are compiled with LLVM's
    optimisation on (TRAINING_CODEGEN). The 22,800 updates of the learning run are the one place where the
    suite's cheap codegen loses: it compiles in about a third of the time but runs the updates about five
    times slower (docs/benchmarks-log.md)."""
    flags = os.environ.get("XLA_FLAGS", "").replace(CHEAP_CODEGEN, "")
    env = dict(os.environ, XLA_FLAGS=(flags + " " + TRAINING_CODEGEN).strip())
    done = subprocess.run([sys.executable, "-c", RUN_CODE, json.dumps(config.to_dict()), folder], env=env,
                          capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-3000:]


# Which tests share an xdist worker (tests/suite.py runs `--dist loadgroup`): each file is a group, as
# `--dist loadfile` would make it, except files that compile the same tiny trainer programs (tiny_runner.py's
# config), which share a worker and so its compilation cache (each worker has its own, above), and the two
# files whose tests each start two or more training processes: on one worker they never run at once, where
# side by side on 2 cores they had taken twice their time (docs/benchmarks-log.md).
SHARED_WORKER = {"test_resume.py": "tiny_runner", "test_reliability.py": "tiny_runner",
                 "test_distributed.py": "subprocesses", "test_concurrent.py": "subprocesses"}
# The groups that take longest on 2 cores, longest first (the durations of a fresh clone's `make test
# ARGS="--durations=0"`, docs/benchmarks-log.md). Handed out first, they leave the short groups to even out
# the two workers' ends; xdist's own order (the most tests first) had left two long groups for the end.
LONGEST_GROUPS = ("subprocesses", "test_sweep.py", "test_train.py", "test_experiments.py", "tiny_runner",
                  "test_envs.py", "test_evaluate.py")


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # xdist >= 3.6 reorders the groups unless told not to
        config.option.loadscopereorder = False


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            name = os.path.basename(str(item.fspath))
            item.add_marker(pytest.mark.xdist_group(SHARED_WORKER.get(name, name)))
    group = lambda item: item.get_closest_marker("xdist_group").args[0]
    rank = {name: i for i, name in enumerate(LONGEST_GROUPS)}
    items.sort(key=lambda item: rank.get(group(item), len(rank)))
