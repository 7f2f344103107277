"""The learning-speed benchmark (python -m arjax.bench --learning): its pure summaries against hand-worked
curves, its lever parsing, and one tiny end-to-end run whose table, JSON and CSV carry every field."""

import csv
import json
import re

import numpy as np
import pytest

from arjax.config import ConfigError
from arjax.learning_bench import averaged_actors, lever_slug, parse_lever, stable_from_of, summarise, thresholds_of, time_to, worst_fall


def test_time_to_is_the_first_wall_time_at_or_over_the_threshold():
    walls = [10.0, 20.0, 30.0, 40.0]
    assert time_to(walls, [5, 1000, 900, 2000], 1000) == 20.0
    assert time_to(walls, [5, 999.9, 900, 2000], 1000) == 40.0
    assert time_to(walls, [5, 6, 7, 8], 1000) is None


def test_worst_fall_counts_only_after_the_curve_first_reaches_the_start():
    # Before 2500 a fall from 2000 to 100 does not count; after it, 3000 -> 2100 is a 30% fall.
    assert worst_fall([2000, 100, 2600, 3000, 2100, 2900], 2500) == pytest.approx(0.3)
    assert worst_fall([2000, 100, 2400], 2500) is None
    assert worst_fall([2600, 2700, 2800], 2500) == 0.0


def test_each_domain_is_timed_to_its_own_target():
    assert thresholds_of("hopper") == (1000.0, 2000.0, 3000.0) and stable_from_of("hopper") == pytest.approx(2500.0)
    assert thresholds_of("halfcheetah")[-1] == 8000.0 and thresholds_of("humanoid")[-1] == 5000.0
    assert thresholds_of("swimmer") == (1000.0, 2000.0, 3000.0)  # no target of its own


def record_of(env, walls, seed_curves, lever="fast"):
    """A record as --json writes it, with only the fields the summaries, table, figure and CSV read."""
    curves = np.asarray(seed_curves, float)
    mean = curves.mean(axis=0)
    return {"lever": lever, "config": {"env": env}, "members": [[0.1, s] for s in range(len(curves))],
            "walls": list(walls), "env_steps": [0] * len(walls), "grad_steps": [0] * len(walls),
            "phases": {"ready_s": 5.0}, "updates_per_s": 1.0, "env_steps_per_s": 1.0, "device": "cpu",
            "by_alpha": {"0.1": {"mean_curve": mean.tolist(), "seed_curves": curves.tolist(),
                                 "final_mean": float(mean[-1]), "best_mean": float(mean.max()),
                                 "best_mean_at_s": float(walls[int(mean.argmax())])}}}


def test_summarise_times_the_mean_and_finds_each_seeds_fall():
    r = summarise(record_of("humanoid", [10, 20, 30, 40], [[0, 2000, 6000, 3000], [0, 4000, 4000, 5000]]),
                  (1000.0, 3000.0, 5000.0), 4000.0)
    entry = r["by_alpha"]["0.1"]
    # mean curve 0, 3000, 5000, 4000
    assert entry["time_to"] == {"1000": 20.0, "3000": 20.0, "5000": 30.0}
    assert entry["worst_fall_after"] == {"from": 4000.0, "per_seed": [pytest.approx(0.5), 0.0]}


