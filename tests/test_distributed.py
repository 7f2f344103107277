"""A sweep on JAX's multi-controller runtime: two processes on localhost under jax.distributed, each training
its slice of the members (the slicing and the merge are those of --shard, tests/test_sweep.py), process 0
writing the summary once both have finished."""

import json
import os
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


def test_two_processes_split_a_sweep_and_process_0_writes_the_summary(tmp_path):
    out = str(tmp_path / "sweep")
    port = free_port()
    base = [sys.executable, "-m", "arjax.sweep"] + sweep_flags(TINY) + [
        "--alphas", "0,0.3", "--seeds", "1", "--no-eval", "--out", out,
        "--distributed", "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs = [subprocess.Popen(base + ["--process-id", str(i)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    results = [p.communicate(timeout=600) for p in procs]
    for p, (stdout, stderr) in zip(procs, results):
        assert p.returncode == 0, stderr[-3000:]
    assert "process 1 of 2: 1 member(s) trained" in results[1][0], results[1][0]
    assert "wrote " + os.path.join(out, "summary.json") in results[0][0], results[0][0]
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert set(summary["members"]) == {"a0-s0", "a0.3-s0"}
    for name, member in summary["members"].items():  # each member's own last evaluation
        rows = [json.loads(line) for line in open(os.path.join(out, name, "metrics.jsonl"))]
        assert member["final_eval"] == rows[-1]["eval/return"] and rows[-1]["epoch"] == TINY.epochs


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
