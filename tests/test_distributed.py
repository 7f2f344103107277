"""A sweep on JAX's multi-controller runtime: two processes on localhost under jax.distributed, each training
its slice of the members (the slicing and the merge are those of --shard, tests/test_sweep.py), surviving
a SIGKILL of one of them through --resume, process 0 writing the summary once both have finished."""

import glob
import json
import os
import signal
import socket
import subprocess
import sys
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
# starts too): with ARJAX_TEST_DIE_AFTER_EPOCH_1 set, the process SIGKILLs itself right after a population
# checkpoint of epoch 1 is written.
SITECUSTOMIZE = r"""
import os
if os.environ.get("ARJAX_TEST_DIE_AFTER_EPOCH_1"):
    import signal
    from arjax import checkpoint
    real_save = checkpoint.save
    def save(directory, epoch, *args, **kwargs):
        real_save(directory, epoch, *args, **kwargs)
        if epoch == 1 and "population" in directory:
            os.kill(os.getpid(), signal.SIGKILL)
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


def launch_both(out, hooks, resume, die=None):
    port = free_port()
    flags = sweep_flags(KILLABLE) + ["--alphas", "0,0.3", "--seeds", "1", "--no-eval", "--out", out,
                                     "--distributed", "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([hooks, ROOT, os.environ.get("PYTHONPATH", "")]))
    return [Process([sys.executable, "-m", "arjax.sweep"] + flags + ["--process-id", str(i)]
                    + (["--resume"] if resume else []),
                    dict(env, ARJAX_TEST_DIE_AFTER_EPOCH_1="1") if i == die else env,
                    os.path.join(os.path.dirname(out), f"{'resumed' if resume else 'first'}-process{i}"))
            for i in (0, 1)]


def test_two_processes_split_a_sweep_survive_a_kill_and_process_0_writes_the_summary(tmp_path):
    """Process 1's trainer is SIGKILLed after its population checkpoint of epoch 1, and process 1 ends
    with its status; then process 0 is killed too. Both relaunched with --resume finish, process 1 from
    epoch 1, and every member equals the same member trained alone."""
    from arjax import checkpoint
    from arjax.sweep import train_population
    out, hooks = str(tmp_path / "sweep"), tmp_path / "hooks"
    hooks.mkdir()
    (hooks / "sitecustomize.py").write_text(SITECUSTOMIZE)
    first = launch_both(out, str(hooks), resume=False, die=1)
    # Process 1 ends with its trainer's status. The runtime would end process 0 after its heartbeat timeout
    # (100 s); the test ends it at once, its trainer with it.
    status, _, err = first[1].finish()
    assert status == 128 + signal.SIGKILL and "ended with status 137" in err, err[-3000:]
    first[0].popen.kill()
    first[0].finish(timeout=60)
    population = glob.glob(os.path.join(out, "population", "shard1-of-2-*"))
    assert len(population) == 1 and checkpoint.latest_epoch(population[0]) == 1, population
    again = launch_both(out, str(hooks), resume=True)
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


def test_a_run_under_one_distributed_process_is_the_run_without(tmp_path):
    """`python -m arjax.train --distributed` with one process trains the same run as without the flag."""
    import tiny_runner
    from arjax.runner import run
    from arjax.run_io import read_metrics
    flags = cli_flags(tiny_runner.TINY) + ["--out", str(tmp_path / "d"), "--distributed", "--coordinator",
                                           f"127.0.0.1:{free_port()}", "--num-processes", "1", "--process-id", "0"]
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, "-m", "arjax.train"] + flags, cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    run(tiny_runner.TINY, str(tmp_path / "plain"), progress=lambda s: None)
    ours, plain = (read_metrics(str(tmp_path / name / "metrics.jsonl")) for name in ("d", "plain"))
    for key in ("eval/return", "training/critic_loss", "grad_steps", "env_steps"):
        assert [r[key] for r in ours] == pytest.approx([r[key] for r in plain], rel=1e-6), key


def test_the_trainer_of_a_distributed_process_gets_the_flags_less_the_runtime_ones():
    from arjax.sweep_processes import without_distributed_flags
    argv = ["--alphas", "0,0.1", "--distributed", "--coordinator", "h:1", "--num-processes=2", "--process-id", "1",
            "--out", "o", "--resume"]
    assert without_distributed_flags(argv) == ["--alphas", "0,0.1", "--out", "o", "--resume"]
    assert without_distributed_flags(["--dist", "--coord=h:1", "--seeds", "2"]) == ["--seeds", "2"]
