"""Runs that survive: SIGKILL at three points then --resume ends bit-identical; the NaN/Inf guard; every
bad input fails in one line before any compile; corrupt, truncated and foreign checkpoints are refused."""

import glob
import json
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arjax import checkpoint, export
from arjax.run_io import read_metrics
from arjax.runner import run
from arjax.stopping import Stopped
from arjax.train import make_trainer
from tiny_runner import TINY, cli_flags


# A child process that trains TINY into a folder, optionally SIGKILLing itself at one point:
#   progress:K  right after epoch K's metrics line (before that epoch's checkpoint)
#   save:K      inside orbax's save of epoch K, after the arrays are written and before the rename
CHILD = r"""
import json, os, signal, sys
from arjax.config import Config
from arjax import checkpoint
from arjax.runner import run
out, config_json, kill = sys.argv[1], sys.argv[2], sys.argv[3]
config = Config.from_dict(json.loads(config_json))
die = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)
progress = print
if kill.startswith("progress:"):
    line = "epoch %5d" % int(kill.split(":")[1])
    progress = lambda s: die() if s.startswith(line) else print(s, flush=True)
elif kill.startswith("save:"):
    from orbax.checkpoint._src.path import atomicity
    real_save, at = checkpoint.save, int(kill.split(":")[1])
    async def finalize_then_die(self):
        die()
    def save(directory, epoch, *args, **kwargs):
        if epoch == at:
            atomicity.AtomicRenameTemporaryPath.finalize = finalize_then_die
            atomicity.CommitFileTemporaryPath.finalize = finalize_then_die
        return real_save(directory, epoch, *args, **kwargs)
    checkpoint.save = save
run(config, out, resume=True, progress=progress)
"""


def _child(out, kill="none"):
    return subprocess.run([sys.executable, "-c", CHILD, str(out), json.dumps(TINY.to_dict()), kill],
                          capture_output=True, text=True, timeout=600)


def _final_state(folder):
    trainer = make_trainer(TINY)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(TINY.seed))
    return checkpoint.restore(f"{folder}/checkpoints", abstract, TINY.digest())


def test_sigterm_checkpoints_the_epoch_then_resume_finishes(tmp_path):
    """SIGTERM (what `timeout` and pre-empting hosts send first) during epoch 1 of a run that checkpoints
    only at its end: the run saves epoch 1, raises Stopped and restores the old handler; --resume goes on
    from epoch 1 to the end."""
    config = TINY.replace(checkpoint_every=0)
    folder = str(tmp_path / "r")
    terminate = lambda s: os.kill(os.getpid(), signal.SIGTERM) if s.startswith("epoch     1") else None
    handler = signal.getsignal(signal.SIGTERM)
    said = []
    with pytest.raises(Stopped, match="after epoch 1"):
        run(config, folder, progress=lambda s: said.append(s) or terminate(s))
    assert signal.getsignal(signal.SIGTERM) == handler
    # the stop says which policy file is which, with the epoch and return each file holds
    best, last = (export.load_exported(f"{folder}/{name}").meta for name in (export.BEST, export.LATEST))
    assert said[-1] == (f"policies: {folder}/{export.BEST} (the best evaluation, epoch {best['epoch']}, return "
                        f"{best['eval_return']:.1f}); {folder}/{export.LATEST} (the last checkpoint, epoch 1"
                        + (f", return {last['eval_return']:.1f})" if last["eval_return"] is not None else ")")), said[-1]
    assert checkpoint.latest_epoch(f"{folder}/checkpoints") == 1
    _pretend_the_first_process_took(1000.0, f"{folder}/metrics.jsonl")
    said, t0 = [], time.time()
    run(config, folder, resume=True, progress=said.append)
    resumed_for = time.time() - t0
    assert any("resumed from epoch 1" in s for s in said), said
    rows = read_metrics(f"{folder}/metrics.jsonl")
    assert [r["epoch"] for r in rows] == list(range(1, config.epochs + 1))
    # The clock goes on from the kept rows: a curve against wall time counts both processes.
    walls = [r["wall_time"] for r in rows]
    assert walls == sorted(walls) and 1000.0 < walls[1] and walls[-1] < 1000.0 + resumed_for, walls
    assert checkpoint.latest_epoch(f"{folder}/checkpoints") == config.epochs


def _pretend_the_first_process_took(seconds, metrics_path):
    rows = read_metrics(metrics_path)
    rows[-1]["wall_time"] = seconds
    with open(metrics_path, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)


