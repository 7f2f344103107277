"""A full disk and a read-only file system, on a small tmpfs where this process may mount one (root);
elsewhere the tests are skipped and say why. Each case runs the train command in a process of its own."""

import errno
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from arjax import checkpoint
from arjax.run_io import read_metrics
from tiny_runner import TINY, cli_flags


@pytest.fixture
def small_disk(tmp_path):
    """A 320 KiB tmpfs: room for the tiny run's first checkpoint (about 180 KiB on a tmpfs) and its files
    (about 45 KiB), and about 90 KiB short of a second checkpoint beside them. (At 600 KiB a third
    checkpoint fitted or not by the timing of orbax's deletion of the oldest.)"""
    mount_point = tmp_path / "disk"
    mount_point.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=320k", "tmpfs", str(mount_point)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {done.stderr.strip()}")
    yield mount_point
    subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)


def _cli(argv):
    return subprocess.run([sys.executable, "-m", "arjax.train"] + argv, capture_output=True, text=True, timeout=600)


def test_a_full_disk_is_one_line_naming_the_epoch_kept_and_so_is_its_resume(small_disk):
    out = str(small_disk / "run")
    first = _cli(cli_flags(TINY) + ["--out", out])
    again = _cli(cli_flags(TINY) + ["--out", out, "--resume"])
    for done in (first, again):
        errors = [ln for ln in done.stderr.splitlines() if ln.strip() and not ln.startswith("warning:")]
        assert done.returncode == 1 and len(errors) == 1, done.stderr[-3000:]
        # Which write meets the full disk first varies with the timing of orbax's deletion of older checkpoints:
        # the checkpoint, or another file of the run. Either way the line names what was not written.
        assert re.match(rf"error: disk full: (the checkpoint of epoch \d+|{re.escape(out)}/\S+) could not be written",
                        errors[0]) and "--resume" in errors[0], errors
        assert "Traceback" not in done.stderr
    kept = checkpoint.latest_epoch(f"{out}/checkpoints")
    assert kept is not None and f"the newest complete one is epoch {kept}" in again.stderr
    assert [r["epoch"] for r in read_metrics(f"{out}/metrics.jsonl")][:kept] == list(range(1, kept + 1))


def test_a_full_disk_met_outside_a_checkpoint_is_the_same_one_line(tmp_path):
    """The metrics line, the exported policy or an event file can be the write that meets the full disk:
    it names the file and what --resume would start from, as a checkpoint's does; other errors pass."""
    ckpts, metrics = str(tmp_path / "checkpoints"), str(tmp_path / "metrics.jsonl")
    with pytest.raises(checkpoint.CheckpointError) as e:
        with checkpoint.disk_full_is_one_line(ckpts):
            raise OSError(errno.ENOSPC, "No space left on device", metrics)
    assert str(e.value) == (f"disk full: {metrics} could not be written; in {ckpts} no complete checkpoint is "
                            "there yet (free some space, then --resume)")
    with pytest.raises(checkpoint.CheckpointError, match="^disk full: a file of the run could not be written"):
        with checkpoint.disk_full_is_one_line(ckpts):  # as tensorstore words it, inside another error
            raise ValueError("writing chunk failed") from RuntimeError("No space left on device")
    with pytest.raises(PermissionError):
        with checkpoint.disk_full_is_one_line(ckpts):
            raise PermissionError(errno.EACCES, "Permission denied", metrics)


def test_a_write_that_meets_a_full_disk_names_its_file(small_disk):
    """write() and close() of an open file raise ENOSPC without a file name; the run's writers add it."""
    from arjax import export
    from arjax.config import CPU
    from arjax.normalizer import RunningStats
    from arjax.run_io import write_json_atomic
    with open(small_disk / "filler", "wb") as f:
        with pytest.raises(OSError):
            f.write(b"\0" * 400 * 1024)
            f.flush()
            os.fsync(f.fileno())
    ckpts = str(small_disk / "checkpoints")
    stats = RunningStats(mean=np.zeros(3), var=np.ones(3), count=np.ones(()))
    for path, write in ((small_disk / "config.json", lambda p: write_json_atomic(p, {"rows": list(range(20_000))})),
                        (small_disk / export.LATEST, lambda p: export.export_policy(
                            p, {"w": np.zeros((256, 256), np.float32)}, stats, CPU, 1))):
        with pytest.raises(checkpoint.CheckpointError, match=f"^disk full: {re.escape(str(path))} could not be written"):
            with checkpoint.disk_full_is_one_line(ckpts):
                write(str(path))


def test_an_out_on_a_read_only_file_system_is_one_line(small_disk):
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    done = _cli(cli_flags(TINY) + ["--out", str(small_disk / "run")])
    errors = [ln for ln in done.stderr.splitlines() if "error" in ln]
    assert done.returncode == 2 and len(errors) == 1 and "out" in errors[0], done.stderr[-2000:]
