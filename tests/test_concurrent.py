"""``--concurrent``: an env's programs as processes at once, then one assembled summary that matches the
programs trained one after the other in one process."""

import argparse
import json
import os
import signal
import sys
import threading

import numpy as np
import pytest

from experiments.common import per_env_parser, slug
from experiments.concurrent import child_argv, run_programs

HERE = os.path.dirname(os.path.abspath(__file__))


def test_a_program_gets_the_command_without_concurrent_and_its_own_arms_out_and_runs():
    argv = ["--envs", "hopper,walker2d", "--concurrent", "--seeds", "2", "--arms", "DDPG", "--out", "o", "--conc"]
    child = child_argv(argv + ["--memory-fraction", "0.5"], ["PR a=0.0 N=10", "PR a=0.1 N=10"], "parts/x", "runs",
                       0.2, "walker2d")
    assert "--concurrent" not in child and "--conc" not in child
    args = per_env_parser("p", "Doc.", "results/x", "hopper").parse_args(child)
    assert (args.envs, args.arms, args.out, args.runs, args.seeds, args.concurrent, args.memory_fraction) == (
        "walker2d", "PR a=0.0 N=10,PR a=0.1 N=10", "parts/x", "runs", 2, False, 0.2)
    # --con alone could be another option's abbreviation one day; only the flag's own spellings go
    assert "--con" in child_argv(["--con"], ["DDPG"], "o", "r", 0.6)
    assert "--envs" not in child_argv(["--env", "walker2d"], ["DDPG"], "o", "r", 0.6)  # one --env: kept as given
    # --concurrent K: the flag goes with its K, in either spelling; the numbers of other options stay
    for given in (["--concurrent", "3"], ["--concurrent=3"], ["--conc", "3"], ["--concurrent"]):
        child = child_argv(["--seeds", "2"] + given + ["--steps", "5"], ["DDPG"], "o", "r", 0.6)
        assert child[:4] == ["--seeds", "2", "--steps", "5"], given
        assert per_env_parser("p", "Doc.", "results/x", "hopper").parse_args(child).concurrent == 0


def test_concurrent_takes_a_number_of_programs_at_once():
    parser = per_env_parser("p", "Doc.", "results/x", "hopper")
    assert parser.parse_args([]).concurrent == 0
    assert parser.parse_args(["--concurrent"]).concurrent == 2
    assert parser.parse_args(["--concurrent", "3", "--seeds", "1"]).concurrent == 3
    with pytest.raises(SystemExit):
        parser.parse_args(["--concurrent", "0"])


def test_at_most_k_programs_run_at_once_in_their_order_and_a_sigterm_starts_no_other(tmp_path):
    # Each child appends its start and end to one log (O_APPEND: whole lines), holding its slot for a while.
    log = tmp_path / "log"
    script = ("import signal, sys, time\n"
              "signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))\n"
              "def say(what):\n"
              "    with open(sys.argv[1], 'a') as f: f.write(f'{what} {sys.argv[2]}\\n')\n"
              "say('start'); time.sleep(float(sys.argv[3])); say('end')\n")

    def child(name, seconds=0.4):
        return [sys.executable, "-c", script, str(log), name, str(seconds)]

    def most_at_once():
        running, most, starts = set(), 0, []
        for event, name in (line.split() for line in log.read_text().splitlines()):
            if event == "start":
                running.add(name)
                starts.append(name)
            else:
                running.discard(name)
            most = max(most, len(running))
        return most, starts

    assert run_programs({n: child(n) for n in "ABC"}, lambda s: None, at_once=1) == {"A": 0, "B": 0, "C": 0}
    assert most_at_once() == (1, ["A", "B", "C"])
    log.unlink()
    assert run_programs({n: child(n) for n in "ABCD"}, lambda s: None, at_once=2) == dict.fromkeys("ABCD", 0)
    most, starts = most_at_once()  # two started together may write their lines in either order
    assert most == 2 and set(starts[:2]) == {"A", "B"} and set(starts[2:]) == {"C", "D"}
    log.unlink()
    # A SIGTERM while the first holds the only slot: it stops, and the second never starts.
    assert threading.current_thread() is threading.main_thread()

    def stop_when_started():
        while not (log.exists() and "start F" in log.read_text()):
            threading.Event().wait(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=stop_when_started, daemon=True).start()
    said = []
    assert run_programs({"F": child("F", 30), "G": child("G")}, said.append, at_once=1) == {"F": 143, "G": 143}
    assert "start G" not in log.read_text() and "[G] not started before the SIGTERM: counted as stopped" in said


