"""The benchmark's evaluation timing: with --eval-progress it runs the same grid through the progress
callback evaluate_runs uses, so the two rows differ only by that callback."""

from arjax.bench import evaluation_timing
from arjax.config import CPU, validate
from arjax.envs import make_vec_env


def test_evaluation_timing_with_and_without_the_progress_callback():
    # spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
    config = validate(CPU.replace(env="inverted_pendulum", hidden=(8, 8), episode_length=20, num_envs=2,
                                  batch_size=8, learning_starts=8, eval_envs=2, param_groups=2, backend="spring"))
    env = make_vec_env("inverted_pendulum", config.backend, 20)
    plain = evaluation_timing(config, env, seeds=2, episodes=1, grids=("mass",))
    reported = evaluation_timing(config, env, seeds=2, episodes=1, grids=("mass",), with_progress=True)
    assert plain["episodes"] == reported["episodes"] == 2 * 21
    assert (plain["progress"], plain["progress_lines"]) == (False, 0)
    assert (reported["progress"], reported["progress_lines"]) == (True, 10)  # one line per tenth of the steps


def test_normalizer_timing_times_both_normalisers():
    from arjax.bench import normalizer_timing
    got = normalizer_timing(rows=8, dims=(3,), repeats=1, calls=2)
    assert set(got) == {3} and set(got[3]) == {"arjax", "brax"} and all(t > 0 for t in got[3].values())
