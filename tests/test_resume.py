"""Resume without a saved replay buffer refills it and says so. (Bit-identical resume after SIGKILL is in
tests/test_reliability.py.)"""

from arjax.runner import read_metrics, run
from tiny_runner import TINY


def test_resume_without_buffer_refills(tmp_path):
    run(TINY, str(tmp_path / "r"), progress=lambda s: None, max_epochs=1, include_buffer=False)
    said = []
    run(TINY, str(tmp_path / "r"), resume=True, progress=said.append, max_epochs=2)
    assert any("without a replay buffer" in s for s in said)
    assert len(read_metrics(str(tmp_path / "r" / "metrics.jsonl"))) == 2
