"""``--concurrent [K]``: an experiment's vmapped programs of one env as processes of their own on one device,
at most K at the same time, then one summary from their parts (experiments.assemble).

A program whose steps are a long chain of small updates (the fair comparison's 88 critic updates a step)
is bound by kernel launches and leaves the device idle between them, so a second program beside it costs
the first little; four at once slowed each 2-4x (docs/benchmarks-log.md), hence two by default. The
largest programs start first and each next one as soon as one ends. Each program is the same command with
``--arms`` set to its arms and ``--out`` to its part in ``parts/`` of the env's runs folder; its lines are
printed as they come, prefixed with its run-folder name. A SIGTERM reaches every program, each checkpoints
its epoch, no other starts, and the same command continues all of them; a program that failed leaves the
others' parts in place, and the same command trains only what is unfinished and evaluates only the programs
whose parts do not yet hold their runs as trained (experiments.common.kept_summary)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from typing import Callable, Dict, List, Optional, Sequence

from arjax.stopping import STOPPED_EXIT_CODE
from experiments.common import Arm, command_line, largest_first, program_members, programs, runs_folder, slug

CONCURRENT_FLAG = "--concurrent"


def child_argv(argv: Sequence[str], labels: Sequence[str], out: str, runs: str, memory_fraction: float,
               env: Optional[str] = None) -> List[str]:
    """The command line of one program: the experiment's own, without ``--concurrent`` (or an abbreviation
    of it) and its K, with ``--arms``, ``--out``, ``--runs``, ``--memory-fraction`` and (``env``) ``--envs``
    given last, where argparse takes them."""
    kept, skip_value = [], False
    for a in argv:
        flag, _, _ = a.partition("=")
        if len(flag) > len("--con") and CONCURRENT_FLAG.startswith(flag):
            skip_value = "=" not in a  # a bare flag may be followed by its K
            continue
        if not (skip_value and a.isdigit()):
            kept.append(a)
        skip_value = False
    return kept + ["--arms", ",".join(labels), "--out", out, "--runs", runs, "--memory-fraction",
                   f"{memory_fraction:.6g}"] + (["--envs", env] if env else [])


def child_environment(base: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    """The programs' environment: JAX takes GPU memory as it needs it (by default the first process would
    take most of the card), and output is unbuffered so that lines arrive as they are printed."""
    env = dict(os.environ if base is None else base)
    env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def run_programs(commands: Dict[str, List[str]], progress: Callable = print,
                 env: Optional[Dict[str, str]] = None, at_once: Optional[int] = None) -> Dict[str, int]:
    """Run the commands, at most ``at_once`` at a time (all by default) in their order, each next one as soon
    as one ends, and wait for all of them; their output goes to ``progress`` line by line, prefixed
    ``[name]``. A SIGTERM to this process is passed on to each command still running and starts no other,
    and after one every command that did not end with 0 counts as stopped (143), a command never started
    too. Returns each command's exit status."""
    lock = threading.Lock()
    slots = threading.Semaphore(at_once or len(commands) or 1)
    procs: Dict[str, subprocess.Popen] = {}
    codes: Dict[str, int] = {}

    def relay(name, proc):
        for line in proc.stdout:
            with lock:
                progress(f"[{name}] {line.rstrip()}")
        codes[name] = proc.wait()
        slots.release()

    relayed = []

    def forward(signum, frame):
        relayed.append(signum)
        for p in list(procs.values()):
            if p.poll() is None:
                p.send_signal(signum)

    # installed before the first start, so that no SIGTERM can end this process and leave a program running
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, forward) if in_main else None
    threads = []
    try:
        for name, cmd in commands.items():
            # a timed wait, so that a SIGTERM's handler runs while a program holds every slot
            while not slots.acquire(timeout=0.1):
                pass
            if relayed:
                break
            procs[name] = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                           bufsize=1, env=child_environment(env))
            if relayed:  # the SIGTERM came between the check and the start, and forward did not see this one
                procs[name].send_signal(relayed[-1])
            threads.append(threading.Thread(target=relay, args=(name, procs[name]), daemon=True))
            threads[-1].start()
        for t in threads:
            while t.is_alive():
                t.join(0.1)
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    if relayed:
        # A program that a SIGTERM reached while it was not in a training epoch can end by the signal itself, or
        # crash as it shuts down (seen: exit status -11); either way it was stopped, and its checkpoints stand.
        for name in commands:
            if name not in procs:
                progress(f"[{name}] not started before the SIGTERM: counted as stopped")
                codes[name] = STOPPED_EXIT_CODE
            elif codes[name] not in (0, STOPPED_EXIT_CODE):
                progress(f"[{name}] exit status {codes[name]} after the SIGTERM: counted as stopped")
                codes[name] = STOPPED_EXIT_CODE
    return {name: codes[name] for name in commands}