def test_sigkill_then_resume_is_bit_identical(tmp_path):
    assert TINY.epochs == 4
    # The uninterrupted reference runs in this process, whose programs for TINY are compiled already; the
    # children below run the same programs from the compilation cache.
    run(TINY, str(tmp_path / "whole"), progress=lambda s: None)
    reference, _, _ = _final_state(tmp_path / "whole")
    ref_rows = read_metrics(str(tmp_path / "whole" / "metrics.jsonl"))
    # Killed before any checkpoint, and inside the second save after its epoch's metrics line was written
    # (the resume drops that line and recomputes it).
    for kill, resumes_from in [("progress:1", None), ("save:2", 1)]:
        folder = tmp_path / kill.replace(":", "")
        killed = _child(folder, kill)
        assert killed.returncode == -signal.SIGKILL, (kill, killed.returncode, killed.stderr[-2000:])
        assert checkpoint.latest_epoch(str(folder / "checkpoints")) == resumes_from, kill
        if kill.startswith("save"):  # the interrupted save left a temporary folder, never a "latest" one
            assert any("tmp" in name for name in os.listdir(folder / "checkpoints")), os.listdir(folder / "checkpoints")
        resumed = _child(folder)
        assert resumed.returncode == 0, (kill, resumed.stderr[-2000:])
        if resumes_from is not None:
            assert f"resumed from epoch {resumes_from}" in resumed.stdout, resumed.stdout
        state, epoch, _ = _final_state(folder)
        assert epoch == 4
        for x, y in zip(jax.tree.leaves(reference), jax.tree.leaves(state)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=kill)
        rows = read_metrics(str(folder / "metrics.jsonl"))
        assert [r["epoch"] for r in rows] == [1, 2, 3, 4], kill
        for key in ("eval/return", "training/critic_loss", "env_steps"):
            assert [r[key] for r in rows] == [r[key] for r in ref_rows], (kill, key)


def test_metrics_reader_survives_a_cut_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"epoch": 1}\n{"epoch": 2}\n{"epo')
    assert [r["epoch"] for r in read_metrics(str(path))] == [1, 2]


# --- NaN / Inf guard -------------------------------------------------------------------------------------

def _poisoned_from_epoch(epoch, what):
    """A make_trainer whose epochs from ``epoch`` on start by poisoning the train state: NaN rewards in
    the replay buffer, or NaN critic params."""
    real = make_trainer

    def patched(config, env=None):
        t = real(config, env)
        threshold = config.prefill_steps * config.num_envs + (epoch - 1) * config.num_envs * config.steps_per_epoch

        def poisoned_epoch(ts):
            bad = ts.env_steps >= threshold
            poison = lambda x: jnp.where(bad, jnp.nan, x)
            if what == "reward":
                ts = ts._replace(buffer=ts.buffer._replace(data=ts.buffer.data._replace(
                    reward=poison(ts.buffer.data.reward))))
            else:
                ts = ts._replace(critic=jax.tree.map(poison, ts.critic))
            return t.epoch(ts)
        return t._replace(epoch=poisoned_epoch)
    return patched


@pytest.mark.parametrize("poison", ["reward", "lr"])
def test_nonfinite_stops_the_run_and_keeps_a_finite_checkpoint(poison, tmp_path, monkeypatch):
    out = str(tmp_path / "run")
    if poison == "lr":  # learning rates this large overflow float32 within the first epoch
        config, last_good = TINY.replace(critic_lr=1e30, actor_lr=1e30), None
    else:
        monkeypatch.setattr("arjax.train.make_trainer", _poisoned_from_epoch(3, poison))
        config, last_good = TINY, 2
    with pytest.raises(FloatingPointError) as err:
        run(config, out, progress=lambda s: None)
    message = str(err.value)
    assert "\n" not in message and "non-finite" in message, message
    assert f"epoch {(last_good or 0) + 1}:" in message, message
    assert checkpoint.latest_epoch(os.path.join(out, "checkpoints")) == last_good
    if last_good is not None:
        trainer = make_trainer(config)
        state, epoch, _ = checkpoint.restore(os.path.join(out, "checkpoints"),
                                             jax.eval_shape(trainer.init, jax.random.PRNGKey(0)), config.digest())
        assert epoch == last_good
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(state)
                   if np.issubdtype(np.asarray(x).dtype, np.floating))


