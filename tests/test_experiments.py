"""The experiment commands on a tiny config: every arm trains, the grids are evaluated in one call,
summary.json holds per-seed statistics that match the evaluation files, and RESULTS.md is built."""

import json
import os

import numpy as np
import pytest

from arjax.config import CPU, Config, ConfigError, validate


def tiny(env="inverted_pendulum"):
    # spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
    return validate(CPU.replace(env=env, num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                                learning_starts=32, total_steps=60, episode_length=40, eval_envs=2, param_groups=2,
                                replay_capacity=1000, checkpoint_every=0, backend="spring"))


def test_domains_arms_summary_and_report(tmp_path):
    from experiments import domains, report
    from experiments.common import run_experiment
    out, runs = tmp_path / "results" / "domains" / "inverted_pendulum", tmp_path / "runs"
    arms = [a for a in domains.ARMS if not a.label.startswith("NR")]  # two of the three keep the test short
    summary = run_experiment("domains/inverted_pendulum", tiny(), arms, [0, 1], str(runs), str(out),
                             ("mass", "noise"), episodes=1, progress=lambda s: None, command="test")
    assert set(summary["arms"]) == {"DDPG", "PR a=0.1 N=10"}
    mass = json.loads((out / "eval_mass.json").read_text())
    assert mass["device"] == summary["device"]  # the card (here the CPU) that ran the episodes, for the figure
    for label, entry in summary["arms"].items():
        per_seed = np.asarray(mass["methods"][label]["per_seed_mean"])[:, :, 0]  # seeds x masses
        np.testing.assert_allclose(entry["mass_worst"]["per_seed"], per_seed.min(axis=1), rtol=1e-6)
        np.testing.assert_allclose(entry["nominal"]["per_seed"], per_seed[:, mass["masses"].index(1.0)], rtol=1e-6)
        assert entry["mass_worst"]["mean"] <= entry["mass_mean"]["mean"] + 1e-9
        assert entry["noise_mean"]["ci_low"] <= entry["noise_mean"]["mean"] <= entry["noise_mean"]["ci_high"]
        assert len(entry["final_train_eval"]) == 2
        rows = [json.loads(x) for x in open(os.path.join(entry["runs"][0], "metrics.jsonl"))]
        assert entry["critic_updates"][0] == rows[-1]["grad_steps"] > 0  # the members log their updates
        with open(os.path.join(entry["runs"][0], "config.json")) as f:
            member_config = Config.from_dict(json.load(f)["config"])
        assert rows[-1]["grad_steps"] == member_config.critic_updates  # the count printed before training
        evals = [r for r in rows if "eval/return" in r]  # the learning curve, in the summary itself
        assert entry["curves"][0] == [[r["env_steps"], r["grad_steps"], r["wall_time"], r["eval/return"]] for r in evals]
    for name in ("summary.json", "eval_mass.png", "eval_noise.png", "eval_noise.npz"):
        assert (out / name).exists(), name
    # Re-running the command resumes: every member is finished, so nothing trains again, and the summary
    # evaluated these runs as they are now, so nothing is evaluated again either.
    lines = []
    again = run_experiment("domains/inverted_pendulum", tiny(), arms, [0, 1], str(runs), str(out),
                           ("mass", "noise"), episodes=1, progress=lines.append, command="test")
    assert sum("already finished" in line for line in lines) == 2
    assert again == summary and not any(line.startswith("evaluating") for line in lines)
    # Other episodes, or runs that trained on since the summary (its record of them differs), evaluate again.
    import shutil
    for name, change in (("episodes", None), ("trained_on", "critic_updates")):
        copy = tmp_path / name
        shutil.copytree(out, copy)
        if change:
            stale = json.loads((copy / "summary.json").read_text())
            stale["arms"]["DDPG"][change][0] -= 1
            (copy / "summary.json").write_text(json.dumps(stale))
        lines = []
        fresh = run_experiment("domains/inverted_pendulum", tiny(), arms, [0, 1], str(runs), str(copy),
                               ("mass", "noise"), episodes=1 if change else 2, progress=lines.append, command="test")
        assert any(line.startswith("evaluating") for line in lines), name
        assert fresh["arms"]["DDPG"]["critic_updates"] == summary["arms"]["DDPG"]["critic_updates"]
    # A SIGTERM during the evaluation (sent from inside the compiled call) waits for its files and the summary.
    import signal
    from arjax.stopping import Stopped
    stopped = tmp_path / "stopped"
    shutil.copytree(out, stopped)
    (stopped / "summary.json").unlink()
    term = lambda line: os.kill(os.getpid(), signal.SIGTERM) if "% of the episode" in line else None
    with pytest.raises(Stopped, match="during the evaluation"):
        run_experiment("domains/inverted_pendulum", tiny(), arms, [0, 1], str(runs), str(stopped),
                       ("mass", "noise"), episodes=1, progress=term, command="test")
    assert json.loads((stopped / "summary.json").read_text()) == json.loads((out / "summary.json").read_text())
    text = report.build(str(tmp_path / "results"), str(tmp_path / "RESULTS.md"), smoke=True)
    assert "summaries trained on a CPU are left out" in report.build(str(tmp_path / "results"), str(tmp_path / "R2.md"))
    assert "| PR a=0.1 N=10 |" in text and "eval_mass.png" in text
    assert f"## domains/inverted_pendulum (inverted_pendulum), {summary['total_steps']:,} env steps, cpu\n" in text
    updates = sorted({n for e in summary["arms"].values() for n in e["critic_updates"]})
    assert len(updates) == 2  # PR's N = 10 actor steps each update the critic too: more updates per round
    span = f"{updates[0]:,}-{updates[-1]:,} critic updates"
    assert f"{summary['total_steps']:,} steps x 2 seeds, {span} |" in text
    # The section says it too: an arm's env-step budget alone hides PR's extra updates.
    assert f"{summary['total_steps']:,} env steps per run, {span}, 4 envs" in text
    # The InvertedPendulum claim is checked, or the check says that this tiny run's DDPG has not learned.
    assert "the paper, which reports PR below the baseline here" in text or report.NOT_LEARNED in text

    # The same arms evaluated in separate calls and merged by experiments.assemble give the same summary:
    # every episode's key depends on the seed and the grid point alone (common random numbers).
    from arjax.evaluate import evaluate_runs
    from arjax.run_io import MEMBER_FILES, gather_members
    from experiments.assemble import assemble
    from experiments.common import select_arms
    parts = [str(tmp_path / "parts" / label.split()[0]) for label in summary["arms"]]
    # One part is the experiment re-run for its DDPG arm alone (--arms; trained already, so it only
    # evaluates), the other arjax.evaluate on the PR members.
    run_experiment("domains/inverted_pendulum", tiny(), select_arms(arms, "DDPG"), [0, 1], str(runs), parts[0],
                   ("mass", "noise"), episodes=1, progress=lambda s: None, command="test")
    evaluate_runs(summary["arms"]["PR a=0.1 N=10"]["runs"], ("mass", "noise"), parts[1], episodes=1,
                  progress=lambda s: None)
    arm_dirs = sorted({os.path.dirname(f) for e in summary["arms"].values() for f in e["runs"]})
    merged_out = tmp_path / "merged"
    merged = assemble("domains", parts[::-1], arm_dirs, str(merged_out), "a card", "test", note="two calls")
    # the figures name what evaluated the grid: the parts' own record, else --device
    import jax
    assert json.loads((merged_out / "eval_mass.json").read_text())["device"] == jax.devices()[0].device_kind
    assert merged["device"] == "a card"
    unrecorded = tmp_path / "unrecorded"
    shutil.copytree(parts[1], unrecorded)
    grid_file = unrecorded / "eval_mass.json"
    grid_file.write_text(json.dumps({k: v for k, v in json.loads(grid_file.read_text()).items() if k != "device"}))
    assemble("domains", [parts[0], str(unrecorded)], arm_dirs, str(tmp_path / "fallback"), "a card", "test")
    assert json.loads((tmp_path / "fallback" / "eval_mass.json").read_text())["device"] == "a card"
    assert json.loads((tmp_path / "fallback" / "eval_noise.json").read_text())["device"] == jax.devices()[0].device_kind
    assert list(merged["arms"]) == list(summary["arms"]) and merged["note"] == "two calls"
    assert merged["experiment"] == summary["experiment"] == "domains/inverted_pendulum"
    for label, entry in summary["arms"].items():
        for key in ("nominal", "mass_mean", "mass_worst", "noise_mean", "noise_worst"):
            # Separate calls batch fewer policies; XLA may round differently for another batch size.
            np.testing.assert_allclose(merged["arms"][label][key]["per_seed"], entry[key]["per_seed"], rtol=1e-5)
        for key in ("final_train_eval", "critic_updates", "curves", "runs", "alpha", "changes"):
            assert merged["arms"][label][key] == entry[key], key
    # every pair of methods is compared in the merged file, as in the joint call's, not only each part's own
    joint_poi = json.loads((out / "eval_mass.json").read_text())["probability_of_improvement"]
    merged_poi = json.loads((merged_out / "eval_mass.json").read_text())["probability_of_improvement"]
    assert {a: set(row) for a, row in merged_poi.items()} == {a: set(row) for a, row in joint_poi.items()}
    for a, row in joint_poi.items():
        for b, estimate in row.items():
            np.testing.assert_allclose(merged_poi[a][b], estimate, atol=1e-6)
    joint, split = np.load(out / "eval_mass.npz"), np.load(merged_out / "eval_mass.npz")
    for j, label in enumerate(str(x) for x in split["labels"]):
        i = [str(x) for x in joint["labels"]].index(label)
        np.testing.assert_allclose(split[f"returns_{j}"], joint[f"returns_{i}"], rtol=1e-5)
    assert (merged_out / "eval_noise.png").exists()
    # Each grid merges from the folders that hold it: the grids split over four folders, one grid each, give
    # the same summary; a grid that lacks a method is refused.
    by_grid = []
    for part in parts:
        for grid in ("mass", "noise"):
            by_grid.append(str(tmp_path / "by_grid" / f"{os.path.basename(part)}-{grid}"))
            os.makedirs(by_grid[-1])
            for ext in ("json", "npz"):
                shutil.copy(os.path.join(part, f"eval_{grid}.{ext}"), by_grid[-1])
    split_grids = assemble("domains", by_grid, arm_dirs, str(tmp_path / "split_grids"), "a card", "test",
                           note="two calls")
    assert split_grids["arms"] == merged["arms"]
    with pytest.raises(ConfigError, match="the grids hold different methods: mass: DDPG, PR a=0.1 N=10; noise: "):
        assemble("domains", by_grid[:3], arm_dirs, str(tmp_path / "lacking"), "a card", "test")
    # Members gathered into one members.json per sweep (as results/ keeps them) assemble the same summary.
    copies = []
    for d in arm_dirs:
        copy = tmp_path / "gathered" / os.path.basename(d)
        shutil.copytree(d, copy)
        copies.append(str(copy))
    with_checkpoints = [n for n in os.listdir(copies[0]) if os.path.isdir(os.path.join(copies[0], n, "checkpoints"))]
    assert with_checkpoints and gather_members(copies[0]) == []  # a resumable folder is left as it is
    for copy in copies:
        for member in [n for n in os.listdir(copy) if os.path.isdir(os.path.join(copy, n))]:
            # what results/ keeps of a finished member: no checkpoints, policies or event files
            for name in set(os.listdir(os.path.join(copy, member))) - MEMBER_FILES:
                path = os.path.join(copy, member, name)
                shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
        assert gather_members(copy) and not [n for n in os.listdir(copy) if os.path.isdir(os.path.join(copy, n))]
    again = assemble("domains", parts[::-1], copies, str(tmp_path / "again"), "cpu", "test", note="two calls")
    for label, entry in merged["arms"].items():
        assert again["arms"][label]["runs"] == [
            str(tmp_path / "gathered" / os.path.basename(os.path.dirname(f)) / os.path.basename(f)) for f in entry["runs"]]
        for key in ("final_train_eval", "critic_updates", "curves", "nominal", "mass_worst", "noise_mean"):
            assert again["arms"][label][key] == entry[key], key
    # --extend: an assembled folder whose members are gone gains an arm in place, and reads as the joint merge.
    ddpg_dir = os.path.dirname(merged["arms"]["DDPG"]["runs"][0])
    pr_dir = os.path.dirname(merged["arms"]["PR a=0.1 N=10"]["runs"][0])
    first = tmp_path / "first"
    assemble("domains", [parts[0]], [ddpg_dir], str(first), "card A", "train DDPG", note="DDPG first.")
    grown = assemble("domains", [parts[1]], [pr_dir], str(first), "card B", "train PR", note="PR later.",
                     extend=str(first))
    assert list(grown["arms"]) == list(merged["arms"]) and grown["seeds"] == merged["seeds"]
    for label, entry in merged["arms"].items():
        for key in ("final_train_eval", "critic_updates", "curves", "runs", "alpha", "changes", "nominal",
                    "mass_mean", "noise_worst", "mass_grid"):
            assert grown["arms"][label][key] == entry[key], (label, key)
    assert grown["command"] == "train DDPG; train PR"  # each call's own, the earlier first
    assert grown["note"] == "DDPG first. PR later." and grown["device"] == "card A + card B"
    grown_poi = json.loads((first / "eval_mass.json").read_text())["probability_of_improvement"]
    assert {a: set(row) for a, row in grown_poi.items()} == {a: set(row) for a, row in merged_poi.items()}
    with pytest.raises(ConfigError, match="an arm is added once"):
        assemble("domains", [], [pr_dir], str(tmp_path / "twice"), "cpu", "test", extend=str(first))
    with pytest.raises(ConfigError, match="no summary.json there"):
        assemble("domains", [parts[0]], [ddpg_dir], str(tmp_path / "none"), "cpu", "test", extend=str(parts[1]))
    with pytest.raises(ConfigError, match="more than one part"):
        assemble("domains", [parts[0], parts[0]], arm_dirs, str(tmp_path / "dup"), "cpu", "test")
    shutil.copytree(parts[0], tmp_path / "two")
    two = json.loads((tmp_path / "two" / "eval_mass.json").read_text())
    (tmp_path / "two" / "eval_mass.json").write_text(json.dumps({**two, "episodes": 2}))
    with pytest.raises(ConfigError, match="differ in episodes"):
        assemble("domains", [str(tmp_path / "two"), parts[1]], arm_dirs, str(tmp_path / "bad"), "cpu", "test")
    assert not (tmp_path / "bad").exists() and not (tmp_path / "dup").exists()  # refused before any write
    from experiments import domains as renamed
    from experiments.common import arm
    with pytest.MonkeyPatch.context() as patch:  # an arm labelled otherwise than its config is refused
        patch.setattr(renamed, "ARMS", (arm("baseline", alphas=(0.0,), method="baseline", exploration="param"),))
        with pytest.raises(ConfigError, match="not named as arjax.evaluate names"):
            assemble("domains", parts, arm_dirs, str(tmp_path / "bad"), "cpu", "test")
        # named right, but set otherwise than the members were trained: their label alone would pass
        patch.setattr(renamed, "ARMS", (arm("DDPG", alphas=(0.0,), method="baseline", exploration="param",
                                            rounds_per_step=5),) + tuple(a for a in arms if a.label != "DDPG"))
        with pytest.raises(ConfigError, match="was trained with {'rounds_per_step': 1}"):
            assemble("domains", parts, arm_dirs, str(tmp_path / "bad"), "cpu", "test")
        # an arm that now evaluates otherwise still takes them, and the summary says how they were evaluated
        ddpg = next(a for a in arms if a.label == "DDPG")
        from arjax.run_io import read_config
        trained_every = read_config(summary["arms"]["DDPG"]["runs"][0]).eval_every
        patch.setattr(renamed, "ARMS", (arm("DDPG", alphas=(0.0,), eval_every=trained_every + 3, **dict(ddpg.changes)),)
                      + tuple(a for a in arms if a.label != "DDPG"))
        later = assemble("domains", parts, arm_dirs, str(tmp_path / "later"), "cpu", "test")
        assert later["arms"]["DDPG"]["changes"] == {**dict(ddpg.changes), "eval_every": trained_every}
    # DDPG and PR are arms of experiments.baselines too, so the same parts assemble into its summary.
    rivals = assemble("baselines", parts, arm_dirs, str(tmp_path / "rivals"), "cpu", "test")
    assert list(rivals["arms"]) == list(summary["arms"]) and rivals["experiment"] == "baselines/inverted_pendulum"
    # PR a=0.1 N=10 is an arm of experiments.deeper too, whose command names its summary "deeper" alone
    # (one env); experiments.report's deeper checks match on that name.
    deeper = assemble("deeper", parts[1:], arm_dirs, str(tmp_path / "deeper"), "cpu", "test")
    assert list(deeper["arms"]) == ["PR a=0.1 N=10"] and deeper["experiment"] == "deeper"


