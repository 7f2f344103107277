"""brax's SAC as the learning benchmark's reference row: the step curve against a brute-force lookup, the
stand-in for jax.device_put_replicated, and one tiny peer run on brax's test env whose row carries every field
the table, CSV and figure read."""

import json

import numpy as np
import pytest

from arjax.brax_peer import common_grid, replicated_stand_in, step_curve


def test_step_curve_holds_each_points_value_until_the_next():
    rng = np.random.default_rng(0)
    walls = np.sort(rng.uniform(0, 10, 7))
    values = rng.normal(size=7)
    grid = np.concatenate([rng.uniform(-1, 11, 40), walls])  # exact hits included
    got = step_curve(walls, values, grid)
    for t, v in zip(grid, got):
        before = [i for i, w in enumerate(walls) if w <= t]
        if before:
            assert v == values[max(before)]
        else:
            assert np.isnan(v)


def test_the_common_grid_starts_once_every_seed_has_evaluated_and_never_reads_nan():
    a = {"walls": [1.0, 3.0, 5.0], "returns": [10.0, 30.0, 50.0], "env_steps": [0, 100, 200]}
    b = {"walls": [2.0, 4.5, 9.0], "returns": [20.0, 45.0, 90.0], "env_steps": [0, 300, 600]}
    grid, curves, steps = common_grid([a, b], 1.0)
    assert grid == [2.0, 3.0, 4.0, 5.0]
    assert curves == [[10.0, 30.0, 30.0, 50.0], [20.0, 20.0, 20.0, 45.0]]
    np.testing.assert_allclose(steps, [0.0, 50.0, 50.0, 250.0])
    # b's start-up outlasts a's whole run: the grid is that one moment, a holding its last value.
    late = {"walls": [6.0, 8.0], "returns": [60.0, 80.0], "env_steps": [0, 10]}
    grid, curves, _ = common_grid([a, late], 1.0)
    assert grid == [6.0] and curves == [[50.0], [60.0]]


def test_the_stand_in_replicates_on_a_leading_axis_and_is_gone_afterwards():
    import jax
    had = hasattr(jax, "device_put_replicated")
    tree = {"w": np.arange(6.0).reshape(2, 3), "b": np.float32(2.5)}
    devices = jax.local_devices()[:1]
    with replicated_stand_in():
        out = jax.device_put_replicated(tree, devices)
    assert out["w"].shape == (1, 2, 3) and out["b"].shape == (1,)
    np.testing.assert_array_equal(np.asarray(out["w"])[0], tree["w"])
    assert float(out["b"][0]) == 2.5
    assert hasattr(jax, "device_put_replicated") == had


