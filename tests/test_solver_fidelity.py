"""experiments.solver_fidelity: its departure and percentile helpers against NumPy by hand, bad input
refused before anything compiles, and a tiny InvertedPendulum run whose files hold what the summary says."""

import json

import numpy as np
import pytest

from experiments import solver_fidelity as sf


def test_departure_step_is_the_first_step_beyond_the_threshold():
    steps, episodes, dims = 6, 3, 2
    ref = np.zeros((steps, episodes, dims))
    q = ref.copy()
    q[2, 0, 1] = sf.DEPARTURE * 1.5   # episode 0 departs at its 3rd step
    q[4, 0, 0] = 1.0                  # a later departure does not move it
    q[:, 1, 0] = sf.DEPARTURE         # exactly at the threshold is not a departure
    q[5, 2, 0] = -2 * sf.DEPARTURE    # episode 2 departs at its last step, by a negative offset
    np.testing.assert_array_equal(sf.departure_step(q, ref), [3, steps + 1, 6])


def test_percentiles_match_numpy():
    x = np.random.default_rng(0).exponential(size=1001)
    p = sf.percentiles(x)
    assert p["median"] == pytest.approx(np.sort(x)[500])
    assert p["max"] == x.max() and p["median"] <= p["p90"] <= p["p99"] <= p["max"]


@pytest.mark.parametrize("argv", [["--env", "swimmer"], ["--env", "moon"], ["--ls", "0"], ["--ls", "a,b"],
                                  ["--episodes", "0"], ["--speed-envs", "-1"]])
def test_bad_input_is_refused_before_compiling(argv, capsys):
    with pytest.raises(SystemExit) as e:
        sf.main(argv + ["--out", "/nonexistent/x"])
    assert e.value.code == 2 and "error" in capsys.readouterr().err


def test_tiny_run_writes_its_files(tmp_path):
    out = tmp_path / "sf"
    assert sf.main(["--env", "inverted_pendulum", "--ls", "1", "--envs", "2", "--steps", "3", "--episodes", "2",
                    "--episode-steps", "4", "--speed-envs", "0", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["settings"]) == {"reference", "default", "ls=1"}
    assert summary["settings"]["ls=1"]["ls_iterations"] == 1 and summary["one_step_states"] == 6
    ref = summary["settings"]["reference"]
    # The reference against itself: no error, no return difference, never departs.
    assert ref["one_step_relative_qvel_error"]["max"] == 0 and ref["one_step_qpos_error"]["max"] == 0
    assert ref["episode_return_minus_reference"]["mean"] == 0 and ref["departure_step"]["median"] == 5
    errors = np.load(out / "one_step_errors.npz")
    assert set(errors.files) == {"reference", "default", "ls_1"}
    assert summary["settings"]["ls=1"]["one_step_relative_qvel_error"]["max"] == pytest.approx(float(errors["ls_1"].max()))
    assert (out / "one_step_errors.png").stat().st_size > 0
