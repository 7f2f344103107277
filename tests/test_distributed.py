"""JAX's multi-controller runtime: two processes on localhost under jax.distributed, with one CPU device each.
A sweep: each process trains its slice of the members (the slicing and the merge are those of --shard,
tests/test_sweep.py), process 0 writes the summary once both have finished. A single run: its envs and
replay are sharded over both processes' devices. Both survive a SIGKILL of one process through --resume."""

import glob
import json
import os
import signal
import socket
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from arjax.cli import start_distributed
from arjax.config import ConfigError
from test_sweep import TINY
from tiny_runner import cli_flags

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sweep_flags(config):
    """The sweep's flags for ``config``: --ratio is a sweep axis (--ratios)."""
    flags = cli_flags(config)
    i = flags.index("--ratio")
    return flags[:i] + ["--ratios"] + flags[i + 1:]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Loaded by every Python process started with this folder on PYTHONPATH (the trainer a sweep process
# starts too): with ARJAX_TEST_SIGNAL_AFTER="SIGNAL EPOCH FOLDER", the process sends itself SIGNAL right
# after it has written its part of a checkpoint of EPOCH into a folder named FOLDER.
SITECUSTOMIZE = r"""
import os
if os.environ.get("ARJAX_TEST_SIGNAL_AFTER"):
    import signal
    from arjax import checkpoint
    name, at, folder = os.environ["ARJAX_TEST_SIGNAL_AFTER"].split()
    real_save = checkpoint.save
    def save(directory, epoch, *args, **kwargs):
        real_save(directory, epoch, *args, **kwargs)
        if epoch == int(at) and folder in directory.split(os.sep):
            os.kill(os.getpid(), getattr(signal, name))
    checkpoint.save = save
"""

KILLABLE = TINY.replace(total_steps=112, checkpoint_every=1)  # 4 epochs, a population checkpoint after each


class Process:
    """A sweep process whose output goes to files: pipes that nobody drains while the test waits on the
    other process would fill up and stop it (and its trainer, which writes to the same output)."""

    def __init__(self, command, env, logs):
        self.out, self.err = open(f"{logs}.out", "w+"), open(f"{logs}.err", "w+")
        self.popen = subprocess.Popen(command, cwd=ROOT, env=env, stdout=self.out, stderr=self.err, text=True)

    def finish(self, timeout=600):
        """(exit status, stdout, stderr) once the process has ended."""
        status = self.popen.wait(timeout=timeout)
        texts = []
        for f in (self.out, self.err):
            f.seek(0)
            texts.append(f.read())
            f.close()
        return status, texts[0], texts[1]


def launch_both(module, flags, out, hooks, resume, signal_after=None):
    """``python -m module flags`` as processes 0 and 1 of a fresh runtime; with ``signal_after`` (process,
    "SIGNAL EPOCH FOLDER") that process signals itself as SITECUSTOMIZE says."""
    flags = flags + ["--out", out, "--distributed", "--coordinator", f"127.0.0.1:{free_port()}",
                     "--num-processes", "2"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([hooks, ROOT, os.environ.get("PYTHONPATH", "")]))
    return [Process([sys.executable, "-m", module] + flags + ["--process-id", str(i)] + (["--resume"] if resume else []),
                    dict(env, ARJAX_TEST_SIGNAL_AFTER=signal_after[1]) if signal_after and i == signal_after[0] else env,
                    os.path.join(os.path.dirname(out), f"{'resumed' if resume else 'first'}-process{i}"))
            for i in (0, 1)]


def launch_sweep(out, hooks, resume, die=None):
    flags = sweep_flags(KILLABLE) + ["--alphas", "0,0.3", "--seeds", "1", "--no-eval"]
    return launch_both("arjax.sweep", flags, out, hooks, resume, die and (die, "SIGKILL 1 population"))


def test_two_processes_split_a_sweep_survive_a_kill_and_process_0_writes_the_summary(tmp_path):
    """Process 1's trainer is SIGKILLed after its population checkpoint of epoch 1, and process 1 ends
    with its status; then process 0 is killed too. Both relaunched with --resume finish, process 1 from
    epoch 1, and every member equals the same member trained alone."""
    from arjax import checkpoint
    from arjax.sweep import train_population
    out, hooks = str(tmp_path / "sweep"), tmp_path / "hooks"
    hooks.mkdir()
    (hooks / "sitecustomize.py").write_text(SITECUSTOMIZE)
    first = launch_sweep(out, str(hooks), resume=False, die=1)
    # Process 1 ends with its trainer's status. The runtime would end process 0 after its heartbeat timeout
    # (100 s); the test ends it at once, its trainer with it.
    status, _, err = first[1].finish()
    assert status == 128 + signal.SIGKILL and "ended with status 137" in err, err[-3000:]
    first[0].popen.kill()
    first[0].finish(timeout=60)
    population = glob.glob(os.path.join(out, "population", "shard1-of-2-*"))
    assert len(population) == 1 and checkpoint.latest_epoch(population[0]) == 1, population
    again = launch_sweep(out, str(hooks), resume=True)
    results = [p.finish() for p in again]
    for status, _, stderr in results:
        assert status == 0, stderr[-3000:]
    assert "resumed from epoch 1" in results[1][1] and "process 1 of 2: its members are trained" in results[1][1], \
        results[1][1]
    assert "wrote " + os.path.join(out, "summary.json") in results[0][1], results[0][1]
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert set(summary["members"]) == {"a0-s0", "a0.3-s0"}
    for alpha, name in ((0.0, "a0-s0"), (0.3, "a0.3-s0")):
        # A member alone is a population of one, the program each process ran for its slice.
        train_population(KILLABLE, [alpha], [0], str(tmp_path / f"alone-{name}"), progress=lambda s: None)
        alone = [json.loads(line) for line in open(tmp_path / f"alone-{name}" / name / "metrics.jsonl")]
        rows = [json.loads(line) for line in open(os.path.join(out, name, "metrics.jsonl"))]
        assert [r["epoch"] for r in rows] == list(range(1, KILLABLE.epochs + 1))
        assert summary["members"][name]["final_eval"] == rows[-1]["eval/return"]
        for key in ("eval/return", "training/critic_loss", "training/actor_loss", "grad_steps", "env_steps"):
            assert [r.get(key) for r in rows] == [r.get(key) for r in alone], (name, key)


def test_distributed_flags_need_distributed():
    args = SimpleNamespace(distributed=False, coordinator="127.0.0.1:1", num_processes=None, process_id=None)
    with pytest.raises(ConfigError, match="need --distributed"):
        start_distributed(args)
    assert start_distributed(SimpleNamespace(distributed=False, coordinator=None, num_processes=None,
                                             process_id=None)) == (0, 1)


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    """tiny_runner.TINY trained in this process, on one device: (folder, its metrics rows)."""
    import tiny_runner
    from arjax.run_io import read_metrics
    from arjax.runner import run
    folder = str(tmp_path_factory.mktemp("plain") / "run")
    run(tiny_runner.TINY, folder, progress=lambda s: None)
    return folder, read_metrics(os.path.join(folder, "metrics.jsonl"))


def test_a_run_under_one_distributed_process_is_the_run_without(tmp_path, plain_run):
    """`python -m arjax.train --distributed` with one process trains the same run as without the flag."""
    import tiny_runner
    from arjax.run_io import read_metrics
    flags = cli_flags(tiny_runner.TINY) + ["--out", str(tmp_path / "d"), "--distributed", "--coordinator",
                                           f"127.0.0.1:{free_port()}", "--num-processes", "1", "--process-id", "0"]
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, "-m", "arjax.train"] + flags, cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    ours = read_metrics(str(tmp_path / "d" / "metrics.jsonl"))
    for key in ("eval/return", "training/critic_loss", "grad_steps", "env_steps"):
        assert [r[key] for r in ours] == pytest.approx([r[key] for r in plain_run[1]], rel=1e-6), key


