"""Resume without a saved replay buffer refills it and says so. (Bit-identical resume after SIGKILL is in
tests/test_reliability.py.)"""

import pytest

from arjax.run_io import read_metrics
from arjax.runner import run
from test_metrics_log import read_events
from tiny_runner import TINY


def test_resume_without_buffer_refills(tmp_path):
    run(TINY, str(tmp_path / "r"), progress=lambda s: None, max_epochs=1, include_buffer=False)
    said = []
    run(TINY, str(tmp_path / "r"), resume=True, progress=said.append, max_epochs=2)
    assert any("without a replay buffer" in s for s in said)
    rows = read_metrics(str(tmp_path / "r" / "metrics.jsonl"))
    assert len(rows) == 2
    # TensorBoard's view of the run holds every epoch once, the one before the resume included
    events = read_events(tmp_path / "r" / "tensorboard")
    assert events["eval/episode_reward"] == [(r["env_steps"], pytest.approx(r["eval/return"])) for r in rows]
