"""Resume without a saved replay buffer refills it and says so. (Bit-identical resume after SIGKILL is in
tests/test_reliability.py.)"""

from arjax.config import CPU, validate
from arjax.runner import read_metrics, run

# spring pipeline: these checks do not depend on the physics, and it compiles faster (conftest.py)
TINY = validate(CPU.replace(env="inverted_pendulum", num_envs=4, batch_size=32, hidden=(16, 16), steps_per_epoch=5,
                            learning_starts=32, total_steps=112, episode_length=50, eval_envs=2, param_groups=2,
                            replay_capacity=1000, ratio=2, checkpoint_every=1, exploration="param",
                            param_interval=3, eval_every=1, backend="spring"))


def test_resume_without_buffer_refills(tmp_path):
    run(TINY, str(tmp_path / "r"), progress=lambda s: None, max_epochs=1, include_buffer=False)
    said = []
    run(TINY, str(tmp_path / "r"), resume=True, progress=said.append, max_epochs=2)
    assert any("without a replay buffer" in s for s in said)
    assert len(read_metrics(str(tmp_path / "r" / "metrics.jsonl"))) == 2
