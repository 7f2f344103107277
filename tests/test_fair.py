"""experiments.fair, experiments.ddpg_schedule and their part of experiments.report, without training:
the arms and their programs, the tuned schedule's choice across calls, and the fair tables against
brute-force counts and loops."""

import dataclasses
import json
import os

import numpy as np
import pytest

from arjax.config import CPU, ConfigError, validate

TINY = validate(CPU.replace(env="hopper", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                            learning_starts=32, total_steps=60, episode_length=40, eval_envs=2, param_groups=2,
                            replay_capacity=1000, checkpoint_every=0, backend="spring"))


def test_fair_arms_are_named_as_evaluate_names_them_and_each_twin_shares_its_arms_program():
    from arjax.run_io import method_label
    from experiments.common import program_members, programs
    from experiments.fair import arms_for
    arms = arms_for(7)
    assert [method_label(a.config(CPU.replace(alpha=a.alphas[0]))) for a in arms] == [a.label for a in arms]
    groups = programs(arms, TINY)
    assert [[a.label for a, _ in g] for g in groups] == [["DDPG", "DDPG domain-randomised"],
                                                          ["NR a=0.0 N=1", "NR a=0.1 N=1"],
                                                          ["PR a=0.0 N=10", "PR a=0.1 N=10"]]
    assert [program_members(g, 5) for g in groups] == [10, 10, 10]
    (ddpg, c0), (dr, c1) = groups[0]  # the baselines differ in the mass range alone
    assert c1.mass_range == (0.5, 2.0) and c0 == c1.replace(mass_range=None)  # the evaluation's range (arjax.grid)
    for group in groups[1:]:  # a twin differs from its robust arm in alpha alone
        (twin, c0), (robust, c1) = group
        assert c0 == c1 and twin.alphas == (0.0,) and robust.alphas == (0.1,)
    assert {c.rounds_per_step for _, c in groups[0]} == {7}
    assert {c.rounds_per_step for g in groups[1:] for _, c in g} == {TINY.rounds_per_step}
    # without its twin's alpha in another arm, an arm of another alpha and range trains a program of its own
    lone = [arms[0], dataclasses.replace(arms[1], alphas=(0.1,))]
    assert [[a.label for a, _ in g] for g in programs(lone, TINY)] == [["DDPG"], ["DDPG domain-randomised"]]


def test_the_tuned_schedule_is_read_from_a_finished_search_only(tmp_path):
    from experiments.fair import experiment_arms, tuned_schedule
    path = tmp_path / "summary.json"
    with pytest.raises(ConfigError, match="run python -m experiments.ddpg_schedule first"):
        tuned_schedule(str(path))
    path.write_text(json.dumps({"arms": {}}))
    with pytest.raises(ConfigError, match="has not finished"):
        tuned_schedule(str(path))
    path.write_text(json.dumps({"chosen": {"rounds_per_step": 32}}))  # a search of rounds alone
    assert tuned_schedule(str(path)) == (32, "param")
    path.write_text(json.dumps({"chosen": {"rounds_per_step": 32, "exploration": "ou"}}))
    assert tuned_schedule(str(path)) == (32, "ou")
    ddpg, dr = experiment_arms(schedule=str(path))[:2]
    for a in (ddpg, dr):  # both DDPG arms take the whole tuned schedule
        assert (dict(a.changes)["rounds_per_step"], dict(a.changes)["exploration"]) == (32, "ou")
    assert dict(experiment_arms(schedule=str(path), ddpg_exploration="param")[0].changes)["exploration"] == "param"
    given = dict(experiment_arms(5, schedule=str(tmp_path / "none.json"))[0].changes)
    assert (given["rounds_per_step"], given["exploration"]) == (5, "param")


