"""A 2 alpha x 2 seed sweep is one program whose members match the same configs run alone."""

import glob
import json
import os
import signal
import time

import jax
import numpy as np
import pytest
from arjax.config import CPU, ConfigError, validate
from arjax.stopping import Stopped
from arjax.sweep import plan_chunks, train_population
from arjax.sweep_summary import seed_mean_curve, summarise
from arjax.train import make_trainer
from test_metrics_log import read_events

# spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
TINY = validate(CPU.replace(env="inverted_pendulum", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                            learning_starts=32, total_steps=72, episode_length=50, eval_envs=2, param_groups=2,
                            replay_capacity=1000, ratio=2, checkpoint_every=0, exploration="ou",
                            backend="spring"))


def assert_member_matches_its_run_alone(folder, cfg):
    """Train ``cfg`` alone (the sweep's key derivation for its seed) and compare it with the member's final
    checkpoint in ``folder``. Returns (the member's restored state, the abstract state to restore others)."""
    from arjax import checkpoint
    trainer = make_trainer(cfg)
    k_init, _ = jax.random.split(jax.random.PRNGKey(cfg.seed))
    ts = jax.jit(trainer.prefill)(jax.jit(trainer.init)(k_init, cfg.alpha))
    epoch = jax.jit(trainer.epoch)
    for _ in range(cfg.epochs):
        ts, _ = epoch(ts)
    abstract = jax.eval_shape(trainer.init, k_init)
    member, _, _ = checkpoint.restore(f"{folder}/checkpoints", abstract, cfg.digest())
    # vmapped and unbatched kernels may round differently in float32, and RL feeds rounding back into
    # the data, so the comparison allows float32-level drift after these few updates.
    for a, b in zip(jax.tree.leaves((ts.actor, ts.critic, ts.adversary)),
                    jax.tree.leaves((member.actor, member.critic, member.adversary))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(ts.env_steps), np.asarray(member.env_steps))
    np.testing.assert_array_equal(np.asarray(ts.grad_steps), np.asarray(member.grad_steps))
    np.testing.assert_array_equal(np.asarray(ts.env.mass), np.asarray(member.env.mass))  # drawn from the same keys
    return member, abstract


def test_sweep_is_one_program_and_matches_single_runs(tmp_path):
    traces = {}
    folders = train_population(TINY, [0.0, 0.3], [0, 1], str(tmp_path), progress=lambda s: None,
                               trace_counter=traces)
    assert TINY.epochs == 2
    assert traces == {"start": 1, "epoch": 1}, traces  # one trace (one compile) for all four members
    summary = summarise({TINY.ratio: folders}, str(tmp_path))
    assert (tmp_path / "alpha_ablation.png").stat().st_size > 1000
    assert (tmp_path / "learning_curves.png").stat().st_size > 1000
    assert set(summary["ablation"]["N=2"]["alphas"]) == {0.0, 0.3}
    assert set(summary["curves"]) == {"N=2 alpha=0", "N=2 alpha=0.3"}
    # Member (alpha 0.3, seed 1) against the same config trained alone.
    from arjax import checkpoint
    folder, cfg = folders[(0.3, 1)]
    assert (cfg.alpha, cfg.seed) == (0.3, 1)
    member, abstract = assert_member_matches_its_run_alone(folder, cfg)
    # Different alphas really produce different members.
    other, _, _ = checkpoint.restore(f"{folders[(0.0, 1)][0]}/checkpoints", abstract, folders[(0.0, 1)][1].digest())
    assert not np.allclose(jax.tree.leaves(other.adversary)[0], jax.tree.leaves(member.adversary)[0])
    rows = [json.loads(l) for l in open(f"{folder}/metrics.jsonl")]
    assert len(rows) == 2 and "eval/return" in rows[-1]