def test_earlier_records_of_two_domains_are_retimed_to_their_own_targets(tmp_path, capsys):
    from arjax.bench import main
    walls = [10.0, 20.0, 30.0]
    a, b = tmp_path / "hopper.json", tmp_path / "cheetah.json"
    a.write_text(json.dumps([record_of("hopper", walls, [[500, 2600, 3100], [500, 2400, 2900]])]))
    b.write_text(json.dumps([record_of("halfcheetah", walls, [[500, 4500, 9000], [500, 3500, 7400]])]))
    assert main(["--learning-from", f"{a},{b}", "--figure", str(tmp_path / "both.png"),
                 "--csv", str(tmp_path / "both.csv")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [l for l in lines if l.endswith(":")] == ["hopper:", "halfcheetah:"]
    heads = [l.split() for l in lines if l.startswith("lever")]
    assert [h[2:5] for h in heads] == [["t>=1000", "t>=2000", "t>=3000"], ["t>=2000", "t>=4000", "t>=8000"]]
    rows = [l.split() for l in lines if l.startswith("fast")]
    assert rows[0][2:5] == ["20", "20", "30"]  # Hopper's mean 500, 2500, 3000
    assert rows[1][2:5] == ["20", "20", "30"] and rows[1][7] == "0.00"  # HalfCheetah's mean 4000 and 8200; no fall
    assert (tmp_path / "both.png").stat().st_size > 0
    # Given thresholds apply to every record.
    assert main(["--learning-from", f"{a},{b}", "--thresholds", "3000,100"]) == 0
    heads = [l.split() for l in capsys.readouterr().out.splitlines() if l.startswith("lever")]
    assert [h[2:4] for h in heads] == [["t>=100", "t>=3000"]] * 2


def test_averaged_actors_are_the_mean_of_the_snapshots_inside_the_window():
    walls = [0.0, 5.0, 10.0, 20.0]
    rng = np.random.default_rng(0)
    actors = [{"w": rng.normal(size=(2, 3)), "b": rng.normal(size=(2,))} for _ in walls]
    got = averaged_actors(walls, actors, 10.0)
    # (w - 10, w]: snapshot 0 alone; 0 and 1; 1 and 2 (0 is exactly 10 s old); 3 alone
    for i, members in enumerate([[0], [0, 1], [1, 2], [3]]):
        for k in ("w", "b"):
            np.testing.assert_allclose(got[i][k], np.mean([actors[j][k] for j in members], axis=0), rtol=1e-12)


def test_parse_lever_applies_overrides_and_refuses_bad_ones():
    c = parse_lever("fast backbone=td3 hidden=32,16 rounds_per_step=4 eval_inline=true steps=1e6")
    assert (c.backbone, c.hidden, c.rounds_per_step, c.eval_inline, c.total_steps) == ("td3", (32, 16), 4, True,
                                                                                       1_000_000)
    for bad in ("nosuch", "fast nofield=3", "fast backbone=sac", "fast rounds_per_step=1.5", "fast hidden",
                "fast eval_inline=yes"):
        with pytest.raises(ConfigError):
            parse_lever(bad)


def test_a_tiny_learning_run_reports_every_field(tmp_path, capsys):
    from arjax.bench import main
    lever = ("cpu backend=spring num_envs=4 batch_size=16 hidden=8,8 learning_starts=16 param_groups=2 "
             "steps_per_epoch=4 episode_length=20 ratio=1 replay_capacity=256 rounds_per_step=1")
    out = tmp_path / "lb.json"
    rc = main(["--learning", "inverted_pendulum", "--lever", lever, "--seeds", "2", "--alphas", "0,0.1",
               "--seconds", "1", "--snapshot-every", "0.01", "--learning-episodes", "2",
               "--json", str(out), "--csv", str(tmp_path / "lb.csv"), "--figure", str(tmp_path / "lb.png"),
               "--export", str(tmp_path / "policies"), "--target-actor", "--averaged-actor", "100"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "t>=3000" in printed and "upd/s" in printed and "floor/s" in printed
    assert re.search(rf"\n{re.escape(lever)} +0 ", printed)  # the whole lever names its row, however long
    record, target, averaged = json.loads(out.read_text())
    assert (target["lever"], averaged["lever"]) == (f"{lever} [target actor]", f"{lever} [actor averaged over 100 s]")
    for other in (target, averaged):
        assert other["walls"] == record["walls"] and other["grad_steps"] == record["grad_steps"]
        # The untrained snapshot: the target starts as a copy of the actor, and the average is that one snapshot.
        for alpha in ("0", "0.1"):
            assert [c[0] for c in other["by_alpha"][alpha]["seed_curves"]] == \
                [c[0] for c in record["by_alpha"][alpha]["seed_curves"]]
    assert record["lever"] == lever and record["members"] == [[0.0, 0], [0.0, 1], [0.1, 0], [0.1, 1]]
    assert record["config"]["backend"] == "spring"  # the lever's backend, not the env's default
    assert set(record["phases"]) == {"env_build_s", "init_prefill_s", "epoch_compile_s", "ready_s"}
    assert record["epochs"] >= 1 and record["updates_per_s"] > 0 and record["floor_steps_per_s"] > 0
    walls = record["walls"]
    assert len(walls) >= 2 and walls == sorted(walls)  # the ready snapshot, then one per epoch here
    assert record["grad_steps"][0] == 0 and record["grad_steps"][-1] == record["epochs"] * 4 * 2  # (N + 1) per step
    for alpha in ("0", "0.1"):
        entry = record["by_alpha"][alpha]
        curves = np.asarray(entry["seed_curves"])
        assert curves.shape == (2, len(walls)) and np.all(np.isfinite(curves)) and np.all(curves > 0)
        np.testing.assert_allclose(entry["mean_curve"], curves.mean(axis=0), rtol=1e-6)
        assert set(entry["time_to"]) == {"1000", "2000", "3000"}
        assert entry["best_mean"] == pytest.approx(max(entry["mean_curve"]))
    # Untrained members of both alphas start from the same init and episodes: the same first return.
    assert record["by_alpha"]["0"]["seed_curves"][0][0] == record["by_alpha"]["0.1"]["seed_curves"][0][0]
    rows = list(csv.DictReader(open(tmp_path / "lb.csv")))
    assert len(rows) == 3 * 2 * len(walls) and {"seed0", "seed1", "mean_return", "critic_updates"} <= set(rows[0])
    assert (tmp_path / "lb.png").stat().st_size > 0
    # --export: each member's last and best snapshot, in folders that load_policy reads
    import jax

    import arjax
    from arjax.export import load_exported
    for alpha in ("0", "0.1"):
        for seed in (0, 1):
            folder = tmp_path / "policies" / lever_slug(lever) / f"a{alpha}-s{seed}"
            curve = record["by_alpha"][alpha]["seed_curves"][seed]
            last, best = load_exported(str(folder / "policy.npz")), load_exported(str(folder / "policy_best.npz"))
            assert last.meta["eval_return"] == pytest.approx(curve[-1]) and last.meta["epoch"] == record["epochs"]
            assert best.meta["eval_return"] == pytest.approx(max(curve))
            assert (last.config.alpha, last.config.seed) == (float(alpha), seed)
            policy = arjax.load_policy(str(folder))
            assert np.all(np.isfinite(np.asarray(policy.act(np.zeros((3, policy.obs_stats.mean.shape[-1]))))))
            # The other views' exports: their own returns, and parameters other than the actor's (the target
            # moves by tau an update, the average over 100 s holds every snapshot of the run).
            for other, slug in ((target, "target-actor"), (averaged, "actor-averaged-over-100-s")):
                view = load_exported(str(tmp_path / "policies" / f"{lever_slug(lever)}-{slug}" / f"a{alpha}-s{seed}"
                                         / "policy.npz"))
                assert view.meta["eval_return"] == pytest.approx(other["by_alpha"][alpha]["seed_curves"][seed][-1])
                differ = [not np.allclose(x, y) for x, y in zip(jax.tree.leaves(view.actor), jax.tree.leaves(last.actor))]
                assert any(differ), slug


def test_bad_learning_input_fails_in_one_line_before_jax_compiles(capsys):
    from arjax.bench import main
    assert main(["--learning", "hoper"]) == 2
    assert main(["--learning", "hopper", "--lever", "fast batch_size=-3"]) == 2
    assert main(["--learning", "hopper", "--seconds", "0"]) == 2
    # a lever's backend is kept, so one the env cannot run on is refused before the first lever trains
    assert main(["--learning", "swimmer", "--lever", "fast", "--lever", "fast backend=mjx"]) == 2
    assert main(["--learning", "hopper", "--averaged-actor", "0"]) == 2
    assert main(["--learning", "hopper", "--thresholds", "1000,x"]) == 2
    lines = [l for l in capsys.readouterr().err.splitlines() if l]
    assert len(lines) == 6 and all(l.startswith("error: ") for l in lines) and "swimmer" in lines[3]
    assert "averaged-actor" in lines[4] and "thresholds" in lines[5]
