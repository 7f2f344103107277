"""A sweep over the processes of JAX's multi-controller runtime (``python -m arjax.sweep --distributed``).

Each process trains its slice of the members (``--shard i/n``) in a one-process trainer that it starts,
waits for the others through the runtime's coordination service, and process 0 then writes the summary.
"""

from __future__ import annotations

import os
import sys
from typing import Sequence

from arjax.cli import wait_for_every_process


def without_distributed_flags(argv: Sequence[str]) -> list:
    """``argv`` less --distributed, --coordinator, --num-processes and --process-id (and their
    abbreviations, which the sweep's parser accepted as those flags alone)."""
    import argparse
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--distributed", action="store_true")
    for flag in ("--coordinator", "--num-processes", "--process-id"):
        p.add_argument(flag)
    return p.parse_known_args(list(argv))[1]


# Set by a distributed sweep's process for the trainer it starts (``train_shard_in_child``): its PID.
PARENT_PID = "ARJAX_SWEEP_PARENT_PID"


def die_with_parent() -> None:
    """In a trainer started by a distributed sweep's process: have the kernel SIGKILL it when that process
    dies (Linux), so a killed process leaves no trainer running on, holding the devices and the lock."""
    import ctypes
    import signal
    parent = os.environ.pop(PARENT_PID, None)
    if parent is None:
        return
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):  # the parent died before the request was made
        os.kill(os.getpid(), signal.SIGKILL)


def train_shard_in_child(argv: Sequence[str], shard: tuple) -> int:
    """Train this process's slice of a distributed sweep as ``--shard i/n`` in a child process; returns its
    exit status (128 + the signal where a signal ended it). The child is a one-process JAX program: its
    checkpoints are its own, which orbax writes only outside a multi-process runtime (there it writes host
    arrays from process 0 alone and refuses process-local device arrays). A SIGTERM is passed on to it, so
    it stops at the end of its epoch in flight with a checkpoint, as a sweep does."""
    import signal
    import subprocess
    command = [sys.executable, "-m", "arjax.sweep"] + without_distributed_flags(argv) + [
        "--shard", f"{shard[0]}/{shard[1]}"]
    child = subprocess.Popen(command, env=dict(os.environ, **{PARENT_PID: str(os.getpid())}))
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: child.send_signal(signal.SIGTERM))
    try:
        status = child.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 128 - status if status < 0 else status


def distributed_sweep(args, argv, shard) -> int:
    """One process of a sweep under JAX's multi-controller runtime: its slice of the members trained in a
    child (``train_shard_in_child``), then a barrier of every process through the coordination service,
    then process 0 writes the summary. This process asks JAX for no backend: the child holds the devices.
    A process that fails or is killed ends the others through the runtime, and ``--resume`` on every
    process continues from the checkpoints."""
    status = train_shard_in_child(argv, shard)
    if status:
        print(f"error: the trainer of process {shard[0]} of {shard[1]} ended with status {status}; the runtime "
              "ends the other processes, and the same command with --resume on every process continues",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        # Without JAX's shutdown barrier, which would wait minutes for processes that are still training.
        os._exit(status)
    wait_for_every_process("arjax.sweep: every process has trained its members")
    if shard[0] == 0:
        from arjax.sweep import merged_members, report
        report(merged_members(args.out), args)
    else:
        print(f"process {shard[0]} of {shard[1]}: its members are trained in {args.out}; process 0 writes the "
              "summary")
    # Every process leaves together: JAX's shutdown barrier would give up on one still summarising.
    wait_for_every_process("arjax.sweep: process 0 has written the summary")
    return 0