def run_concurrently(name: str, args, argv: Optional[Sequence[str]], bases: dict, arms: Sequence[Arm],
                     per_env: bool, progress: Callable = print, launcher: Sequence[str] = (sys.executable,)) -> int:
    """Every env of ``bases`` in turn: its programs, ``args.concurrent`` at once (``run_programs``, each
    ``launcher -m experiments.<name> ...``), then one summary assembled from their parts:
    ``<out>/<env>/summary.json`` for an experiment run over ``--envs`` (``per_env``), ``<out>/summary.json``
    for one of one ``--env``. Exit status 1 where a program failed, and 143 (arjax.stopping.Stopped) where
    SIGTERM stopped them."""
    from arjax.stopping import Stopped
    from experiments.assemble import assemble
    argv = list(sys.argv[1:] if argv is None else argv)
    for env, base in bases.items():
        groups = programs(arms, base)
        # where run_per_env or run_experiment puts the env's run folders and summary
        runs, out = ((os.path.join(runs_folder(args), env), os.path.join(args.out, env)) if per_env
                     else (runs_folder(args), args.out))
        parts = os.path.join(runs, "parts")

        def evals(folder):  # a program's --out, which holds its evaluations and summary in a folder per env
            return os.path.join(parts, folder, env) if per_env else os.path.join(parts, folder)
        # Every program plans its chunks on a share of --memory-fraction by its members (an env's members are
        # about the same size whatever the arm), so that the K largest at once plan on no more than the whole.
        at_once = min(args.concurrent, len(groups))
        members = [program_members(g, args.seeds) for g in groups]
        largest = sum(sorted(members, reverse=True)[:at_once])
        commands = {}
        for group, n in zip(groups, members):
            folder = "+".join(slug(a.label) for a, _ in group)
            commands[folder] = list(launcher) + ["-m", f"experiments.{name}"] + child_argv(
                argv, [a.label for a, _ in group], os.path.join(parts, folder), runs_folder(args),
                args.memory_fraction * n / largest, env if per_env else None)
        folders = list(commands)
        order = [folders[i] for i in largest_first(groups, args.seeds)]
        progress(f"[{name} {env}] {len(commands)} programs, {at_once} at once, the largest first: {', '.join(order)}")
        codes = run_programs({k: commands[k] for k in order}, progress, at_once=at_once)
        stopped = [k for k, c in codes.items() if c == STOPPED_EXIT_CODE]
        failed = [f"{k} (exit status {c})" for k, c in codes.items() if c not in (0, STOPPED_EXIT_CODE)]
        if failed:
            print(f"error: {env}: program{'s' if len(failed) > 1 else ''} {', '.join(failed)} failed (its lines "
                  "above say why); the others' parts are kept and the same command trains only what is unfinished",
                  file=sys.stderr)
            return 1
        if stopped:
            raise Stopped(f"SIGTERM: {env}: programs {', '.join(stopped)} stopped, each at its last checkpoint")
        with open(os.path.join(evals(next(iter(commands))), "summary.json")) as f:
            device = json.load(f)["device"]
        assemble(name, [evals(k) for k in commands], [os.path.join(runs, k) for k in commands], out, device,
                 command_line(f"experiments.{name}", argv),
                 note=f"The {len(commands)} programs trained {at_once} at once, each a process of its own on one "
                      "device (--concurrent).", progress=progress, arms=arms)
    return 0
