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
    args = argparse.Namespace(seeds=2, out=str(tmp_path / "out"), runs=str(tmp_path / "runs"), memory_fraction=0.6)
    lines = []
    assert run_concurrently(name, args, argv, {"inverted_pendulum": tiny()}, arms, per_env, lines.append,
                            launcher=(sys.executable, os.path.join(HERE, "tiny_experiment.py"))) == 0
    folders = [slug(a.label) for a in arms]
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