def test_epoch_counts_nonfinite_params_and_the_guard_names_them():
    from arjax.loop import nonfinite_quantity
    trainer = make_trainer(TINY)
    ts = jax.jit(trainer.prefill)(jax.jit(trainer.init)(jax.random.PRNGKey(0)))
    epoch = jax.jit(trainer.epoch)
    clean = {k: float(v) for k, v in jax.device_get(epoch(ts)[1]).items()}
    assert [v for k, v in clean.items() if k.startswith("health/")] == [0, 0, 0, 0]
    assert nonfinite_quantity(clean) is None
    first = jax.tree.leaves(ts.critic)[0]
    ts = ts._replace(critic=jax.tree.map(lambda p: p.at[(0,) * p.ndim].set(jnp.nan) if p is first else p, ts.critic))
    row = {k: float(v) for k, v in jax.device_get(epoch(ts)[1]).items()}
    assert row["health/nonfinite_critic_params"] >= 1  # and, through the actor's gradient, the rest follows
    assert "non-finite" in nonfinite_quantity(row)


def test_checkpoint_refuses_nonfinite_state(tmp_path):
    trainer = make_trainer(TINY)
    ts = jax.device_get(jax.jit(trainer.init)(jax.random.PRNGKey(0)))
    bad = ts._replace(critic=jax.tree.map(lambda p: p * np.nan, ts.critic))
    with pytest.raises(checkpoint.CheckpointError, match="non-finite"):
        checkpoint.save(str(tmp_path / "c"), 1, bad, TINY.digest())
    assert checkpoint.latest_epoch(str(tmp_path / "c")) is None


# --- bad inputs: one line, the field named, non-zero exit, no compile -------------------------------------

def _foreign_run(tmp_path):
    folder = tmp_path / "other"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"config": {}, "digest": "0123456789abcdef"}))
    return str(folder)


def _a_file(tmp_path):
    path = tmp_path / "a-file"
    path.write_text("not a run folder")
    return str(path)


def _foreign_sweep(tmp_path):
    folder = tmp_path / "othersweep"
    folder.mkdir()
    (folder / "sweep.json").write_text(json.dumps({"alphas": [0.5], "seeds": [0], "configs": {}}))
    return str(folder)


TRAIN = "arjax.runner"
SWEEP = "arjax.sweep"
EVAL = "arjax.evaluate"
BAD_INPUTS = [
    (TRAIN, ["--alpha", "1.5"], "alpha"),
    (TRAIN, ["--alpha", "-0.1"], "alpha"),
    (TRAIN, ["--ratio", "0"], "ratio"),
    (TRAIN, ["--env", "pong"], "env"),
    (TRAIN, ["--method", "minimax"], "method"),
    (TRAIN, ["--exploration", "gaussian"], "exploration"),
    (TRAIN, ["--backend", "warp"], "backend"),
    (TRAIN, ["--num-envs", "0"], "num_envs"),
    (TRAIN, ["--num-envs", "2.5"], "num-envs"),
    (TRAIN, ["--batch-size", "5000", "--replay-capacity", "1000"], "batch_size"),
    (TRAIN, ["--steps", "0"], "total_steps"),
    (TRAIN, ["--steps", "lots"], "steps"),
    (TRAIN, ["--steps", "inf"], "steps"),
    (TRAIN, ["--steps", "nan"], "steps"),
    (TRAIN, ["--steps", "1e30"], "total_steps"),
    (TRAIN, ["--backbone", "sac"], "backbone"),
    (TRAIN, ["--policy-delay", "0"], "policy_delay"),
    (TRAIN, ["--critic-hidden", "0,5"], "critic_hidden"),
    (TRAIN, ["--out", _a_file], "out"),
    (TRAIN, ["--gamma", "1.5"], "gamma"),
    (TRAIN, ["--tau", "0"], "tau"),
    (TRAIN, ["--mass-range", "0,2"], "mass_range"),
    (TRAIN, ["--train-action-noise-prob", "1.5"], "train_action_noise_prob"),
    (TRAIN, ["--preset", "huge"], "preset"),
    (TRAIN, ["--out", _foreign_run], "out"),
    (TRAIN, ["--out", _foreign_run, "--resume"], "out"),

    (SWEEP, ["--alphas", "0.1,abc"], "alphas"),
    (SWEEP, ["--alphas", ""], "alphas"),
    (SWEEP, ["--alphas", "0.1,,0.2"], "alphas"),
    (SWEEP, ["--alphas", "0.1,0.1"], "alphas"),
    (SWEEP, ["--alphas", "0.1,inf"], "alphas"),
    (SWEEP, ["--steps", "inf"], "steps"),
    (SWEEP, ["--steps", "1e30"], "total_steps"),
    (SWEEP, ["--out", _a_file], "out"),
    (SWEEP, ["--alphas", "0.1,1.5"], "alpha"),
    (SWEEP, ["--seeds", "0"], "seeds"),
    (SWEEP, ["--ratios", "0"], "ratio"),
    (SWEEP, ["--env", "pong"], "env"),
    (SWEEP, ["--out", _foreign_sweep], "out"),

    (EVAL, ["/no/such/run"], "run folder"),
    (EVAL, ["{tmp}", "--masses", "0,1"], "masses"),
    (EVAL, ["{tmp}", "--noise-probs", "0,1.5"], "noise probabilities"),
    (EVAL, ["{tmp}", "--max-parallel", "0"], "max_parallel"),
    (EVAL, ["{tmp}", "--grid", "huge"], "grid"),
]