def test_evaluate_names_every_arm_as_its_experiment_does():
    """arjax.evaluate labels runs from their configs alone; experiments.assemble matches those labels to
    the arms, so every single-alpha arm's label must be the one its config gives, variants included."""
    from arjax.run_io import method_label
    from experiments import baselines, deeper, domains
    arms = list(domains.ARMS) + list(baselines.ARMS) + list(deeper.ARMS)
    labels = {a.label: method_label(a.config(CPU.replace(alpha=a.alphas[0]))) for a in arms}
    assert labels == {a.label: a.label for a in arms}
    assert len({a.label for a in arms}) == len(set(labels.values())) == 10  # DDPG and PR a=0.1 N=10 recur
    odd = CPU.replace(method="baseline", alpha=0.0, mass_range=(0.8, 1.25))
    assert method_label(odd) == "DDPG domain-randomised U(0.8, 1.25)"


def test_experiment_commands_reject_bad_input_before_compiling(capsys):
    from experiments import baselines, deeper, domains, hopper_ablation
    assert domains.main(["--envs", "hopper,moon", "--out", "/nonexistent/x"]) == 2
    assert "moon" in capsys.readouterr().err
    assert baselines.main(["--seeds", "0", "--out", "/nonexistent/x"]) == 2
    assert deeper.main(["--methods", "pr,baseline", "--out", "/nonexistent/x"]) == 2
    assert hopper_ablation.main(["--steps", "0", "--out", "/nonexistent/x"]) == 2
    assert domains.main(["--rounds-per-step", "0", "--out", "/nonexistent/x"]) == 2
    assert "rounds_per_step" in capsys.readouterr().err
    assert domains.main(["--replay-capacity", "10", "--out", "/nonexistent/x"]) == 2
    assert "replay_capacity" in capsys.readouterr().err
    assert domains.main(["--arms", "PR_a=0.1_N=10,PR", "--out", "/nonexistent/x"]) == 2
    assert "'PR'" in capsys.readouterr().err
    assert hopper_ablation.main(["--arms", ",", "--out", "/nonexistent/x"]) == 2
    assert "each arm must be one of" in capsys.readouterr().err
    assert domains.main(["--grids", "mass,moon", "--out", "/nonexistent/x"]) == 2
    assert "grids='mass,moon'" in capsys.readouterr().err
    from experiments import assemble
    common = ["--training", "/nonexistent/t", "--out", "/nonexistent/x", "--device", "cpu", "--command", "c"]
    assert assemble.main(["--experiment", "nowhere", "--evals", "/nonexistent/e"] + common) == 2
    assert "nowhere" in capsys.readouterr().err
    assert assemble.main(["--experiment", "domains", "--evals", "/nonexistent/e"] + common) == 2
    assert "/nonexistent/e" in capsys.readouterr().err


