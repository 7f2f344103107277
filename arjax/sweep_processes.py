"""A sweep over the processes of JAX's multi-controller runtime (``python -m arjax.sweep --distributed``).

Each process trains its slice of the members (``--shard i/n``) in a one-process trainer that it starts,
waits for the others through the runtime's coordination service, and process 0 then writes the summary
(``--merge``), also in a one-process child.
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


# Set by a distributed sweep's process for the sweep it starts (``run_child``): its PID.
PARENT_PID = "ARJAX_SWEEP_PARENT_PID"


def die_with_parent() -> None:
    """In a sweep started by a distributed sweep's process: have the kernel SIGKILL it when that process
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


def run_child(sweep_flags: Sequence[str]) -> int:
    """``python -m arjax.sweep`` with ``sweep_flags`` as a one-process JAX program of its own, dying with this
    process; returns its exit status (128 + the signal where a signal ended it). Its checkpoints are its
    own, which orbax writes only outside a multi-process runtime: there it writes host arrays from process
    0 alone, refuses arrays local to one process, and its checkpoint managers wait for every process. A
    SIGTERM is passed on to it, so a trainer stops at the end of its epoch in flight with a checkpoint."""
    import signal
    import subprocess
    child = subprocess.Popen([sys.executable, "-m", "arjax.sweep"] + list(sweep_flags),
                             env=dict(os.environ, **{PARENT_PID: str(os.getpid())}))
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: child.send_signal(signal.SIGTERM))
    try:
        status = child.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 128 - status if status < 0 else status


def distributed_sweep(args, argv, shard) -> int:
    """One process of a sweep under JAX's multi-controller runtime: its slice of the members trained in a
    child (``--shard i/n``, ``run_child``), then a barrier of every process through the coordination service,
    then process 0 writes the summary in a child too (``--merge``). This process asks JAX for no backend:
    the children hold the devices. A process that fails or is killed ends the others through the runtime,
    and ``--resume`` on every process continues from the checkpoints."""
    status = run_child(without_distributed_flags(argv) + ["--shard", f"{shard[0]}/{shard[1]}"])
    if status == 0:
        wait_for_every_process("arjax.sweep: every process has trained its members")
        if shard[0] == 0:
            status = run_child(["--merge", "--out", args.out] + (["--no-eval"] if args.no_eval else [])
                               + ([] if args.eval_episodes is None else ["--eval-episodes", str(args.eval_episodes)]))
        else:
            print(f"process {shard[0]} of {shard[1]}: its members are trained in {args.out}; process 0 writes "
                  "the summary")
    if status:
        print(f"error: process {shard[0]} of {shard[1]}: `python -m arjax.sweep` ended with status {status}; "
              "the runtime ends the other processes, and the same command with --resume on every process "
              "continues", file=sys.stderr, flush=True)
        sys.stdout.flush()
        # Without JAX's shutdown barrier, which would wait minutes for processes that are still training.
        os._exit(status)
    # Every process leaves together: JAX's shutdown barrier would give up on one still summarising.
    wait_for_every_process("arjax.sweep: process 0 has written the summary")
    return 0