def test_a_sigterm_while_a_program_starts_reaches_it(tmp_path, monkeypatch):
    # The signal lands after the check for one and before the new process is in the table that it reaches.
    import subprocess
    from experiments import concurrent
    real_popen = subprocess.Popen

    def popen_then_sigterm(*args, **kwargs):
        proc = real_popen(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)
        return proc

    monkeypatch.setattr(concurrent.subprocess, "Popen", popen_then_sigterm)
    script = "import signal, sys, time; signal.signal(signal.SIGTERM, lambda *a: sys.exit(143)); time.sleep(30)"
    assert threading.current_thread() is threading.main_thread()
    assert run_programs({"H": [sys.executable, "-c", script]}, lambda s: None) == {"H": 143}


def test_programs_run_at_once_their_lines_are_prefixed_and_a_sigterm_reaches_each(tmp_path):
    # Each child says it is ready, then waits for the other's file: only children running at once finish.
    script = ("import os, signal, sys, time\n"
              "me, other = sys.argv[1], sys.argv[2]\n"
              "if 'unhandled' not in sys.argv:\n"
              "    signal.signal(signal.SIGTERM, lambda *a: (open(me + '.term', 'w').close(), sys.exit(143)))\n"
              "open(me, 'w').close(); print('ready', flush=True)\n"
              "end = time.time() + 60  # a child that nothing stops fails the test instead of hanging it\n"
              "while not os.path.exists(other) or len(sys.argv) > 3:\n"
              "    time.sleep(0.05)\n"
              "    if time.time() > end: sys.exit(9)\n"
              "print('done'); sys.exit(3 if me.endswith('b') else 0)\n")
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    lines = []
    codes = run_programs({"A": [sys.executable, "-c", script, a, b], "B": [sys.executable, "-c", script, b, a]},
                         lines.append)
    assert codes == {"A": 0, "B": 3}
    assert sorted(lines) == ["[A] done", "[A] ready", "[B] done", "[B] ready"]
    # Children that never end on their own: a SIGTERM to this process reaches each. C and D exit 143; E takes no
    # SIGTERM itself, as a program still compiling may not, so the signal ends it (exit status -15), and that
    # counts as stopped, not failed.
    c, d, e = str(tmp_path / "c"), str(tmp_path / "d"), str(tmp_path / "e")
    assert threading.current_thread() is threading.main_thread()  # else the SIGTERM would end this process
    before = signal.getsignal(signal.SIGTERM)

    def stop_when_all_ready():
        while not (os.path.exists(c) and os.path.exists(d) and os.path.exists(e)):
            threading.Event().wait(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=stop_when_all_ready, daemon=True).start()
    said = []
    codes = run_programs({"C": [sys.executable, "-c", script, c, d, "forever"],
                          "D": [sys.executable, "-c", script, d, c, "forever"],
                          "E": [sys.executable, "-c", script, e, c, "forever", "unhandled"]}, said.append)
    assert codes == {"C": 143, "D": 143, "E": 143}
    assert os.path.exists(c + ".term") and os.path.exists(d + ".term") and not os.path.exists(e + ".term")
    assert f"[E] exit status {-signal.SIGTERM} after the SIGTERM: counted as stopped" in said
    assert signal.getsignal(signal.SIGTERM) == before  # the previous handler is back