def test_every_command_describes_itself_in_whole_sentences(capsys):
    # --help's description is the docstring's first paragraph, not its first line, which can stop mid-sentence
    from experiments import (assemble, baselines, deeper, domains, gather, hopper_ablation, report, solver_fidelity,
                             tabular_cliff)
    for module in (assemble, baselines, deeper, domains, gather, hopper_ablation, report, solver_fidelity,
                   tabular_cliff):
        with pytest.raises(SystemExit):
            module.main(["--help"])
        # compared without whitespace: argparse re-wraps the text, also after a hyphen
        text = "".join(capsys.readouterr().out.split())
        first_paragraph = "".join(module.__doc__.strip().split("\n\n")[0].split())
        assert first_paragraph.endswith(".") and first_paragraph in text, module.__name__


def test_every_command_answers_a_bad_flag_in_one_line(capsys):
    from experiments import (assemble, baselines, ddpg_schedule, deeper, domains, fair, gather, hopper_ablation,
                             report, solver_fidelity, tabular_cliff)
    for module in (assemble, baselines, ddpg_schedule, deeper, domains, fair, gather, hopper_ablation, report,
                   solver_fidelity, tabular_cliff):
        with pytest.raises(SystemExit) as stop:
            module.main(["--no-such-flag"])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and len(err.strip().splitlines()) == 1, (module.__name__, err)
        assert err.startswith("error: ") and f"python -m {module.__name__} --help" in err, err