def test_fair_command_refuses_bad_input_in_one_line(capsys, tmp_path):
    from experiments import fair
    assert fair.main(["--envs", "hopper", "--ddpg-schedule", str(tmp_path / "none.json")]) == 2
    assert fair.main(["--envs", "hopper", "--ddpg-rounds", "0"]) == 2
    assert fair.main(["--envs", "hoper", "--ddpg-rounds", "8"]) == 2
    assert fair.main(["--envs", "hopper", "--ddpg-rounds", "8", "--ddpg-exploration", "gauss"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("error: ") for line in err), err
    assert "ddpg_schedule first" in err[0] and "ddpg_rounds=0" in err[1] and "hoper" in err[2]
    assert "ddpg_exploration='gauss'" in err[3]
    # The tuned rounds hold for the batch and physics they were searched at, not for another preset's.
    schedule = tmp_path / "schedule.json"
    schedule.write_text(json.dumps({"chosen": {"rounds_per_step": 88}, "preset_num_envs": 1024, "ls_iterations": 6}))
    plan = ["--envs", "hopper", "--ddpg-schedule", str(schedule), "--preset", "fast", "--plan", "--out",
            str(tmp_path / "o"), "--runs", str(tmp_path / "r")]
    assert fair.main(plan) == 2
    assert ("searched at {'num_envs': 1024, 'ls_iterations': 6}, this call trains at {'num_envs': 1024, "
            "'ls_iterations': None}") in capsys.readouterr().err
    assert fair.main(plan + ["--ls-iterations", "6"]) == 0
    assert "431,200 critic updates" in capsys.readouterr().out.splitlines()[0]  # DDPG at the tuned 88 rounds


def curve(returns, updates_per_eval=10):
    return [[1000 * (i + 1), updates_per_eval * (i + 1), float(i), float(r)] for i, r in enumerate(returns)]


def fake_training(scores, calls):
    """A stand-in for experiments.common.train_arms: each member's metrics.jsonl holds evaluations whose
    last three average to its arm's score, so the search's choice is known in advance."""
    def train(name, base, arms, seeds, runs_dir, progress, include_buffer, memory_fraction):
        calls.append((base, include_buffer))
        members = {}
        for a in arms:
            runs = []
            for s in seeds:
                folder = os.path.join(runs_dir, a.label.replace(" ", "_"), f"s{s}")
                os.makedirs(folder, exist_ok=True)
                target = scores[a.label] + s  # seeds 0 and 1: the arm's mean is its score + 0.5
                rounds = dict(a.changes)["rounds_per_step"]
                with open(os.path.join(folder, "metrics.jsonl"), "w") as f:
                    for i, r in enumerate([0.0, 0.0, target - 1, target, target + 1]):
                        f.write(json.dumps({"epoch": i + 1, "env_steps": 100 * (i + 1), "grad_steps": rounds * (i + 1),
                                            "wall_time": float(i), "eval/return": r}) + "\n")
                runs.append(folder)
            members[a.label] = (a, 0.0, runs)
        return members
    return train


def test_ddpg_schedule_keeps_earlier_calls_and_chooses_by_its_rule(tmp_path, monkeypatch):
    from experiments import ddpg_schedule
    out, runs = str(tmp_path / "out"), str(tmp_path / "runs")
    common = ["--preset", "cpu", "--seeds", "2", "--steps", "1e5", "--rounds", "1,4,11", "--out", out, "--runs", runs]
    # rounds 11 scores highest, but rounds 4 is within 5% of it with fewer updates: the rule picks rounds 4.
    calls = []
    monkeypatch.setattr(ddpg_schedule, "train_arms",
                        fake_training({"DDPG rounds=1": 500.0, "DDPG rounds=4": 980.0, "DDPG rounds=11": 1000.0}, calls))
    lines = []
    args = ddpg_schedule.parser().parse_args(common + ["--arms", "DDPG rounds=1,DDPG rounds=11"])
    first = ddpg_schedule.search(args, common, progress=lines.append)
    assert sorted(first["arms"]) == ["DDPG rounds=1", "DDPG rounds=11"] and "chosen" not in first
    assert any("still to train: DDPG rounds=4" in line for line in lines)
    job = ["--arms", "DDPG rounds=4", "--no-buffer-checkpoint"]
    second = ddpg_schedule.search(ddpg_schedule.parser().parse_args(common + job), common, progress=lines.append)
    assert [buffer for _, buffer in calls] == [True, False]
    assert sorted(second["arms"]) == ["DDPG rounds=1", "DDPG rounds=11", "DDPG rounds=4"]
    assert second["arms"]["DDPG rounds=11"] == first["arms"]["DDPG rounds=11"]  # kept from the first call
    assert second["chosen"]["rounds_per_step"] == 4 and second["chosen"]["rule"] == ddpg_schedule.RULE
    # each seed's end is the mean of its last three evaluations: (t - 1 + t + t + 1) / 3 = t
    assert second["arms"]["DDPG rounds=4"]["end_return"]["per_seed"] == [980.0, 981.0]
    assert json.loads(open(os.path.join(out, "summary.json")).read())["chosen"]["label"] == "DDPG rounds=4"
    with pytest.raises(ConfigError, match="another --out"):  # other physics into the same summary
        ddpg_schedule.search(ddpg_schedule.parser().parse_args(common + ["--ls-iterations", "6"]), common,
                             progress=lines.append)
    with pytest.raises(ConfigError, match="another --out"):  # another budget into the same summary
        ddpg_schedule.search(ddpg_schedule.parser().parse_args([a if a != "1e5" else "2e5" for a in common]), common,
                             progress=lines.append)


def test_ddpg_schedule_calls_running_at_once_into_one_out_keep_each_others_arms(tmp_path, monkeypatch):
    """A second call into the same --out starts and finishes while the first is training: the first's
    summary, written last, holds both calls' arms and the choice."""
    from experiments import ddpg_schedule
    out, runs = str(tmp_path / "out"), str(tmp_path / "runs")
    common = ["--preset", "cpu", "--seeds", "2", "--steps", "1e5", "--rounds", "1,4", "--out", out, "--runs", runs]
    train = fake_training({"DDPG rounds=1": 500.0, "DDPG rounds=4": 900.0}, [])

    def train_while_another_call_runs(name, base, arms, *rest, **keywords):
        if arms[0].label == "DDPG rounds=1":
            monkeypatch.setattr(ddpg_schedule, "train_arms", train)
            other = ddpg_schedule.search(ddpg_schedule.parser().parse_args(common + ["--arms", "DDPG rounds=4"]),
                                         common, progress=lambda line: None)
            assert sorted(other["arms"]) == ["DDPG rounds=4"]
        return train(name, base, arms, *rest, **keywords)

    monkeypatch.setattr(ddpg_schedule, "train_arms", train_while_another_call_runs)
    first = ddpg_schedule.search(ddpg_schedule.parser().parse_args(common + ["--arms", "DDPG rounds=1"]), common,
                                 progress=lambda line: None)
    assert list(first["arms"]) == ["DDPG rounds=1", "DDPG rounds=4"]
    assert first["chosen"]["label"] == "DDPG rounds=4"
    assert json.loads(open(os.path.join(out, "summary.json")).read()) == first


def test_held_lock_waits_for_the_holder(tmp_path):
    import threading
    from arjax.folder_lock import held_lock
    path = str(tmp_path / "sub" / ".lock")
    order, holding, release = [], threading.Event(), threading.Event()

    def holder():
        with held_lock(path):
            order.append("first in")
            holding.set()
            release.wait(10)
            order.append("first out")

    def waiter():
        holding.wait(10)
        with held_lock(path):
            order.append("second in")

    threads = [threading.Thread(target=holder), threading.Thread(target=waiter)]
    for t in threads:
        t.start()
    holding.wait(10)
    threads[1].join(0.5)  # the second must still be waiting for the lock
    release.set()
    for t in threads:
        t.join(10)
    assert order == ["first in", "first out", "second in"], order


def test_the_schedule_rule_takes_the_best_unless_a_cheaper_one_is_within_five_percent():
    from experiments.ddpg_schedule import choose
    entry = lambda r, end: {"changes": {"rounds_per_step": r}, "curves": [curve([0, 0, end, end, end])]}
    assert choose({"a": entry(8, 500), "b": entry(32, 1000), "c": entry(88, 900)})["label"] == "b"
    assert choose({"a": entry(8, 960), "b": entry(32, 1000), "c": entry(88, 990)})["label"] == "a"
    assert choose({"a": entry(8, 940), "b": entry(32, 1000)})["label"] == "b"
    assert choose({"a": {"changes": {"rounds_per_step": 8}, "curves": [[]]}}) is None
    # An exploration scheme is part of the schedule: the choice names it (parameter noise where unnamed).
    ou = lambda r, end: {**entry(r, end), "changes": {"rounds_per_step": r, "exploration": "ou"}}
    assert choose({"a": entry(8, 500), "b": ou(8, 1000)})["exploration"] == "ou"
    assert choose({"a": entry(8, 1000), "b": ou(8, 500)})["exploration"] == "param"


def test_ddpg_schedule_searches_each_exploration_at_every_rounds(tmp_path, monkeypatch, capsys):
    from experiments import ddpg_schedule
    arms = ddpg_schedule.arms_for([8, 32], ["param", "ou"])
    assert [a.label for a in arms] == ["DDPG rounds=8", "DDPG rounds=32", "DDPG rounds=8 exploration=ou",
                                       "DDPG rounds=32 exploration=ou"]
    assert [(dict(a.changes)["rounds_per_step"], dict(a.changes)["exploration"]) for a in arms] == [
        (8, "param"), (32, "param"), (8, "ou"), (32, "ou")]
    out, runs = str(tmp_path / "out"), str(tmp_path / "runs")
    common = ["--preset", "cpu", "--seeds", "2", "--steps", "1e5", "--rounds", "1,4", "--explorations", "param,ou",
              "--out", out, "--runs", runs]
    monkeypatch.setattr(ddpg_schedule, "train_arms", fake_training(
        {"DDPG rounds=1": 500.0, "DDPG rounds=4": 600.0, "DDPG rounds=1 exploration=ou": 900.0,
         "DDPG rounds=4 exploration=ou": 1000.0}, []))
    summary = ddpg_schedule.search(ddpg_schedule.parser().parse_args(common), common, progress=lambda line: None)
    assert summary["chosen"]["label"] == "DDPG rounds=4 exploration=ou" and summary["chosen"]["exploration"] == "ou"
    for bad in ("param,param", "gauss", ","):
        with pytest.raises(ConfigError, match="explorations="):
            ddpg_schedule.search(ddpg_schedule.parser().parse_args(common[:-4] + ["--explorations", bad, "--out", out]),
                                 common, progress=lambda line: None)


def poi_by_loops(x, y):
    """P(X > Y) + P(X = Y) / 2 per mass point by counting every pair of runs, then the mean over masses."""
    per_mass = []
    for m in range(len(x[0])):
        wins = sum((a[m] > b[m]) + 0.5 * (a[m] == b[m]) for a in x for b in y)
        per_mass.append(wins / (len(x) * len(y)))
    return sum(per_mass) / len(per_mass)


def synthetic_fair(env="hopper", ddpg_nominal=1500.0, pr_gain=400.0, seed=0):
    """A fair summary as experiments.common writes it, with mass curves that are known by construction."""
    from arjax.stats import bootstrap_ci
    from experiments.report import FAIR_BASELINES, FAIR_ROBUST
    masses = [0.5, 0.75, 1.0, 1.5, 2.0]
    rng = np.random.default_rng(seed)
    arms = {}
    for i, (label, _) in enumerate(FAIR_BASELINES + FAIR_ROBUST):
        level = ddpg_nominal + (pr_gain if label == "PR a=0.1 N=10" else 20.0 * i)
        grid = np.array([[level - 300 * abs(m - 1.0) + rng.normal(0, 30) for m in masses] for _ in range(5)])
        entry = {"changes": {"rounds_per_step": 32} if label.startswith("DDPG") else {}, "alpha": 0.0,
                 "critic_updates": [1000 * (i + 1)] * 5, "final_train_eval": [level] * 5,
                 "curves": [curve(np.linspace(0, level, 20)) for _ in range(5)],
                 "mass_grid": {"masses": masses, "per_seed": grid.tolist()}}
        probs = [0.0, 0.1, 0.3, 0.5]
        noise = np.array([[level * (1 - p) + rng.normal(0, 30) for p in probs] for _ in range(5)])
        entry["noise_grid"] = {"probs": probs, "per_seed": noise.tolist()}
        for key, values in (("nominal", grid[:, 2]), ("mass_mean", grid.mean(1)), ("mass_worst", grid.min(1)),
                            ("noise_mean", noise.mean(1))):
            mean, lo, hi = bootstrap_ci(values[:, None])
            entry[key] = {"per_seed": values.tolist(), "mean": float(mean[0]), "ci_low": float(lo[0]),
                          "ci_high": float(hi[0])}
        arms[label] = entry
    return {"experiment": f"fair/{env}", "command": "python -m experiments.fair", "env": env, "seeds": list(range(5)),
            "total_steps": 5_000_000, "preset_num_envs": 1024, "grids": ["mass"], "episodes": {"mass": 100},
            "device": "NVIDIA H100 80GB HBM3", "arms": arms}


def test_fair_tables_against_loops_and_the_verdict_rules(tmp_path):
    from experiments import report
    summary = synthetic_fair()
    arms = summary["arms"]
    poi = report.fair_improvements(summary)
    for robust, _ in report.FAIR_ROBUST:
        for base, _ in report.FAIR_BASELINES:
            want = poi_by_loops(arms[robust]["mass_grid"]["per_seed"], arms[base]["mass_grid"]["per_seed"])
            assert poi[robust][base].value == pytest.approx(want, abs=1e-12)
            assert poi[robust][base].lo <= poi[robust][base].value <= poi[robust][base].hi
    assert poi["PR a=0.1 N=10"]["DDPG"].value == 1.0  # 400 above, noise of 30: every pair
    noise = report.fair_improvements(summary, report.summary_grids(summary, "noise_grid"))
    noise_table = "\n".join(report.fair_table(summary)).split("the noise grid")[1]
    for robust, name in report.FAIR_ROBUST:
        for base, _ in report.FAIR_BASELINES:
            want = poi_by_loops(arms[robust]["noise_grid"]["per_seed"], arms[base]["noise_grid"]["per_seed"])
            assert noise[robust][base].value == pytest.approx(want, abs=1e-12)
        row = " | ".join(report.estimate_cell(noise[robust][b], 2) for b, _ in report.FAIR_BASELINES)
        assert f"| {name} | {row} |" in noise_table
    st = report.fair_statistics(arms["DDPG"])
    grid = np.asarray(arms["DDPG"]["mass_grid"]["per_seed"])
    flat = np.sort(grid.ravel())
    assert st["mass_iqm"].value == pytest.approx(flat[6:19].mean())  # 25 scores: 6 cut at each end
    assert st["relative"].value == pytest.approx(grid.mean() / grid[:, 2].mean())
    table = "\n".join(report.fair_table(summary))
    assert "| DDPG, tuned schedule (32 rounds per step) | 1,000 |" in table
    summary["arms"]["DDPG"]["changes"]["exploration"] = "ou"
    assert "| DDPG, tuned schedule (32 rounds per step, ou noise) | 1,000 |" in "\n".join(report.fair_table(summary))
    assert "| PR alpha 0.1, N 10 | 6,000 | " in table and "| 1.00 [1.00, 1.00] |" in table
    assert report.fair_verdict(summary).endswith("this agrees with the paper, which reports PR above the baseline here.")
    # PR's level is 400 above its twin's: above it on both grids, every pair of runs.
    twins = report.twin_lines(report.grid_improvements(summary))
    assert twins[1] == ("PR alpha 0.1, N 10 against its twin at alpha 0 (alpha alone differs): P(improvement) "
                        "1.00 [1.00, 1.00] on the mass grid (above it), 1.00 [1.00, 1.00] on the noise grid (above it).")
    assert twins[0].startswith("NR alpha 0.1, N 1 against its twin at alpha 0") and len(twins) == 2
    # A twin with PR's own returns ties it (P = 0.5); one 400 above lies above PR.
    swapped = json.loads(json.dumps(summary))
    pr, twin = swapped["arms"]["PR a=0.1 N=10"], swapped["arms"]["PR a=0.0 N=10"]
    twin["mass_grid"], twin["noise_grid"] = pr["mass_grid"], json.loads(json.dumps(pr["noise_grid"]))
    twin["noise_grid"]["per_seed"] = (np.asarray(pr["noise_grid"]["per_seed"]) + 400).tolist()
    assert report.twin_lines(report.grid_improvements(swapped))[1].endswith("on the mass grid (not told apart), "
                                                  "0.00 [0.00, 0.00] on the noise grid (below it).")
    pendulum = synthetic_fair("inverted_pendulum", ddpg_nominal=950.0)
    assert "**disagrees** with the paper, which reports PR below" in report.fair_verdict(pendulum)
    unlearned = synthetic_fair(ddpg_nominal=600.0)
    assert report.fair_verdict(unlearned).endswith(report.NOT_LEARNED + ".")
    tied = synthetic_fair(pr_gain=0.0)  # PR at the tuned DDPG's level: the interval holds 0.5
    assert "not told apart" in report.fair_verdict(tied) and "inconclusive" in report.fair_verdict(tied)
    # The glance table's cell says the same word as each section's check.
    assert [report.agreement_cell(s) for s in (summary, pendulum, unlearned, tied)] == [
        "agrees (paper: above)", "**disagrees** (paper: below)", "not learned (paper: above)",
        "inconclusive (paper: above)"]
    # A section whose check disagrees with the paper says once that the simulator may be why; one that
    # agrees does not.
    for name, s in (("pendulum", pendulum), ("hopper", summary)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps(s))
    text = report.section(str(tmp_path / "pendulum" / "summary.json"), str(tmp_path / "RESULTS.md"))
    assert text.count(report.PHYSICS_NOTE) == 1 and "gym's MuJoCo -v2 tasks" in text
    assert report.PHYSICS_NOTE not in report.section(str(tmp_path / "hopper" / "summary.json"),
                                                     str(tmp_path / "RESULTS.md"))


def test_the_heatmaps_probability_of_improvement_against_loops(tmp_path):
    # eval_mass_noise.npz as arjax.evaluate writes it: seeds x masses x noise probabilities x episodes per method
    from experiments import report
    summary = synthetic_fair()
    labels = [label for label, _ in report.FAIR_BASELINES + report.FAIR_ROBUST]
    rng = np.random.default_rng(1)
    returns = {label: rng.normal(100.0 * i, 150.0, size=(5, 3, 4, 2)) for i, label in enumerate(labels)}
    np.savez(tmp_path / "eval_mass_noise.npz", labels=np.asarray(labels),
             **{f"returns_{j}": returns[label] for j, label in enumerate(labels)})
    assert "mass x noise" not in "\n".join(report.fair_table(summary, str(tmp_path / "elsewhere")))
    table = "\n".join(report.fair_table(summary, str(tmp_path)))
    heat = report.fair_improvements(summary, report.heatmap_grids(str(tmp_path)))
    for robust, name in report.FAIR_ROBUST:
        for base, _ in report.FAIR_BASELINES:
            # each seed's mean over its episodes, compared point by point over the 12 (mass, noise) points
            want = poi_by_loops(returns[robust].mean(-1).reshape(5, 12).tolist(),
                                returns[base].mean(-1).reshape(5, 12).tolist())
            assert heat[robust][base].value == pytest.approx(want, abs=1e-12)
        row = " | ".join(report.estimate_cell(heat[robust][b], 2) for b, _ in report.FAIR_BASELINES)
        assert f"| {name} | {row} |" in table.split("mass x noise grid")[1]


def test_the_budget_rule_says_whether_the_tuned_ddpg_stopped_rising():
    from experiments.report import budget_note, stopped_rising
    rising = [curve(np.linspace(0, 2000, 20)) for _ in range(3)]
    flat = [curve(np.r_[np.linspace(0, 2000, 10), np.full(10, 2000.0)]) for _ in range(3)]
    assert stopped_rising(rising)[0] is False and stopped_rising(flat)[0] is True
    # the last fifth (evaluations 16-19) against the fifth before (12-15) of the seed-mean curve
    steps = np.linspace(0, 2000, 20)
    assert stopped_rising(rising)[1:] == pytest.approx((steps[16:].mean(), steps[12:16].mean()))
    assert stopped_rising([curve(range(5))])[0] is None
    assert "**was still rising**" in budget_note({"arms": {"DDPG": {"curves": rising}}})
    assert "had stopped rising" in budget_note({"arms": {"DDPG": {"curves": flat}}})
    assert "below the rule's" not in budget_note({"total_steps": 5_000_000, "arms": {"DDPG": {"curves": flat}}})
    assert "**1,000,000 env steps are below the rule's 5,000,000.**" in budget_note(
        {"total_steps": 1_000_000, "arms": {"DDPG": {"curves": flat}}})
    # 5M env steps evaluated inline give 5 points (one per 1000-step window of 1024 envs): too few. So fair's
    # tuned DDPG evaluates separately every 5 epochs, even in a command that asks the others for --eval-inline,
    # which gives the 49-epoch program 10 evaluations.
    assert "every 5 epochs" in budget_note({"arms": {"DDPG": {"curves": [curve(range(5))]}}})
    from experiments.report import budget_verdict
    assert [budget_verdict({"total_steps": 5_000_000, "arms": {"DDPG": {"curves": c}}})
            for c in (rising, flat, [curve(range(5))])] == ["DDPG still rising", "met", "too few evaluations"]
    assert budget_verdict({"total_steps": 1_000_000, "arms": {"DDPG": {"curves": flat}}}) == "below 5M env steps"
    assert budget_verdict({"arms": {}}) == "no tuned DDPG"
    # InvertedPendulum returns at most 1000: a last fifth of 960 cannot rise 5% more, one of 940 can.
    for top, verdict in ((960.0, "met"), (940.0, "DDPG still rising")):
        capped = [curve(np.r_[np.linspace(0, 700, 16), np.full(4, top)]) for _ in range(3)]
        summary = {"env": "inverted_pendulum", "total_steps": 5_000_000, "arms": {"DDPG": {"curves": capped}}}
        assert budget_verdict(summary) == verdict
        assert budget_verdict({**summary, "env": "hopper"}) == "DDPG still rising"
    at_cap = [curve(np.r_[np.linspace(0, 700, 16), np.full(4, 960.0)])]
    assert "as far as it can" in budget_note({"env": "inverted_pendulum", "total_steps": 5_000_000,
                                              "arms": {"DDPG": {"curves": at_cap}}})
    from arjax.config import PRESETS
    from arjax.loop import evaluation_due
    from experiments.fair import arms_for
    inline = PRESETS["fast"].replace(env="hopper", total_steps=5_000_000, eval_inline=True)
    dense = arms_for(88)[0].config(inline)
    # both baselines evaluate separately (one program), the robust arms as the command says
    assert dense.epochs == 49 and not dense.eval_inline and arms_for(88)[1].config(inline) == dense.replace(
        mass_range=(0.5, 2.0)) and all(a.config(inline).eval_inline for a in arms_for(88)[2:])
    due = [e for e in range(dense.epochs) if evaluation_due(dense, e, dense.epochs, {}, 0)[0] == "separate"]
    assert len(due) == 10 and stopped_rising([curve(np.linspace(0, 2000, len(due)))])[0] is False


def test_report_draws_the_fair_sections_and_the_seven_domain_figure(tmp_path):
    from experiments import report
    results = tmp_path / "results"
    for env in ("hopper", "walker2d"):
        folder = results / "fair" / env
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps(synthetic_fair(env)))
    entry = lambda r, end, **changes: {"changes": {"rounds_per_step": r, **changes}, "critic_updates": [r * 1000],
                                       "end_return": {"mean": end, "ci_low": end - 1, "ci_high": end + 1},
                                       "curves": [curve([0, end / 2, end])] * 3}
    # stored out of order: the report lists parameter noise first, then each other scheme, by rounds
    schedule = {"experiment": "ddpg_schedule", "commands": ["ddpg_schedule --arms a", "ddpg_schedule --arms b"],
                "env": "hopper",
                "seeds": [0, 1, 2], "total_steps": 5_000_000, "preset_num_envs": 1024, "device": "NVIDIA H100 80GB HBM3",
                "arms": {"DDPG rounds=8 exploration=ou": entry(8, 9, exploration="ou"), "DDPG rounds=32": entry(32, 32),
                         "DDPG rounds=8": entry(8, 8)},
                "chosen": {"label": "DDPG rounds=32", "rule": "the rule"}}
    (results / "ddpg_schedule").mkdir()
    (results / "ddpg_schedule" / "summary.json").write_text(json.dumps(schedule))
    text = report.build(str(results), str(tmp_path / "RESULTS.md"))
    assert "## The fair comparison at a glance" in text
    rows = [r for r in text.splitlines() if r.startswith("| ") and " steps x 5 seeds " in r]
    assert [r.split(" |")[0] for r in rows] == ["| hopper", "| walker2d"]
    assert all(r.endswith(f" | {report.agreement_cell(synthetic_fair(env))} |") for r, env in zip(rows, ("hopper", "walker2d")))
    assert report.agreement_cell(synthetic_fair("hopper")) == "agrees (paper: above)"
    assert text.count("not run yet") == 5 and "The paper's three arms" not in text
    assert "![fair_mass_panels.png](results/fair/fair_mass_panels.png)" in text
    assert (results / "fair" / "fair_mass_panels.png").stat().st_size > 10_000
    for env in ("hopper", "walker2d"):
        assert (results / "fair" / env / "learning_fair.png").exists()
        assert f"![learning_fair.png](results/fair/{env}/learning_fair.png)" in text
    schedule_rows = [r for r in text.splitlines() if r.startswith("| DDPG rounds=")]
    assert schedule_rows == ["| DDPG rounds=8 | 8,000 | 8 [7, 9] |", "| DDPG rounds=32 | 32,000 | 32 [31, 33] |",
                             "| DDPG rounds=8 exploration=ou | 8,000 | 9 [8, 10] |"]
    assert "Chosen: **DDPG rounds=32**, by the rule: the rule." in text
    assert "`ddpg_schedule --arms a` and `ddpg_schedule --arms b` (calls that each added their schedules" in text
    assert "![learning_schedule.png](results/ddpg_schedule/learning_schedule.png)" in text
    assert (results / "ddpg_schedule" / "learning_schedule.png").stat().st_size > 10_000