def test_a_tiny_peer_run_gives_a_row_of_the_learning_table():
    from brax import envs

    from arjax.brax_peer import sac_record
    from arjax.learning_bench import summarise, table, write_csv
    tiny = dict(num_timesteps=100_000, reward_scaling=10, episode_length=64, normalize_observations=True,
                action_repeat=1, discounting=0.99, learning_rate=3e-4, num_envs=16, batch_size=32,
                grad_updates_per_step=4, max_devices_per_host=1, max_replay_size=10_000, min_replay_size=64,
                num_eval_envs=4)
    seconds = 4.0
    partials = []  # as written at the time: the runs' lists grow on afterwards
    r = sac_record("fast", [0, 1], seconds, 1.0, 1024, settings=tiny, env=envs.get_environment("fast"),
                   progress=lambda line: None, on_partial=lambda p: partials.append(json.loads(json.dumps(p))))
    summarise(r, (1000.0, 2000.0, 3000.0), 2500.0)
    runs = r["seed_runs"]
    assert len(runs) == 2 and not r["partial"] and [s for _, s in r["members"]] == [0, 1]
    # A partial row after every evaluation past each seed's first, the seeds so far in it; the last holds
    # what the final row holds.
    assert len(partials) == sum(len(run["walls"]) - 1 for run in runs)
    assert all(p["partial"] and p["lever"].endswith("[partial]") for p in partials)
    assert [len(p["members"]) for p in partials] == sorted(len(p["members"]) for p in partials)
    assert partials[-1]["by_alpha"]["0"]["mean_curve"] == r["by_alpha"]["0"]["mean_curve"]
    for run in runs:
        assert all(job >= wall for job, wall in zip(run["job_walls"], run["walls"]))
    assert r["job_s"] == pytest.approx(sum(run["job_walls"][-1] for run in runs))
    for run in runs:
        # Each seed evaluates its initial policy, then trains until its first evaluation past the budget,
        # one training epoch at least.
        assert run["env_steps"][0] == 0 and run["walls"] == sorted(run["walls"]) and run["walls"][-1] >= seconds
        assert len(run["walls"]) >= 2 and run["env_steps"][-1] > 0 and all(w < seconds for w in run["walls"][1:-1])
    walls = r["walls"]
    assert walls == sorted(walls) and walls[0] == max(run["walls"][0] for run in runs)
    assert walls[-1] == max(min(run["walls"][-1] for run in runs), walls[0])
    assert np.all(np.isfinite(r["by_alpha"]["0"]["seed_curves"]))
    entry = r["by_alpha"]["0"]
    for run, curve in zip(runs, entry["seed_curves"]):
        assert curve == step_curve(run["walls"], run["returns"], walls)
    np.testing.assert_allclose(entry["mean_curve"], np.mean(entry["seed_curves"], axis=0))
    assert entry["best_mean"] == pytest.approx(max(entry["mean_curve"]))
    # Updates come from env steps past the prefill at the settings' updates per env step.
    assert r["grad_steps"] == [int(max(0.0, s - 64) * 4 / 16) for s in r["env_steps"]]
    assert r["updates_per_s"] == pytest.approx(r["env_steps_per_s"] * 4 / 16)
    line = table([r]).splitlines()[1]
    assert line.startswith("brax sac") and line.split()[-1] == "-"  # no observable ready time
    write_csv("/dev/null", [r])


def test_a_peer_without_published_settings_is_a_one_line_error(capsys):
    from arjax.bench import main
    assert main(["--learning", "ant", "--peer", "sac"]) == 2
    assert main(["--learning", "hopper", "--peer", "sac", "--peer-seeds", "0"]) == 2
    lines = [l for l in capsys.readouterr().err.splitlines() if l]
    assert len(lines) == 2 and all(l.startswith("error: ") for l in lines) and "walker2d" in lines[0]


def test_the_benchmark_keeps_the_peers_evaluations_when_its_job_is_cut_off(tmp_path, monkeypatch):
    import arjax.brax_peer as peer
    from arjax.bench import main

    def cut_off(env_name, seeds, seconds, snapshot_every, eval_every, on_partial=None, **kw):
        run = peer.new_run(0, dict(peer.PUBLISHED_SAC[env_name]))
        for wall, step, ret in [(90.0, 0, 80.0), (140.0, 50_000, 1000.0), (150.0, 100_000, 2100.0)]:
            peer.add_evaluation(run, wall, step, ret, 2 * wall)
            if len(run["walls"]) >= 2:
                on_partial(peer.peer_record(env_name, [run], seconds, snapshot_every, partial=True))
        raise KeyboardInterrupt  # the job's time limit, before the peer's budget was spent

    monkeypatch.setattr(peer, "sac_record", cut_off)
    out = tmp_path / "learning.json"
    with pytest.raises(KeyboardInterrupt):
        main(["--learning", "hopper", "--peer", "sac", "--peer-seeds", "1", "--seconds", "240",
              "--snapshot-every", "10", "--json", str(out), "--csv", str(tmp_path / "learning.csv")])
    [record] = json.loads(out.read_text())
    assert record["partial"] and record["job_s"] == 300.0
    assert record["by_alpha"]["0"]["time_to"] == {"1000": 140.0, "2000": 150.0, "3000": None}
    assert (tmp_path / "learning.csv").read_text().count("\n") == 1 + len(record["walls"])