def test_arms_are_chosen_by_label_or_folder_name_in_the_experiment_order():
    from experiments import domains
    from experiments.common import select_arms
    labels = lambda text: [a.label for a in select_arms(domains.ARMS, text)]
    assert labels(None) == [a.label for a in domains.ARMS]
    assert labels("PR_a=0.1_N=10,DDPG") == ["DDPG", "PR a=0.1 N=10"]
    assert labels("NR a=0.1 N=1, NR_a=0.1_N=1") == ["NR a=0.1 N=1"]
    for bad in ("", "pr", "DDPG,PR a=0.1"):
        with pytest.raises(ConfigError, match="each arm must be one of"):
            select_arms(domains.ARMS, bad)


def test_experiment_base_config_takes_the_overrides():
    from experiments.common import base_config, common_parser
    args = common_parser("x", "x", "/tmp/x").parse_args(["--preset", "fast", "--replay-capacity", "1000000",
                                                         "--rounds-per-step", "4", "--steps", "2e6"])
    c = base_config(args, "humanoid")
    assert (c.env, c.replay_capacity, c.rounds_per_step, c.total_steps) == ("humanoid", 1_000_000, 4, 2_000_000)
    default = base_config(common_parser("x", "x", "/tmp/x").parse_args(["--preset", "fast"]), "hopper")
    assert default.replay_capacity == 4_000_000
    assert (default.eval_inline, default.ls_iterations, default.checkpoint_every) == (False, None, 10)
    job = base_config(common_parser("x", "x", "/tmp/x").parse_args(
        ["--preset", "fast", "--eval-inline", "--ls-iterations", "6", "--checkpoint-every", "0"]), "hopper")
    assert (job.eval_inline, job.ls_iterations, job.checkpoint_every) == (True, 6, 0)
    with pytest.raises(ConfigError, match="ls_iterations"):
        base_config(common_parser("x", "x", "/tmp/x").parse_args(["--ls-iterations", "0"]), "hopper")
    dense = base_config(common_parser("x", "x", "/tmp/x").parse_args(["--preset", "fast", "--eval-every", "5"]), "hopper")
    assert (default.eval_every, dense.eval_every, dense.eval_inline) == (10, 5, False)
    with pytest.raises(ConfigError, match="give one"):  # inline probes leave eval_every unused
        base_config(common_parser("x", "x", "/tmp/x").parse_args(["--eval-every", "5", "--eval-inline"]), "hopper")
    with pytest.raises(ConfigError, match="eval_every"):
        base_config(common_parser("x", "x", "/tmp/x").parse_args(["--eval-every", "-1"]), "hopper")