@pytest.fixture
def compile_events():
    """Counts XLA compiles while the fixture is active (jax.monitoring reports each backend compile)."""
    seen = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: seen.append(name) if "compile" in name else None)
    return seen


@pytest.mark.parametrize("module,argv,field", BAD_INPUTS,
                         ids=[f"{m.split('.')[-1]}:{' '.join(a if isinstance(a, str) else 'FOLDER' for a in argv)}"
                              for m, argv, _ in BAD_INPUTS])
def test_bad_input_is_one_line_naming_the_field(module, argv, field, tmp_path, capsys, compile_events):
    import importlib
    argv = [a(tmp_path) if callable(a) else a.format(tmp=tmp_path) for a in argv]
    if module != EVAL and "--out" not in argv:
        argv += ["--out", str(tmp_path / "new")]
    if module == EVAL and "--out" not in argv:
        argv += ["--out", str(tmp_path / "ev")]
    t0 = time.time()
    try:
        rc = importlib.import_module(module).main(argv)
    except SystemExit as exc:  # argparse's own errors: exit 2 with "argument --flag: ..."
        rc = exc.code
    err = capsys.readouterr().err
    assert time.time() - t0 < 10
    assert rc not in (0, None), err
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert len(lines) == 1 and field in lines[0], err
    assert compile_events == [], compile_events
    assert not os.path.exists(tmp_path / "new" / "checkpoints")


TOO_BIG = [
    (TRAIN, ["--replay-capacity", "1e11"], "--replay-capacity lowers"),
    (TRAIN, ["--num-envs", "1e8", "--replay-capacity", "1e8"], "--num-envs lowers"),
    (SWEEP, ["--replay-capacity", "100000000000"], "--replay-capacity lowers"),
]


@pytest.mark.parametrize("module,argv,says", TOO_BIG, ids=[" ".join(a) for _, a, _ in TOO_BIG])
def test_a_config_too_big_for_the_device_is_one_line_before_allocating(module, argv, says, tmp_path, capsys):
    """The estimate needs the env's sizes, so the env is built (its small eager ops compile), but no train
    state is allocated and no training program compiles."""
    import importlib
    rc = importlib.import_module(module).main(argv + ["--out", str(tmp_path / "new")])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert rc == 2 and len(lines) == 1 and says in lines[0] and "GiB" in lines[0], err
    assert sum(x.nbytes for x in jax.live_arrays()) < 2**30
    assert not os.path.exists(tmp_path / "new" / "checkpoints")


# --- corrupt, truncated and foreign checkpoints -------------------------------------------------------------

@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    trainer = make_trainer(TINY)
    ts = jax.device_get(jax.jit(trainer.init)(jax.random.PRNGKey(0)))
    return ts, jax.eval_shape(trainer.init, jax.random.PRNGKey(0)), tmp_path_factory


def _save_copy(saved, name):
    ts, abstract, factory = saved
    folder = str(factory.mktemp(name))
    checkpoint.save(folder, 1, ts, TINY.digest())
    return folder, abstract