@pytest.mark.parametrize("name, arms_text, per_env", [("domains", "DDPG,PR a=0.1 N=10", True),
                                                    ("deeper", "PR a=0.1 N=10,PR a=0.1 N=10 off-policy", False)])
def test_concurrent_programs_match_the_same_programs_trained_in_turn(name, arms_text, per_env, tmp_path):
    import importlib
    from experiments.common import run_experiment, select_arms
    from experiments.concurrent import run_concurrently
    from test_experiments import tiny
    module = importlib.import_module(f"experiments.{name}")
    arms = select_arms(module.ARMS, arms_text)
    summary_name = f"{name}/inverted_pendulum" if per_env else name
    reference = run_experiment(summary_name, tiny(), arms, [0, 1], str(tmp_path / "seq_runs"), str(tmp_path / "seq"),
                               ("mass", "noise"), episodes=1, progress=lambda s: None)
    argv = ["--envs" if per_env else "--env", "inverted_pendulum", "--seeds", "2", "--steps", str(tiny().total_steps),
            "--eval-episodes", "1", "--arms", arms_text, "--out", str(tmp_path / "out"), "--runs",
            str(tmp_path / "runs"), "--concurrent"]
    if name == "deeper":
        argv += ["--methods", "pr"]
    # what run_concurrently reads of the parsed command line; argv is what its programs get
    args = argparse.Namespace(seeds=2, out=str(tmp_path / "out"), runs=str(tmp_path / "runs"), memory_fraction=0.6,
                              concurrent=2)
    lines = []
    assert run_concurrently(name, args, argv, {"inverted_pendulum": tiny()}, arms, per_env, lines.append,
                            launcher=(sys.executable, os.path.join(HERE, "tiny_experiment.py"))) == 0
    folders = [slug(a.label) for a in arms]
    # PR's N 10 makes more critic updates than DDPG's schedule at the same members, so it starts first
    largest_first = list(reversed(folders)) if name == "domains" else folders
    assert f"[{name} inverted_pendulum] 2 programs, 2 at once, the largest first: {', '.join(largest_first)}" in lines
    for folder in folders:
        assert any(line.startswith(f"[{folder}] ") for line in lines), folder
        # each program plans on its members' share of --memory-fraction: 2 of the 4 members each here
        part = tmp_path / "runs" / ("inverted_pendulum" if per_env else "") / "parts" / folder
        with open(part / ("inverted_pendulum" if per_env else "") / "summary.json") as f:
            assert "--memory-fraction 0.3" in json.load(f)["command"]
    out = tmp_path / "out" / ("inverted_pendulum" if per_env else "")
    with open(out / "summary.json") as f:
        summary = json.load(f)
    assert summary["experiment"] == summary_name and summary["device"] == reference["device"]
    assert "--concurrent" in summary["command"] and "(--concurrent)" in summary["note"]
    assert list(summary["arms"]) == list(reference["arms"])
    for label, entry in reference["arms"].items():
        got = summary["arms"][label]
        assert got["critic_updates"] == entry["critic_updates"]
        # the same programs from the same seeds; only float rounding may differ between processes
        for key in ("nominal", "mass_mean", "noise_mean"):
            np.testing.assert_allclose(got[key]["per_seed"], entry[key]["per_seed"], rtol=1e-4, atol=1e-3)
    for file in ("eval_mass.json", "eval_noise.npz", "eval_mass.png"):
        assert (out / file).exists()

    if per_env:
        # The same command again: every program is trained and evaluated, so none evaluates again.
        again = []
        assert run_concurrently(name, args, argv, {"inverted_pendulum": tiny()}, arms, per_env, again.append,
                                launcher=(sys.executable, os.path.join(HERE, "tiny_experiment.py"))) == 0
        assert not any("] evaluating " in line for line in again)
        assert sum(line.endswith("as they are trained now: kept") for line in again) == 2
        with open(out / "summary.json") as f:
            assert json.load(f)["arms"] == summary["arms"]