def test_ablation_arms_and_table():
    from experiments.hopper_ablation import ALPHAS, ablation_table, arms
    assert len(arms(False)) == 2 and len(arms(True)) == 2 * 5 * 3
    assert all(a.alphas == ALPHAS == (0.0, 0.01, 0.05, 0.1, 0.15, 0.2) for a in arms(True))
    assert sorted({dict(a.changes)["ratio"] for a in arms(True)}) == [1, 2, 5, 10, 20]
    stat = lambda v: {"mean": v, "ci_low": v - 1, "ci_high": v + 1}
    summary = {"arms": {f"PR N=10 param a={a:g}": {"alpha": a, "nominal": stat(10 * a)} for a in (0.1, 0.2)}}
    table = ablation_table(summary)
    assert table == {"PR N=10 param": {"alphas": [0.1, 0.2], "mean": [1.0, 2.0], "ci_low": [0.0, 1.0],
                                       "ci_high": [2.0, 3.0]}}
    with pytest.raises(ConfigError):
        arms(False)[0].config(tiny().replace(num_envs=0))
    # one axis replaced: the study of N at alpha 0.1 alone, for PR with parameter noise
    study = arms(False, ("pr",), ratios=(1, 2, 5, 10, 20), alphas=(0.1,))
    assert [a.label for a in study] == [f"PR N={n} param" for n in (1, 2, 5, 10, 20)]
    assert all(a.alphas == (0.1,) for a in study)
    assert [dict(a.changes)["exploration"] for a in arms(True, explorations=("ou",))] == ["ou"] * 10
    from experiments.common import parse_choices, parse_counts
    from experiments.hopper_ablation import parse_alphas
    assert parse_counts("1,20", "ratios") == (1, 20) and parse_choices("ou, none", "x", ("none", "ou")) == ("ou", "none")
    assert parse_alphas("0,0.1") == (0.0, 0.1)
    for parse, text in ((lambda t: parse_counts(t, "ratios"), "0,2"), (lambda t: parse_counts(t, "ratios"), "2,2"),
                        (lambda t: parse_counts(t, "ratios"), "x"), (parse_alphas, "0.1,1.5"),
                        (lambda t: parse_choices(t, "x", ("ou",)), "gauss"), (lambda t: parse_choices(t, "x", ("ou",)), ""),
                        (lambda t: parse_choices(t, "x", ("ou",)), "ou,ou")):
        with pytest.raises(ConfigError, match="a comma-separated list of"):
            parse(text)


def test_arms_that_differ_only_in_n_are_one_program(tmp_path):
    from experiments.common import arm, programs, run_experiment
    from experiments.hopper_ablation import arms
    # the full grid: every (method, exploration) of PR and NR at every N, so one program (fuse_criteria)
    (group,) = programs(arms(True), tiny())
    assert [c.ratio for _, c in group] == [1, 2, 5, 10, 20] * 6
    assert len({(c.method, c.exploration) for _, c in group}) == 6
    with pytest.raises(ConfigError, match="same config"):
        programs([arm("a", method="pr"), arm("b", method="pr")], tiny())
    lines = []
    # Two Ns, each with its twin at alpha 0 (experiments.fair's pairs), each also domain-randomised (fair's
    # baselines): every (N, mass range, alpha), so one program.
    cells = [(n, dr, alpha) for n in (1, 2) for dr in (False, True) for alpha in (0.1, 0.0)]
    label_of = lambda n, dr, alpha: f"PR N={n}" + (" twin" if alpha == 0 else "") + (" DR" if dr else "")
    eight = [arm(label_of(*c), alphas=(c[2],), method="pr", ratio=c[0], mass_range=(0.5, 2.0) if c[1] else None)
             for c in cells]
    summary = run_experiment("ratios", tiny(), eight, [0], str(tmp_path / "runs"), str(tmp_path / "out"), ("mass",),
                             episodes=1, progress=lines.append, command="test")
    assert sum(line.startswith("[sweep N=1,2] 8 members") for line in lines) == 1, lines
    for n, dr, alpha in cells:
        (run,) = summary["arms"][label_of(n, dr, alpha)]["runs"]
        assert run.endswith(f"-N{n}" + ("-U0.5-2" if dr else "")) and os.path.basename(run).startswith(f"a{alpha:g}-")
        config = json.loads(open(f"{run}/config.json").read())["config"]
        assert config["ratio"] == n and config["alpha"] == alpha and config["mass_range"] == ([0.5, 2.0] if dr else None)
        grid = summary["arms"][label_of(n, dr, alpha)]["mass_grid"]
        assert len(grid["per_seed"][0]) == len(grid["masses"])
    # Arms that are not every (N, alpha) pair of one config would train members nobody asked for: two programs.
    odd = programs([arm("PR N=5", method="pr", ratio=5), arm("PR N=10 twin", alphas=(0.0,), method="pr", ratio=10)],
                   tiny())
    assert [[(a.label, c.ratio) for a, c in g] for g in odd] == [[("PR N=5", 5)], [("PR N=10 twin", 10)]]