def test_learning_rates_are_a_grid_axis_of_the_same_program(tmp_path):
    traces = {}
    grid = [(1e-3, 1e-3, 1e-3), (3e-3, 3e-3, 1e-2)]
    folders = train_population(TINY, [0.3], [1], str(tmp_path), progress=lambda s: None, trace_counter=traces,
                               learning_rates=grid)
    assert traces == {"start": 1, "epoch": 1}, traces
    assert sorted(folders) == [(0.3, 1, grid[0]), (0.3, 1, grid[1])]
    assert sorted(os.path.basename(f) for f, _ in folders.values()) == ["a0.3-s1-lr0.001-0.001",
                                                                       "a0.3-s1-lr0.003-0.01"]
    summary = summarise({TINY.ratio: folders}, str(tmp_path))
    assert set(summary["ablation"]) == {"N=2 lr=0.001/0.001", "N=2 lr=0.003/0.01"}
    # The second member against its config (those learning rates in the config) trained alone.
    from arjax import checkpoint
    folder, cfg = folders[(0.3, 1, grid[1])]
    assert (cfg.actor_lr, cfg.adversary_lr, cfg.critic_lr) == grid[1]
    member, abstract = assert_member_matches_its_run_alone(folder, cfg)
    other_folder, other_cfg = folders[(0.3, 1, grid[0])]
    other, _, _ = checkpoint.restore(f"{other_folder}/checkpoints", abstract, other_cfg.digest())
    assert not np.allclose(jax.tree.leaves(other.actor)[0], jax.tree.leaves(member.actor)[0])


@pytest.mark.parametrize("flipped", [False, True])
def test_ratios_are_a_grid_axis_of_the_same_program(tmp_path, flipped):
    """N = 1 and N = 3 in one program (it scans 3 major updates; the N = 1 member skips two): each member
    equals its config trained alone, updates counted included."""
    traces = {}
    config = TINY.replace(flipped=flipped)
    folders = train_population(config, [0.3], [1], str(tmp_path), progress=lambda s: None, trace_counter=traces,
                               ratios=[3, 1])
    assert traces == {"start": 1, "epoch": 1}, traces
    assert sorted(folders) == [(0.3, 1, 1), (0.3, 1, 3)]
    assert sorted(os.path.basename(f) for f, _ in folders.values()) == ["a0.3-s1-N1", "a0.3-s1-N3"]
    steps = {}
    for n in (1, 3):
        folder, cfg = folders[(0.3, 1, n)]
        assert cfg.ratio == n
        member, _ = assert_member_matches_its_run_alone(folder, cfg)
        steps[n] = int(member.grad_steps)
        assert steps[n] == cfg.critic_updates  # the count printed before training is the one made
    # every round is N + 1 critic updates; the N = 1 member's skipped updates left its count alone
    assert steps[3] * 2 == steps[1] * 4 > 0, steps


def test_mass_ranges_are_an_axis_of_the_same_program(tmp_path):
    """DDPG and domain-randomised DDPG in one program: each member equals its config trained alone, its envs'
    masses included, and only the randomised member's masses move."""
    traces = {}
    config = TINY.replace(method="baseline", ratio=1, episode_length=5)  # episodes end, so masses are redrawn
    folders = train_population(config, [0.0], [1], str(tmp_path), progress=lambda s: None, trace_counter=traces,
                               mass_ranges=[None, (0.5, 2.0)])
    assert traces == {"start": 1, "epoch": 1}, traces
    assert sorted(folders, key=str) == [(0.0, 1, (0.5, 2.0)), (0.0, 1, None)]
    assert sorted(os.path.basename(f) for f, _ in folders.values()) == ["a0-s1", "a0-s1-U0.5-2"]
    masses = {}
    for m in (None, (0.5, 2.0)):
        folder, cfg = folders[(0.0, 1, m)]
        assert cfg.mass_range == m
        member, _ = assert_member_matches_its_run_alone(folder, cfg)
        masses[m] = np.asarray(member.env.mass)
    assert np.all(masses[None] == 1.0)
    assert np.all((masses[(0.5, 2.0)] >= 0.5) & (masses[(0.5, 2.0)] <= 2.0)) and np.any(masses[(0.5, 2.0)] != 1.0)