def test_one_run_over_two_processes_survives_a_kill_and_equals_the_run_in_one(tmp_path, plain_run):
    """tiny_runner.TINY (4 epochs, a checkpoint after each) sharded over two processes. Process 1 is
    SIGKILLed after its part of the epoch-1 checkpoint, then process 0 too. Both relaunched with --resume go
    on from epoch 1, until a SIGTERM reaches process 1 alone as epoch 3's checkpoint is written: both stop
    right after it (a resume after a SIGTERM: tests/test_reliability.py). Process 0 alone wrote the folder's
    files; the epoch-3 state, restored here in one process, equals the run trained in one process on one
    device."""
    import jax
    import numpy as np
    import tiny_runner
    from arjax import checkpoint
    from arjax.run_io import read_metrics
    from arjax.train import make_trainer
    out, hooks = str(tmp_path / "run"), tmp_path / "hooks"
    hooks.mkdir()
    (hooks / "sitecustomize.py").write_text(SITECUSTOMIZE)
    flags = cli_flags(tiny_runner.TINY)
    first = launch_both("arjax.train", flags, out, str(hooks), resume=False, signal_after=(1, "SIGKILL 1 checkpoints"))
    status, _, err = first[1].finish()
    assert status == -signal.SIGKILL, err[-3000:]
    ckpt = os.path.join(out, "checkpoints")
    for _ in range(600):  # process 0 renames the finished checkpoint into place
        if checkpoint.latest_epoch(ckpt) == 1:
            break
        time.sleep(0.1)
    first[0].popen.kill()
    first[0].finish(timeout=60)
    assert checkpoint.latest_epoch(ckpt) == 1
    again = launch_both("arjax.train", flags, out, str(hooks), resume=True, signal_after=(1, "SIGTERM 3 checkpoints"))
    (status0, said0, err0), (status1, said1, err1) = (p.finish() for p in again)
    assert status0 == status1 == 143 and "stopped after epoch 3" in err0 and "stopped after epoch 3" in err1, \
        (err0[-3000:], err1[-3000:])
    assert "resumed from epoch 1" in said0 and "sharded over 2 devices" in said0, said0
    assert "epoch" not in said1, said1  # process 1 prints no progress and writes no file of its own
    assert checkpoint.latest_epoch(ckpt) == 3
    rows, plain = read_metrics(os.path.join(out, "metrics.jsonl")), plain_run[1][:3]
    assert [r["epoch"] for r in rows] == [r["epoch"] for r in plain] == [1, 2, 3]
    for key in ("grad_steps", "env_steps"):
        assert [r[key] for r in rows] == [r[key] for r in plain], key
    # Two devices change only the order of float additions (the gradient all-reduce), which RL feeds back
    # into its data: float32-level drift after these few updates (as in tests/test_sharding.py).
    assert [r["training/critic_loss"] for r in rows] == pytest.approx([r["training/critic_loss"] for r in plain],
                                                                      rel=1e-4)
    abstract = jax.eval_shape(make_trainer(tiny_runner.TINY).init, jax.random.PRNGKey(0))
    ours, _, _ = checkpoint.restore(ckpt, abstract, tiny_runner.TINY.digest(), 3)
    ref, _, _ = checkpoint.restore(os.path.join(plain_run[0], "checkpoints"), abstract, tiny_runner.TINY.digest(), 3)
    for x, y in zip(jax.tree.leaves((ours.actor, ours.critic, ours.adversary, ours.obs_stats)),
                    jax.tree.leaves((ref.actor, ref.critic, ref.adversary, ref.obs_stats))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)