def test_pr_and_nr_arms_are_one_program_only_where_they_cover_every_method_and_exploration(tmp_path):
    from experiments.common import arm, programs, run_experiment
    pair = lambda m, x, n=2, alphas=(0.0, 0.1): arm(f"{m} {x} N={n}", alphas=alphas, alpha_axis=True, method=m,
                                                    exploration=x, ratio=n)
    labels = lambda groups: [[a.label for a, _ in g] for g in groups]
    assert labels(programs([pair("pr", "param"), pair("nr", "param")], tiny())) == [["pr param N=2", "nr param N=2"]]
    # PR with parameter noise and NR with OU would also train PR with OU and NR with parameter noise: apart
    assert labels(programs([pair("pr", "param"), pair("nr", "ou")], tiny())) == [["pr param N=2"], ["nr ou N=2"]]
    # other cells (experiments.fair's pairs: N 10 and N 1), or DDPG, stay apart
    assert len(programs([pair("pr", "param", 10), pair("nr", "param", 1)], tiny())) == 2
    assert len(programs([pair("pr", "param", alphas=(0.1,)), pair("nr", "param")], tiny())) == 2
    assert len(programs([pair("pr", "param"), arm("DDPG", alphas=(0.0,), method="baseline")], tiny())) == 2
    lines = []
    summary = run_experiment("criteria", tiny(), [pair("pr", "param", alphas=(0.1,)), pair("nr", "ou", alphas=(0.1,)),
                                                   pair("pr", "ou", alphas=(0.1,)), pair("nr", "param", alphas=(0.1,))],
                             [0], str(tmp_path / "runs"), str(tmp_path / "out"), ("mass",), episodes=1,
                             progress=lines.append, command="test")
    assert sum(line.startswith("[sweep N=2 pr/param,nr/ou,pr/ou,nr/param] 4 members") for line in lines) == 1, lines
    for m in ("pr", "nr"):
        for x in ("param", "ou"):
            (run,) = summary["arms"][f"{m} {x} N=2 a=0.1"]["runs"]
            config = json.loads(open(f"{run}/config.json").read())["config"]
            assert (config["method"], config["exploration"]) == (m, x) and run.endswith(f"-{m}-{x}")


def test_deeper_checks_compare_twins_with_the_paper():
    from experiments.report import deeper_checks

    def stat(mean, half=10):
        return {"mass_mean": {"mean": mean, "ci_low": mean - half, "ci_high": mean + half}}

    summary = {"experiment": "deeper", "arms": {
        "PR a=0.1 N=10": stat(900), "PR a=0.1 N=10 off-policy": stat(500), "PR a=0.1 N=10 MaxMin": stat(905),
        "NR a=0.1 N=10": stat(600), "NR a=0.1 N=10 off-policy": stat(300), "NR a=0.1 N=10 MaxMin": stat(200)}}
    lines = {line.split(":")[0]: line for line in deeper_checks(summary)}
    assert len(lines) == 4
    assert "intervals apart: below" in lines["PR a=0.1 N=10 off-policy"]
    assert " agrees with" in lines["PR a=0.1 N=10 off-policy"]
    assert "is inconclusive against" in lines["PR a=0.1 N=10 MaxMin"]  # 905 vs 900: overlapping intervals
    assert "**disagrees**" in lines["NR a=0.1 N=10 off-policy"]  # apart and below, the paper: about equal
    assert " agrees with" in lines["NR a=0.1 N=10 MaxMin"]
    summary["arms"]["NR a=0.1 N=10 off-policy"] = stat(595)
    lines = {line.split(":")[0]: line for line in deeper_checks(summary)}
    assert "is consistent with" in lines["NR a=0.1 N=10 off-policy"]
    assert deeper_checks({"experiment": "domains", "arms": summary["arms"]}) == []


@pytest.mark.parametrize("seeds", [3, 5])
def test_a_section_says_when_its_checks_rest_on_too_few_seeds(tmp_path, seeds):
    from experiments import report
    stat = lambda mean: {"per_seed": [mean] * seeds, "mean": mean, "ci_low": mean - 10, "ci_high": mean + 10}
    arms = {label: {"final_train_eval": [m] * seeds, "critic_updates": [100] * seeds, "mass_mean": stat(m)}
            for label, m in (("PR a=0.1 N=10", 900), ("PR a=0.1 N=10 off-policy", 500))}
    path = tmp_path / "results" / "deeper" / "summary.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"experiment": "deeper", "env": "hopper", "total_steps": 5_000_000, "command": "x",
                                "seeds": list(range(seeds)), "episodes": {"mass": 100}, "arms": arms}))
    text = report.section(str(path), str(tmp_path / "RESULTS.md"))
    assert "PR a=0.1 N=10 off-policy: mass-grid mean 500 against 900" in text
    assert ("These checks rest on 3 seeds, fewer than the 5 that a claim takes here" in text) == (seeds < 5)


def test_ablation_checks_place_prs_best_alpha_against_the_paper():
    from experiments.report import ablation_checks

    def summary(means, half=10):
        arms = {f"PR N=10 param a={a:g}": {"alpha": a, "mass_mean": {"mean": m, "ci_low": m - half,
                                                                      "ci_high": m + half}}
                for a, m in means.items()}
        arms["NR N=10 param a=0.2"] = {"alpha": 0.2, "mass_mean": {"mean": 9999, "ci_low": 0, "ci_high": 1e5}}
        return {"experiment": "hopper_ablation", "arms": arms}

    def check(means, half=10):
        lines = ablation_checks(summary(means, half))
        assert len(lines) == 1 and lines[0].startswith("PR N=10 param:"), lines  # NR is not checked
        return lines[0]

    line = check({0.01: 100, 0.1: 300, 0.15: 250, 0.2: 295})
    assert "alpha 0.1 (300 [290, 310])" in line and "alpha 0.01 outside" in line and " agrees with" in line
    overlapping = check({0.01: 100, 0.1: 300, 0.2: 295}, half=250)
    assert "is inconclusive against" in overlapping and "overlaps those of every alpha outside" in overlapping
    assert "**disagrees**" in check({0.01: 100, 0.1: 150, 0.15: 160, 0.2: 400})  # apart from both inside
    assert "is inconclusive against" in check({0.05: 400, 0.1: 150, 0.15: 395})  # apart from 0.1 only
    # alpha 0 (the twin) is not in the paper's grid: it neither wins the check nor counts as a rival.
    assert check({0.0: 900, 0.01: 100, 0.1: 300, 0.15: 250, 0.2: 295}) == line
    assert ablation_checks({**summary({0.1: 1}), "experiment": "deeper"}) == []
    assert ablation_checks(summary({0.1: 300})) == []  # one alpha (a study of N): no best alpha to place