def test_criteria_are_an_axis_of_the_same_program(tmp_path):
    """PR and NR members of three explorations in one program: each member equals its config trained alone,
    so the criterion and the exploration each member computes are its own."""
    traces = {}
    criteria = [("pr", "param"), ("nr", "ou"), ("nr", "none"), ("pr", "ou")]
    folders = train_population(TINY, [0.3], [1], str(tmp_path), progress=lambda s: None, trace_counter=traces,
                               criteria=criteria)
    assert traces == {"start": 1, "epoch": 1}, traces
    assert sorted(os.path.basename(f) for f, _ in folders.values()) == sorted(
        f"a0.3-s1-{m}-{x}" for m, x in criteria)
    actors = {}
    for m, x in criteria:
        folder, cfg = folders[(0.3, 1, (m, x))]
        assert (cfg.method, cfg.exploration) == (m, x)
        member, _ = assert_member_matches_its_run_alone(folder, cfg)
        actors[m, x] = jax.tree.leaves(member.actor)[0]
    for a, b in ((("pr", "ou"), ("nr", "ou")), (("nr", "ou"), ("nr", "none")), (("pr", "param"), ("pr", "ou"))):
        assert not np.allclose(actors[a], actors[b]), (a, b)  # each axis changes what is trained
    with pytest.raises(ConfigError, match="not DDPG"):
        train_population(TINY, [0.3], [1], str(tmp_path / "ddpg"), progress=lambda s: None,
                         criteria=[("pr", "ou"), ("baseline", "ou")])


def test_seed_mean_curve_against_numpy():
    rng = np.random.default_rng(0)
    returns = rng.normal(1000, 300, size=(3, 5))  # seeds x evaluation points
    rows = [[{"env_steps": 100 * (j + 1), "eval/env_steps": 100 * j, "wall_time": 10.0 * j + s,
              "eval/return": float(returns[s, j])} for j in range(5)] for s in range(3)]
    rows[1].append({"env_steps": 600, "wall_time": 60.0, "eval/return": 1e9})  # seed 1 ran one point further
    curve = seed_mean_curve(rows)
    np.testing.assert_allclose(curve["mean"], returns.mean(axis=0))
    assert curve["env_steps"] == [0, 100, 200, 300, 400] and curve["wall_time"] == [0, 10, 20, 30, 40]
    assert all(lo <= m <= hi for lo, m, hi in zip(curve["ci_low"], curve["mean"], curve["ci_high"]))
    j = int(np.argmax(returns.mean(axis=0)))
    assert curve["best"] == {"env_steps": 100 * j, "wall_time": 10.0 * j, "mean": returns.mean(axis=0)[j]}
    assert seed_mean_curve([rows[0], []]) == {}


def test_plan_chunks():
    assert plan_chunks(25, 10, 1000) == 25
    assert plan_chunks(25, 10, 100) == 9  # 3 equal chunks of 9 (the last padded)
    assert plan_chunks(3, 10, 5) == 1