def test_the_fair_grid_figures_follow_the_tables_order_and_names(tmp_path, monkeypatch):
    from arjax import plots
    from experiments import report
    stats = lambda v: {"mean": [v], "ci_low": [v - 1], "ci_high": [v + 1], "seeds": [0, 1]}
    # in the order the evaluation's parts came, with an arm the tables do not know last but one
    results = {"grid": "mass", "env": "hopper", "episodes": 100, "masses": [1.0, 2.0], "noise_probs": [0.0],
               "methods": {"PR a=0.1 N=10": stats(3.0), "other": stats(9.0), "DDPG": stats(1.0),
                           "NR a=0.0 N=1": stats(2.0)}}
    ordered = report.fair_grid_results(results)
    assert list(ordered["methods"]) == ["DDPG, tuned schedule", "NR's twin at alpha 0", "PR alpha 0.1, N 10", "other"]
    assert ordered["methods"]["PR alpha 0.1, N 10"] == results["methods"]["PR a=0.1 N=10"]
    assert list(results["methods"])[0] == "PR a=0.1 N=10"  # the evaluation's own results are left as they are
    folder = tmp_path / "results" / "fair" / "hopper"
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text(json.dumps(synthetic_fair()))
    (folder / "eval_mass.json").write_text(json.dumps(results))
    drawn = []
    monkeypatch.setattr(plots, "plot_grid", lambda r, path: drawn.append((list(r["methods"]), path)))
    report.build(str(tmp_path / "results"), str(tmp_path / "RESULTS.md"))
    assert drawn == [(list(ordered["methods"]), str(folder / "eval_mass.png"))]