def test_paper_check_calls_overlapping_intervals_inconclusive():
    from experiments.report import paper_check

    def summary(env, pr, ddpg, half=10):
        stat = lambda m: {"mass_mean": {"mean": m, "ci_low": m - half, "ci_high": m + half}}
        return {"env": env, "arms": {"PR a=0.1 N=10": stat(pr), "DDPG": stat(ddpg)}}

    apart = paper_check(summary("hopper", 300, 100))
    assert "intervals apart" in apart and " agrees with" in apart
    assert "**disagrees**" in paper_check(summary("inverted_pendulum", 300, 100))  # the paper: PR below here
    assert "is inconclusive against" in paper_check(summary("hopper", 105, 100))
    assert "is inconclusive against" in paper_check(summary("inverted_pendulum", 105, 100))


def test_domains_overview_lists_every_domain_and_what_is_missing():
    from arjax.config import ENVS
    from experiments.report import domains_overview
    stat = lambda m: {"mass_mean": {"mean": m, "ci_low": m - 10, "ci_high": m + 10}}
    hopper = {"experiment": "domains/hopper", "env": "hopper", "total_steps": 2000000, "seeds": [0, 1, 2],
              "device": "gpu", "arms": {"DDPG": stat(100), "NR a=0.1 N=1": stat(150), "PR a=0.1 N=10": stat(300)}}
    ablation = {**hopper, "experiment": "hopper_ablation", "env": "walker2d"}  # not a domains summary
    rows = domains_overview([hopper, ablation])
    assert len(rows) == 2 + len(ENVS)
    (row,) = [r for r in rows if r.startswith("| hopper |")]
    assert "2,000,000 steps x 3 seeds" in row and "| 100 [90, 110] | 150 [140, 160] | 300 [290, 310] |" in row
    assert "above (intervals apart): agrees with the paper's above" in row
    assert sum("not run yet" in r for r in rows) == len(ENVS) - 1  # walker2d's only summary is the ablation's
    walker = {**hopper, "env": "walker2d", "experiment": "domains/walker2d",
              "arms": {"DDPG": stat(100), "NR a=0.1 N=1": stat(150)}}  # stopped before its PR arm
    (row,) = [r for r in domains_overview([walker]) if r.startswith("| walker2d |")]
    assert row.endswith("| 100 [90, 110] | 150 [140, 160] | not run | no PR arm at this budget |")


def test_pr_without_noise_is_checked_against_the_fair_tuned_ddpg_of_its_domain_and_budget(tmp_path):
    """The exploration study's PR arm without noise against the fair comparison's tuned DDPG (the paper: above
    it on Hopper), found by build() for the same domain and budget only; other arms are not checked."""
    from experiments.report import NOT_LEARNED, build, no_noise_checks
    stat = lambda m, half=10: {"mean": m, "ci_low": m - half, "ci_high": m + half, "per_seed": [m] * 3}
    entry = lambda m, half=10: {"final_train_eval": [m] * 3, "mass_mean": stat(m, half), "nominal": stat(m, half),
                                "alpha": 0.1}
    study = {"experiment": "hopper_ablation", "command": "cmd", "env": "hopper", "seeds": [0, 1, 2],
             "total_steps": 5_000_000, "episodes": {"mass": 100}, "device": "GPU",
             "arms": {"PR N=10 none a=0.1": entry(1800), "PR N=10 ou a=0.1": entry(100), "NR N=10 none a=0.1": entry(50)}}
    fair = {**study, "experiment": "fair/hopper", "seeds": list(range(5)), "arms": {"DDPG": entry(1200)}}
    (line,) = no_noise_checks(study, fair)
    assert line.startswith("PR N=10 none a=0.1: mass-grid mean 1800 against 1200 for the tuned DDPG of fair/hopper")
    assert "(intervals apart)" in line and " agrees with the paper" in line
    assert "**disagrees**" in no_noise_checks({**study, "arms": {"PR N=10 none a=0.1": entry(900)}}, fair)[0]
    assert "is inconclusive against" in no_noise_checks({**study, "arms": {"PR N=10 none a=0.1": entry(1250, 100)}},
                                                        fair)[0]
    assert NOT_LEARNED in no_noise_checks(study, {**fair, "arms": {"DDPG": entry(600)}})[0]
    assert no_noise_checks(study, {**fair, "total_steps": 10_000_000}) == []  # another budget: not on equal terms
    assert no_noise_checks({**study, "experiment": "deeper"}, fair) == [] and no_noise_checks(study, None) == []
    for name, s in (("hopper_explorations", study), ("fair/hopper", fair)):
        (tmp_path / "r" / name).mkdir(parents=True)
        (tmp_path / "r" / name / "summary.json").write_text(json.dumps(s))
    text = build(str(tmp_path / "r"), str(tmp_path / "RESULTS.md"))
    assert text.count("for the tuned DDPG of fair/hopper") == 1 and line in text