def test_the_trainer_of_a_distributed_process_gets_the_flags_less_the_runtime_ones():
    from arjax.sweep_processes import without_distributed_flags
    argv = ["--alphas", "0,0.1", "--distributed", "--coordinator", "h:1", "--num-processes=2", "--process-id", "1",
            "--out", "o", "--resume"]
    assert without_distributed_flags(argv) == ["--alphas", "0,0.1", "--out", "o", "--resume"]
    assert without_distributed_flags(["--dist", "--coord=h:1", "--seeds", "2"]) == ["--seeds", "2"]


def test_devices_under_several_processes_is_a_one_line_error(monkeypatch):
    """Under several processes a run spans every process's devices: --devices, which picks among one
    process's, is refused before anything compiles; so are env counts the total device count does not divide."""
    import jax
    import tiny_runner
    from arjax.runner import check_devices
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    with pytest.raises(ConfigError, match="devices=1: under 2 processes a run is sharded over every process's"):
        check_devices(tiny_runner.TINY, 1)
    monkeypatch.setattr(jax, "device_count", lambda: 3)
    with pytest.raises(ConfigError, match="num_envs=4 must be a multiple of the 3 devices"):
        check_devices(tiny_runner.TINY, None)
    monkeypatch.setattr(jax, "device_count", lambda: 2)
    check_devices(tiny_runner.TINY, None)