def test_assembly_records_the_evaluation_schedule_the_members_had():
    from experiments.assemble import as_trained
    from experiments.fair import arms_for
    dr = arms_for(88)[1]  # evaluates separately every 5 epochs now; earlier parts evaluated inline
    earlier = [TINY.replace(eval_inline=True, eval_every=10, seed=s) for s in range(2)]
    changes = dict(as_trained(dr, earlier).changes)
    assert changes == {**dict(dr.changes), "eval_inline": True, "eval_every": 10}
    assert as_trained(dr, [TINY.replace(eval_inline=False, eval_every=5)]) == dr
    with pytest.raises(ConfigError, match="one arm, one evaluation schedule"):
        as_trained(dr, [earlier[0], earlier[1].replace(eval_inline=False)])


def test_plan_prints_the_programs_and_trains_nothing(capsys, tmp_path):
    from experiments import fair
    assert fair.main(["--envs", "hopper,walker2d", "--ddpg-rounds", "8", "--preset", "fast", "--steps", "5e6",
                      "--plan", "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 6 and not (tmp_path / "runs").exists() and not (tmp_path / "out").exists()
    # fast: 1024 envs x 100 steps an epoch; 5e6 steps less the 20-step prefill are 49 epochs of 100 steps
    # at 8 rounds: DDPG 1 critic update a round, PR N + 1 = 11
    assert lines[0] == ("[fair hopper] program 1 of 3: DDPG, DDPG domain-randomised: 10 members, 5,000,000 env steps "
                        "and 39,200 critic updates each")
    assert lines[2] == ("[fair hopper] program 3 of 3: PR a=0.0 N=10, PR a=0.1 N=10: 10 members, 5,000,000 env "
                        "steps and 431,200 critic updates each")
    assert lines[3].startswith("[fair walker2d] program 1 of 3: DDPG, DDPG domain-randomised:")
    # --concurrent K adds the order its programs would start in: the most members, then the most updates, first
    assert fair.main(["--envs", "hopper", "--ddpg-rounds", "8", "--preset", "fast", "--steps", "5e6", "--plan",
                      "--concurrent", "3", "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[3:] == ["[fair hopper] --concurrent 3: 3 at once, the largest first: programs 3, 2, 1"]


@pytest.mark.parametrize("module, argv, first", [
    # PR and NR of every N and exploration: one program (experiments.common.fuse_criteria)
    ("hopper_ablation", ["--full"], "[hopper_ablation hopper] program 1 of 1: PR N=1 none, PR N=2 none, PR N=5 none, "
                                    "PR N=10 none, PR N=20 none, PR N=1 ou"),
    ("deeper", [], "[deeper hopper] program 1 of 6: PR a=0.1 N=10: 3 members"),
    ("ddpg_schedule", [], "[ddpg_schedule hopper] program 1 of 3: DDPG rounds=8: 3 members")])
def test_every_experiment_plans_without_training(module, argv, first, capsys, tmp_path):
    import importlib
    main = importlib.import_module(f"experiments.{module}").main
    assert main(argv + ["--preset", "fast", "--plan", "--runs", str(tmp_path / "r"), "--out", str(tmp_path / "o")]) == 0
    assert capsys.readouterr().out.splitlines()[0].startswith(first)
    assert not (tmp_path / "r").exists() and not (tmp_path / "o").exists()


def test_assemble_takes_the_ddpg_schedule_for_fair_only(capsys, tmp_path):
    from experiments.assemble import main
    common = ["--evals", str(tmp_path), "--training", str(tmp_path), "--out", str(tmp_path / "o"), "--device", "cpu",
              "--command", "c", "--ddpg-rounds", "3"]
    assert main(["--experiment", "domains"] + common) == 2
    assert "--ddpg-rounds is an option of experiments.fair" in capsys.readouterr().err
    assert main(["--experiment", "fair"] + common) == 2  # the schedule is taken; the empty folder is refused
    assert f"no eval_<grid>.json in {tmp_path}\n" in capsys.readouterr().err
    # An experiment's --out given where its env folder was meant: the error names the env folder.
    (tmp_path / "hopper").mkdir()
    (tmp_path / "hopper" / "eval_mass.json").write_text("{}")
    assert main(["--experiment", "fair"] + common) == 2
    assert f"no eval_<grid>.json in {tmp_path}; the env folders in it are {tmp_path / 'hopper'}" in capsys.readouterr().err


def test_an_inline_evaluation_is_plotted_at_its_snapshots_critic_updates(tmp_path):
    """An inline evaluation's row comes a window after the snapshot it scored: the summary's curve puts it
    at the snapshot's env steps and at the critic updates made by then, counted by hand here."""
    from experiments.common import Arm, arm_entry
    config = TINY.replace(method="pr", ratio=2, rounds_per_step=3, eval_inline=True)
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"config": config.to_dict()}))
    n, prefill, per_step = config.num_envs, config.prefill_steps, 3 * (2 + 1)  # rounds x (N + 1)
    rows = [{"env_steps": (prefill + 40) * n, "grad_steps": 40 * per_step, "wall_time": 1.0,
             "eval/env_steps": 0, "eval/return": 5.0},
            {"env_steps": (prefill + 80) * n, "grad_steps": 80 * per_step, "wall_time": 2.0,
             "eval/env_steps": (prefill + 40) * n, "eval/return": 6.0},
            {"env_steps": (prefill + 90) * n, "grad_steps": 90 * per_step, "wall_time": 3.0, "eval/return": 7.0}]
    entry = arm_entry(Arm("PR", (("method", "pr"),), (0.1,)), 0.1, [str(folder)], [rows], {}, "PR")
    assert entry["curves"][0] == [[0, 0, 1.0, 5.0], [(prefill + 40) * n, 40 * per_step, 2.0, 6.0],
                                  [(prefill + 90) * n, 90 * per_step, 3.0, 7.0]]  # the last: a separate evaluation
    assert entry["critic_updates"] == [90 * per_step]
    # a member gathered into members.json has no folder of its own: its config comes with it
    gathered = arm_entry(Arm("PR", (("method", "pr"),), (0.1,)), 0.1, [str(tmp_path / "gone")], [rows], {}, "PR",
                         [config])
    assert gathered["curves"] == entry["curves"]