def test_report_leaves_out_the_parts_an_assembled_summary_holds(tmp_path):
    from experiments.report import build
    stat = {"mean": 1.0, "ci_low": 0.5, "ci_high": 1.5, "per_seed": [1.0]}
    entry = {"final_train_eval": [1.0], "mass_mean": stat, "nominal": stat, "mass_worst": stat}
    summary = {"experiment": "domains/hopper", "command": "cmd", "env": "hopper", "seeds": [0], "total_steps": 10,
               "episodes": {"mass": 2}, "device": "cpu", "arms": {"DDPG": entry, "PR a=0.1 N=10": entry}}
    part = {**summary, "command": "part", "arms": {"DDPG": entry}}
    for folder, s in ((tmp_path / "r" / "hopper", summary), (tmp_path / "r" / "hopper" / "evaluate" / "ddpg", part),
                      (tmp_path / "r" / "hopper-other", part)):
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps(s))
    text = build(str(tmp_path / "r"), str(tmp_path / "RESULTS.md"), smoke=True)
    assert text.count("## domains/hopper (hopper)") == 2  # the assembled one and the sibling, not the part
    assert "Source: `" + str(tmp_path / "r" / "hopper" / "evaluate") not in text


def test_report_section_prints_a_summary_note(tmp_path):
    from experiments.report import section
    stat = {"mean": 1.0, "ci_low": 0.5, "ci_high": 1.5}
    summary = {"experiment": "domains/hopper", "command": "cmd", "env": "hopper", "seeds": [0], "total_steps": 10,
               "episodes": {"mass": 2}, "arms": {"DDPG": {"final_train_eval": [1.0], "mass_mean": stat}}}
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(summary))
    assert "NR stopped early" not in section(str(path), str(tmp_path / "RESULTS.md"))
    path.write_text(json.dumps({**summary, "note": "NR stopped early."}))
    assert "\nNR stopped early.\n" in section(str(path), str(tmp_path / "RESULTS.md"))


def test_a_verdict_needs_a_baseline_that_learned():
    """Below its domain's bar (experiments/report.py), DDPG has not learned, and PR beating it says nothing
    about the paper: the check says so instead of agreeing."""
    from experiments.report import BASELINE_LEARNED, domains_overview, paper_check
    stat = lambda m: {"mean": m, "ci_low": m - 10, "ci_high": m + 10}

    def summary(ddpg_nominal):
        return {"experiment": "domains/hopper", "env": "hopper", "total_steps": 6_000_000, "seeds": [0, 1, 2],
                "device": "gpu", "arms": {"PR a=0.1 N=10": {"mass_mean": stat(1600)},
                                          "DDPG": {"mass_mean": stat(560), "nominal": stat(ddpg_nominal)}}}

    bar = BASELINE_LEARNED["hopper"]
    assert "not learned" in paper_check(summary(bar - 1)) and "agrees" not in paper_check(summary(bar - 1))
    assert " agrees with" in paper_check(summary(bar + 500))
    (row,) = [r for r in domains_overview([summary(bar - 1)]) if r.startswith("| hopper |")]
    assert "not learned at this budget" in row and "agrees" not in row


def test_an_alpha_sweep_split_over_calls_assembles_as_the_whole(tmp_path):
    # The alpha ablation in two calls, one over alphas {0, 0.1} and one over {0.2}, each with its own runs
    # folder (as on two machines), merges into one summary of all three alphas with each call's numbers (that a
    # merged grid equals one evaluation of every member at once, test_domains_arms_summary_and_report holds):
    # every member's label names its alpha, however many alphas a call was given.
    from experiments import hopper_ablation
    from experiments.assemble import assemble
    from experiments.common import run_experiment

    def sweep(alphas, name):
        return run_experiment("hopper_ablation", tiny(), hopper_ablation.arms(False, ("pr",), alphas=alphas), [0, 1],
                              str(tmp_path / "runs" / name), str(tmp_path / name), ("mass",), episodes=1,
                              progress=lambda s: None, command="test")
    parts = {"low": sweep((0.0, 0.1), "low"), "high": sweep((0.2,), "high")}
    assert list(parts["high"]["arms"]) == ["PR N=10 param a=0.2"]
    training = [str(tmp_path / "runs" / name / "PR_N=10_param") for name in parts]
    merged = assemble("hopper_ablation", [str(tmp_path / name) for name in parts], training, str(tmp_path / "merged"),
                      "cpu", "test")
    labels = [f"PR N=10 param a={a:g}" for a in (0.0, 0.1, 0.2)]
    assert list(merged["arms"]) == labels and merged["experiment"] == "hopper_ablation"
    assert [merged["arms"][label]["alpha"] for label in labels] == [0.0, 0.1, 0.2]
    for label in labels:
        entry = {**parts["low"]["arms"], **parts["high"]["arms"]}[label]
        for key in ("alpha", "changes", "critic_updates", "runs", "curves", "nominal", "mass_mean", "mass_worst"):
            assert merged["arms"][label][key] == entry[key], key
    assert (tmp_path / "merged" / "alpha_ablation.png").exists()
    with pytest.raises(ConfigError, match="not arms of experiments.hopper_ablation"):
        assemble("hopper_ablation", [str(tmp_path / "low")], training, str(tmp_path / "x"), "cpu", "test",
                 arms=hopper_ablation.arms(False, ("nr",)))


def test_per_env_experiments_evaluate_the_grids_asked_for(monkeypatch, tmp_path):
    import experiments.common as common
    from experiments import fair
    asked = []
    monkeypatch.setattr(common, "run_experiment", lambda name, base, arms, seeds, runs, out, grids, *a, **k:
                        asked.append((base.env, tuple(grids))))
    argv = ["--envs", "inverted_pendulum,swimmer", "--ddpg-rounds", "8", "--out", str(tmp_path)]
    assert fair.main(argv + ["--grids", "mass,noise,mass_noise"]) == 0
    assert fair.main(argv) == 0
    heat, plain = ("mass", "noise", "mass_noise"), ("mass", "noise")
    assert asked == [("inverted_pendulum", heat), ("swimmer", heat), ("inverted_pendulum", plain), ("swimmer", plain)]