def test_intact_checkpoint_round_trips(saved):
    folder, abstract = _save_copy(saved, "intact")
    state, epoch, had_buffer = checkpoint.restore(folder, abstract, TINY.digest())
    assert epoch == 1 and had_buffer
    for x, y in zip(jax.tree.leaves(saved[0]), jax.tree.leaves(state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_damaged_checkpoint_is_refused(saved, damage):
    folder, abstract = _save_copy(saved, damage)
    files = sorted(glob.glob(f"{folder}/1/state/**/d/*", recursive=True), key=os.path.getsize)
    assert files
    for f in files:
        size = os.path.getsize(f)
        if damage == "truncate":
            with open(f, "r+b") as h:
                h.truncate(size // 2)
        else:  # same length, different bytes: only the fingerprint can tell
            with open(f, "r+b") as h:
                data = bytearray(h.read())
                data[size // 2] ^= 0xFF
                h.seek(0)
                h.write(data)
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        checkpoint.restore(folder, abstract, TINY.digest())


def test_checkpoint_of_another_config_or_version_is_refused(saved, monkeypatch):
    folder, abstract = _save_copy(saved, "foreign")
    other = TINY.replace(gamma=0.9).digest()
    with pytest.raises(checkpoint.CheckpointError, match=f"not this run's config {other}"):
        checkpoint.restore(folder, abstract, other)
    monkeypatch.setattr(checkpoint, "__version__", "0.0.0-other")
    with pytest.raises(checkpoint.CheckpointError, match="arjax 0.0.0-other"):
        checkpoint.restore(folder, abstract, TINY.digest())


def test_cli_flags_rebuild_the_config():
    # The truncated-checkpoint test below relies on it: its CLI run must be TINY's config, field for field.
    from arjax.runner import build_parser, config_from_args
    for config in (TINY.replace(total_steps=52), TINY.replace(flipped=True, mass_range=(0.5, 2.0), obs_norm=False)):
        flags = cli_flags(config)
        rebuilt, preset = config_from_args(build_parser().parse_args(flags), "cpu")
        assert preset == "cpu" and rebuilt == config, flags


def test_resume_from_a_truncated_checkpoint_is_a_one_line_error(tmp_path, capsys):
    from arjax.runner import main
    # TINY's settings for one epoch: the programs of the SIGTERM test above, so their compiles are cached.
    argv = cli_flags(TINY.replace(total_steps=52)) + ["--out", str(tmp_path / "run")]
    assert main(argv) == 0
    files = glob.glob(f"{tmp_path}/run/checkpoints/*/state/**/d/*", recursive=True)
    assert files
    for f in files:
        with open(f, "r+b") as h:
            h.truncate(1)
    capsys.readouterr()
    rc = main(argv + ["--resume"])
    err = capsys.readouterr().err
    assert rc == 1
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "corrupt or truncated" in lines[0], err


# --- one writer per folder ----------------------------------------------------------------------------------

HOLDER = r"""
import sys, time
from arjax.folder_lock import lock_folder
lock_folder(sys.argv[1])
print("held", flush=True)
time.sleep(120)
"""


def test_a_second_process_on_a_folder_is_refused_in_one_line_naming_the_first(tmp_path, capsys, compile_events):
    """A real second process holds the folder's lock; train and sweep on it are refused before any compile,
    naming its PID; once it is SIGKILLed the lock dies with it and the folder can be taken."""
    from arjax import runner, sweep
    from arjax.folder_lock import lock_folder, unlock_folder
    folder = str(tmp_path / "busy")
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, folder], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        for main, extra in ((runner.main, cli_flags(TINY)), (sweep.main, ["--preset", "cpu", "--alphas", "0.1", "--seeds", "1"])):
            assert main(extra + ["--out", folder, "--resume"]) == 2
            lines = [ln for ln in capsys.readouterr().err.splitlines() if ln]
            assert len(lines) == 1 and f"in use by process {holder.pid}" in lines[0], lines
        assert compile_events == []
        assert os.listdir(folder) == [".lock"]  # nothing written by the refused runs
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    unlock_folder(lock_folder(folder))  # no stale lock after a SIGKILL


def test_distinct_alphas_get_distinct_member_folders():
    from arjax.sweep import member_name
    names = {member_name(a, 0, 10, False) for a in (0.1, 0.1000001, 0.10000000000000002, 1e-7, 0.2)}
    assert len(names) == 5
    assert member_name(0.1, 3, 10, False) == "a0.1-s3"  # %g names where they read back exactly, as before


# --- recovery -----------------------------------------------------------------------------------------------

def test_a_damaged_latest_checkpoint_falls_back_to_the_newest_intact_one(tmp_path):
    """The latest checkpoint truncated, the one before intact: --resume says so in one line, moves the bad one
    aside (not deleted) and resumes from the older one, ending bit-identical to the unbroken run."""
    import shutil
    whole, broken = str(tmp_path / "whole"), str(tmp_path / "broken")
    run(TINY, whole, progress=lambda s: None)
    shutil.copytree(whole, broken)
    last = checkpoint.latest_epoch(f"{broken}/checkpoints")
    files = glob.glob(f"{broken}/checkpoints/{last}/state/**/d/*", recursive=True)
    assert files and checkpoint.latest_epoch(f"{broken}/checkpoints") == TINY.epochs
    for f in files:
        with open(f, "r+b") as h:
            h.truncate(1)
    said = []
    run(TINY, broken, resume=True, progress=said.append)
    warned = [s for s in said if "is damaged" in s]  # the tmp folder's name holds "damaged" too
    assert len(warned) == 1 and f"epoch {last}" in warned[0] and f"from epoch {last - 1}" in warned[0], said
    assert os.path.isdir(f"{broken}/checkpoints-damaged/{last}")
    got, want = _final_state(broken), _final_state(whole)
    assert got[1] == want[1] == TINY.epochs
    for a, b in zip(jax.tree.leaves(got[0]), jax.tree.leaves(want[0])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_sigterm_before_the_first_epoch_is_one_line_and_exit_143(tmp_path, capsys, monkeypatch):
    from arjax import runner
    from arjax.stopping import EARLY_STOP

    def terminated_during_setup(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler interrupts this
        raise AssertionError("SIGTERM did not stop the set-up")

    monkeypatch.setattr(runner, "run", terminated_during_setup)
    handler = signal.getsignal(signal.SIGTERM)
    assert runner.main(cli_flags(TINY) + ["--out", str(tmp_path / "r")]) == 143
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln]
    assert lines == [EARLY_STOP]
    assert signal.getsignal(signal.SIGTERM) == handler


def test_an_experiment_stopped_during_setup_ends_143_not_killed(capsys):
    # experiments.concurrent tells a stopped program (143) from a failed one: a SIGTERM that arrives while a
    # program still compiles must not end it by the default action (exit status -15)
    from experiments.common import main_guard
    from arjax.stopping import EARLY_STOP

    def set_up_then_terminated():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler interrupts this
        raise AssertionError("SIGTERM did not stop the set-up")

    handler = signal.getsignal(signal.SIGTERM)
    assert main_guard(set_up_then_terminated) == 143
    assert [ln for ln in capsys.readouterr().err.splitlines() if ln] == [EARLY_STOP]
    assert signal.getsignal(signal.SIGTERM) == handler


def test_first_run_messages(tmp_path, capsys):
    """A finished run re-run says so and where its results are; an alpha that DDPG ignores is named once."""
    from arjax import runner
    folder = str(tmp_path / "r")
    flags = cli_flags(TINY) + ["--out", folder]
    assert runner.main(flags) == 0
    first = capsys.readouterr().out.splitlines()
    assert first[-1].startswith(f"policies: {folder}/{export.BEST} (the best evaluation, epoch ") and \
        f"; {folder}/{export.LATEST} (the last checkpoint, epoch {TINY.epochs}, return " in first[-1], first[-1]
    assert runner.main(flags + ["--resume"]) == 0
    out = capsys.readouterr().out
    assert f"already finished at epoch {TINY.epochs}" in out and folder in out
    assert runner.main(flags[:-2] + ["--method", "baseline", "--alpha", "0.3", "--out", str(tmp_path / "b"),
                                     "--steps", "0"]) == 2  # refused later, after the note
    notes = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("note:")]
    assert "note: --alpha 0.3 is unused by --method baseline (DDPG never consults the adversary)" in notes
    assert len(notes) == len(set(notes))
    # every flag that the method, backbone or exploration ignores is named once, and only those
    assert runner.main(["--preset", "cpu", "--method", "baseline", "--ratio", "4", "--policy-delay", "3",
                        "--exploration", "ou", "--param-sigma", "0.3", "--ou-sigma", "0.1", "--alpha", "0",
                        "--out", str(tmp_path / "c"), "--steps", "0"]) == 2
    notes = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("note:")]
    assert sorted(notes) == sorted(["note: --ratio 4 is unused by --method baseline (DDPG never consults the adversary)",
                                    "note: --policy-delay 3 is unused by --backbone ddpg",
                                    "note: --param-sigma 0.3 is unused by an exploration other than param"]), notes