def test_sweep_stopped_by_sigterm_resumes_bit_identical(tmp_path):
    """A sweep sent SIGTERM during epoch 1 saves the population (it has no periodic checkpoints) and raises
    Stopped; resumed, it ends with the same member checkpoints, bit for bit, as one run through; a
    finished chunk is then skipped. One member randomises its masses (fair's baselines), which its state
    carries through the checkpoint."""
    from arjax import checkpoint
    config = TINY.replace(episode_length=5)  # episodes end, so the randomised member's masses are redrawn
    quiet = lambda s: None
    ranges = [None, (0.5, 2.0)]
    whole = train_population(config, [0.3], [0], str(tmp_path / "whole"), progress=quiet, mass_ranges=ranges)
    terminate = lambda s: os.kill(os.getpid(), signal.SIGTERM) if s.startswith("epoch     1") else None
    handler = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Stopped, match="after epoch 1"):
        train_population(config, [0.3], [0], str(tmp_path / "split"), progress=terminate, mass_ranges=ranges)
    assert signal.getsignal(signal.SIGTERM) == handler
    assert checkpoint.latest_epoch(str(tmp_path / "split" / "population" / "N2-chunk0")) == 1
    for metrics in glob.glob(str(tmp_path / "split" / "*" / "metrics.jsonl")):  # as if epoch 1 took 1000 s
        row = json.loads(open(metrics).read())
        open(metrics, "w").write(json.dumps({**row, "wall_time": 1000.0}) + "\n")
    said, t0 = [], time.time()
    split = train_population(config, [0.3], [0], str(tmp_path / "split"), progress=said.append, resume=True,
                             mass_ranges=ranges)
    resumed_for = time.time() - t0
    assert any("resumed from epoch 1" in s for s in said), said
    assert not (tmp_path / "split" / "population").exists()
    trainer = make_trainer(config)
    for member in whole:
        states = []
        for folders in (whole, split):
            folder, cfg = folders[member]
            abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
            states.append(checkpoint.restore(f"{folder}/checkpoints", abstract, cfg.digest())[0])
            rows = [json.loads(l) for l in open(f"{folder}/metrics.jsonl")]
            assert [r["epoch"] for r in rows] == [1, 2]
            tb = read_events(f"{folder}/tensorboard")["training/env_steps"]  # each epoch once, after the resume too
            assert tb == [(r["env_steps"], r["env_steps"]) for r in rows]
        walls = [r["wall_time"] for r in rows]  # the split run's: its clock went on from epoch 1's
        assert 1000.0 < walls[1] < 1000.0 + resumed_for, walls
        for a, b in zip(*map(jax.tree.leaves, states)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert np.all(np.asarray(states[1].env.mass) == 1.0) == (member[-1] is None)
    said = []
    train_population(config, [0.3], [0], str(tmp_path / "split"), progress=said.append, resume=True,
                     mass_ranges=ranges)
    assert any("already finished" in s for s in said), said


def test_sweep_without_buffer_checkpoints_resumes_by_refilling(tmp_path):
    """--no-buffer-checkpoint: the population checkpoint that SIGTERM leaves holds no replay buffers; the
    resume refills them, says so, and finishes."""
    out = str(tmp_path / "sweep")
    terminate = lambda s: os.kill(os.getpid(), signal.SIGTERM) if s.startswith("epoch     1") else None
    # Two members, as in the tests above: the same population programs, so their compiles are cached.
    with pytest.raises(Stopped):
        train_population(TINY, [0.3], [0, 1], out, progress=terminate, include_buffer=False)
    population = tmp_path / "sweep" / "population" / "N2-chunk0"
    assert not list(population.glob("*/buffer")), list(population.rglob("*"))[:20]
    said = []
    folders = train_population(TINY, [0.3], [0, 1], out, progress=said.append, resume=True, include_buffer=False)
    assert any("without replay buffers" in s for s in said), said
    rows = [json.loads(l) for l in open(f"{folders[(0.3, 0)][0]}/metrics.jsonl")]
    assert [r["epoch"] for r in rows] == [1, 2]


def test_a_resume_without_buffer_checkpoints_keeps_the_replay_it_restores(tmp_path):
    """A chunk checkpointed with its replay and resumed under --no-buffer-checkpoint trains on from the restored
    replay (no refill: each member matches its run alone) and leaves the replay out of the final checkpoints,
    which on the large domains saves minutes of writes at the end of a device call."""
    from arjax import checkpoint
    out = str(tmp_path / "sweep")
    terminate = lambda s: os.kill(os.getpid(), signal.SIGTERM) if s.startswith("epoch     1") else None
    with pytest.raises(Stopped):
        train_population(TINY, [0.3], [0, 1], out, progress=terminate)
    said = []
    folders = train_population(TINY, [0.3], [0, 1], out, progress=said.append, resume=True, include_buffer=False)
    assert any("resumed from epoch 1" in s for s in said) and not any("refilling" in s for s in said), said
    folder, cfg = folders[(0.3, 1)]
    _, abstract = assert_member_matches_its_run_alone(folder, cfg)
    for folder, cfg in folders.values():
        assert checkpoint.restore(f"{folder}/checkpoints", abstract, cfg.digest())[2] is False


def test_sigterm_during_the_final_writes_lets_them_finish(tmp_path, monkeypatch):
    """A SIGTERM that arrives while a sweep writes its members' final checkpoints (which hold the replay buffers,
    gigabytes on the large domains) waits for every write, then stops; the same command then finds the chunk
    finished and trains nothing again. Under the CLIs' handler (arjax.cli.run_command) a SIGTERM outside an
    epoch otherwise stops at once."""
    from arjax import checkpoint
    from arjax.stopping import sigterm_stops_setup
    out, sent, real_save = str(tmp_path / "sweep"), [], checkpoint.save

    def save_and_terminate(directory, epoch, *args, **kwargs):
        if directory.endswith("checkpoints") and epoch == TINY.epochs and not sent:  # the first member's final write
            sent.append(directory)
            os.kill(os.getpid(), signal.SIGTERM)
        return real_save(directory, epoch, *args, **kwargs)

    monkeypatch.setattr(checkpoint, "save", save_and_terminate)
    with sigterm_stops_setup(), pytest.raises(Stopped, match=f"after epoch {TINY.epochs}, the last"):
        folders = train_population(TINY, [0.3], [0, 1], out, progress=lambda s: None)
    assert len(sent) == 1
    for name in ("a0.3-s0", "a0.3-s1"):
        assert checkpoint.latest_epoch(os.path.join(out, name, "checkpoints")) == TINY.epochs
        assert os.path.isfile(os.path.join(out, name, "policy.npz"))
    assert not os.path.exists(os.path.join(out, "population"))
    said = []
    folders = train_population(TINY, [0.3], [0, 1], out, progress=said.append, resume=True)
    assert any("already finished" in s for s in said) and not any(s.startswith("epoch") for s in said), said
    assert len(folders) == 2


def test_members_that_bring_back_only_their_exports_count_as_trained(tmp_path):
    """A sweep trained on another machine comes back as each member's config, metrics and exported policies,
    without checkpoints. The same call there finds every member finished and compiles nothing, so the
    experiments can evaluate it in a job of its own; an export of an earlier epoch or of another config, or
    metrics short of the last epoch, leave the member unfinished."""
    import shutil
    from arjax import export
    from arjax.sweep import member_finished
    trained, back = tmp_path / "trained", tmp_path / "back"
    folders = train_population(TINY, [0.3], [0, 1], str(trained), progress=lambda s: None)
    for path in trained.rglob("*"):
        if path.is_file() and (path.name in ("config.json", "metrics.jsonl", "sweep.json")
                               or path.suffix == ".npz") and "checkpoints" not in path.parts:
            (back / path.relative_to(trained)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(path, back / path.relative_to(trained))
    traces, said = {}, []
    again = train_population(TINY, [0.3], [0, 1], str(back), progress=said.append, resume=True, trace_counter=traces)
    assert traces == {} and any("already finished" in s for s in said), (traces, said)
    assert {k: v[1] for k, v in again.items()} == {k: v[1] for k, v in folders.items()}
    folder, cfg = again[(0.3, 1)]
    assert member_finished(folder, cfg.epochs, cfg.digest())
    assert not member_finished(folder, cfg.epochs)  # without the digest only checkpoints count
    policy = export.load_exported(os.path.join(folder, export.LATEST))
    assert not member_finished(folder, cfg.epochs, cfg.replace(alpha=0.2).digest())
    export.export_policy(os.path.join(folder, export.LATEST), policy.actor, policy.obs_stats, cfg, cfg.epochs - 1)
    assert not member_finished(folder, cfg.epochs, cfg.digest())
    export.export_policy(os.path.join(folder, export.LATEST), policy.actor, policy.obs_stats, cfg, cfg.epochs)
    assert member_finished(folder, cfg.epochs, cfg.digest())
    metrics = os.path.join(folder, "metrics.jsonl")
    rows = open(metrics).read().splitlines()
    open(metrics, "w").write("\n".join(rows[:-1]) + "\n")
    assert not member_finished(folder, cfg.epochs, cfg.digest())


def test_build_configs_applies_overrides_and_refuses_bad_ones():
    from arjax.config import ConfigError
    from arjax.sweep import build_configs, parse_args
    configs, alphas, seeds, lrs = build_configs(parse_args(
        ["--out", "x", "--preset", "fast", "--alphas", "0.1", "--seeds", "3", "--ratios", "5,10",
         "--rounds-per-step", "8", "--batch-size", "4096", "--replay-capacity", "2000000",
         "--ls-iterations", "6"]), "gpu")
    assert sorted(configs) == [5, 10] and alphas == [0.1] and seeds == [0, 1, 2]
    assert lrs == [(3e-4, 3e-4, 3e-4)]  # the fast preset's
    _, _, _, lrs = build_configs(parse_args(["--out", "x", "--actor-lrs", "3e-4,1e-4", "--critic-lrs", "1e-3"]),
                                 "gpu")
    assert lrs == [(3e-4, 3e-4, 1e-3), (1e-4, 1e-4, 1e-3)]  # the adversary follows the actor
    with pytest.raises(ConfigError, match="critic-lrs"):
        build_configs(parse_args(["--out", "x", "--critic-lrs", "1e-3,-1"]), "gpu")
    assert all(c.rounds_per_step == 8 and c.batch_size == 4096 and c.replay_capacity == 2_000_000
               and c.ls_iterations == 6 for c in configs.values())
    with pytest.raises(ConfigError, match="ls_iterations"):
        build_configs(parse_args(["--out", "x", "--ls-iterations", "0"]), "gpu")
    with pytest.raises(ConfigError, match="replay_capacity"):
        build_configs(parse_args(["--out", "x", "--preset", "fast", "--replay-capacity", "100"]), "gpu")
    with pytest.raises(ConfigError, match="rounds_per_step"):
        build_configs(parse_args(["--out", "x", "--rounds-per-step", "0"]), "gpu")
    # every Config field is a sweep flag, built as the train command line builds it (arjax.cli)
    configs, *_ = build_configs(parse_args(["--out", "x", "--preset", "fast", "--tau", "0.05", "--backbone", "td3",
                                            "--num-envs", "8", "--steps", "5e4", "--no-obs-norm"]), "gpu")
    (c,) = configs.values()
    assert (c.tau, c.backbone, c.num_envs, c.param_groups, c.total_steps, c.obs_norm) == (0.05, "td3", 8, 8, 50_000,
                                                                                         False)


def test_the_default_seed_count_is_named_before_anything_runs(capsys):
    from arjax.sweep import DEFAULT_SEEDS, build_configs, parse_args
    _, _, seeds, _ = build_configs(parse_args(["--out", "x"]), "gpu")
    assert seeds == list(range(DEFAULT_SEEDS)) and f"--seeds not given: {DEFAULT_SEEDS} seeds" in capsys.readouterr().err
    _, _, seeds, _ = build_configs(parse_args(["--out", "x", "--seeds", "2"]), "gpu")
    assert seeds == [0, 1] and capsys.readouterr().err == ""


def test_shards_of_a_job_array_merge_into_the_whole_sweeps_summary(tmp_path):
    """--shard 0/2 and 1/2 train one member each into one folder (their population checkpoints apart); a
    merge before both finish names the missing member; after, it gives the members and the summary of the
    same sweep trained whole, up to the float32 drift of vmaps of other sizes (as members against runs
    alone, assert_member_matches_its_run_alone)."""
    from arjax import checkpoint
    from arjax.config import ConfigError
    from arjax.sweep import members_by_ratio, merged_members, parse_shard, prepare_sweep_folder, shard_slice
    quiet = lambda s: None
    alphas, seeds = [0.0, 0.3], [0]
    whole = members_by_ratio(train_population(TINY, alphas, seeds, str(tmp_path / "whole"), progress=quiet))
    split = str(tmp_path / "split")
    for shard in ((0, 2), (1, 2)):  # each task of the array writes the same sweep.json
        prepare_sweep_folder(split, {TINY.ratio: TINY}, alphas, seeds, resume=False, shard=shard)
    train_population(TINY, alphas, seeds, split, progress=quiet, shard=(0, 2))
    with pytest.raises(ConfigError, match="a0.3-s0"):
        merged_members(split)
    train_population(TINY, alphas, seeds, split, progress=quiet, shard=(1, 2))
    merged = merged_members(split)
    assert set(merged[TINY.ratio]) == set(whole[TINY.ratio]) == {(0.0, 0), (0.3, 0)}
    abstract = jax.eval_shape(make_trainer(TINY).init, jax.random.PRNGKey(0))
    for key, (folder, cfg) in merged[TINY.ratio].items():
        a, _, _ = checkpoint.restore(f"{folder}/checkpoints", abstract, cfg.digest())
        b, _, _ = checkpoint.restore(f"{whole[TINY.ratio][key][0]}/checkpoints", abstract, cfg.digest())
        for x, y in zip(jax.tree.leaves((a.actor, a.critic, a.adversary)), jax.tree.leaves((b.actor, b.critic, b.adversary))):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)
    ours, theirs = summarise(merged, split), summarise(whole, str(tmp_path / "whole"))
    assert set(ours["members"]) == set(theirs["members"])
    for name, m in ours["members"].items():
        assert m["final_eval"] == pytest.approx(theirs["members"][name]["final_eval"], rel=1e-3)
    assert not os.path.exists(os.path.join(split, "population"))  # each shard removed its own when done
    assert shard_slice(list(range(5)), (0, 2)) + shard_slice(list(range(5)), (1, 2)) == list(range(5))
    assert shard_slice([1], (0, 2)) == [] and shard_slice([1], (1, 2)) == [1]  # more shards than members
    for bad in ("2/2", "-1/2", "1", "a/b"):
        with pytest.raises(ConfigError, match="shard"):
            parse_shard(bad)


def test_bad_shard_and_merge_of_no_sweep_are_one_line_errors(tmp_path, capsys):
    from arjax.sweep import main
    assert main(["--out", str(tmp_path / "a"), "--shard", "3/2"]) == 2
    assert main(["--out", str(tmp_path / "b"), "--merge"]) == 2
    assert main(["--merge"]) == 2  # a merge names the folder it merges: no default
    fused = tmp_path / "fused"  # the fair baselines' program: DDPG and DR-DDPG as one sweep of two mass ranges
    fused.mkdir()
    (fused / "sweep.json").write_text(json.dumps({"alphas": [0.0], "seeds": [0], "configs": {"1": "x"},
                                                  "mass_ranges": [None, [0.5, 2.0]]}))
    assert main(["--out", str(fused), "--merge"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4 and "shard='3/2'" in err[0] and "no sweep.json" in err[1], err
    assert err[2] == "error: --merge needs --out: the folder of the sweep whose shards have finished", err
    assert "spans several mass ranges" in err[3], err


def test_without_out_a_sweep_gets_a_folder_named_by_its_axes(tmp_path, capsys, monkeypatch):
    """`python -m arjax.sweep --alphas 0.01,0.1,0.2` needs no --out: the folder names env, method and every
    axis given, so the same command line finds its folder again (a resume, each shard) and another sweep
    gets another one."""
    from arjax.sweep import default_out, main, parse_args
    monkeypatch.chdir(tmp_path)
    assert main(["--plan", "--env", "inverted_pendulum", "--preset", "cpu", "--alphas", "0,0.1", "--seeds", "2",
                 "--steps", "2000", "--backend", "spring"]) == 0
    captured = capsys.readouterr()
    folder = os.path.join("runs", "sweep-inverted_pendulum-pr-a0_0.1-2seeds")
    assert f"note: --out not given: the sweep's folder is {folder}" in captured.err
    assert f"starts it in {folder}" in captured.out and not os.path.exists("runs")
    assert default_out(parse_args(["--alphas", "0.01,0.1,0.2"])) == os.path.join("runs", "sweep-hopper-pr-a0.01_0.1_0.2-5seeds")
    axes = parse_args(["--method", "nr", "--alphas", "0.1", "--seeds", "1", "--ratios", "1,10", "--critic-lrs", "1e-3,3e-4"])
    assert default_out(axes) == os.path.join("runs", "sweep-hopper-nr-a0.1-1seeds-n1_10-critic-lr0.001_0.0003")


def test_plan_prints_the_members_and_writes_nothing(tmp_path, capsys):
    from arjax.sweep import main
    out = tmp_path / "sweep"
    assert main(["--out", str(out), "--plan", "--env", "inverted_pendulum", "--preset", "cpu", "--alphas", "0,0.1",
                 "--seeds", "3", "--steps", "2000", "--backend", "spring"]) == 0
    text = capsys.readouterr().out
    assert "6 members (2 alphas x 3 seeds)" in text and "env steps)" in text and "nothing was trained" in text, text
    assert not out.exists()
