"""metrics.jsonl, its TensorBoard view under brax's names, and the offline W&B run. The event files are read
back with a TFRecord parser written here, not with the writer's own code."""

import glob
import json
import os
import struct

import pytest

from arjax.config import Config
from arjax.metrics_log import MetricsLog, Tracking, scalars

ROWS = [{"epoch": e, "env_steps": 400 * e, "grad_steps": 30 * e, "wall_time": 1.5 * e, "steps_per_sec": 90.0 + e,
         "training/critic_loss": 0.5 / e, "eval/return": 10.0 * e, "eval/return_std": 1.0 + e} for e in (1, 2, 3)]


def read_events(folder):
    """{tag: [(step, value), ...]} of every scalar in the TensorBoard event files under ``folder``."""
    from tensorboardX.proto import event_pb2
    out = {}
    for path in sorted(glob.glob(os.path.join(folder, "events.out.tfevents.*"))):
        data = open(path, "rb").read()
        at = 0
        while at < len(data):  # TFRecord: u64 length, u32 crc, payload, u32 crc
            (length,) = struct.unpack("<Q", data[at:at + 8])
            event = event_pb2.Event.FromString(data[at + 12:at + 12 + length])
            at += 12 + length + 4
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out


def test_scalars_use_brax_names():
    s = scalars(ROWS[0])
    assert s["eval/episode_reward"] == 10.0 and s["eval/episode_reward_std"] == 2.0
    assert s["training/sps"] == 91.0 and s["training/env_steps"] == 400.0
    assert s["training/critic_loss"] == 0.5 and "epoch" not in s
    assert "training/return" not in scalars({"training/return": float("nan"), "env_steps": 3})


def test_tensorboard_mirrors_metrics_and_resume_rebuilds_it(tmp_path):
    folder = str(tmp_path)
    with MetricsLog(folder, Config()) as log:
        for row in ROWS:
            log.append(row)
    assert [json.loads(l) for l in open(tmp_path / "metrics.jsonl")] == ROWS
    events = read_events(tmp_path / "tensorboard")
    assert events["eval/episode_reward"] == [(400, 10.0), (800, 20.0), (1200, 30.0)]
    assert events["training/sps"] == [(400, 91.0), (800, 92.0), (1200, 93.0)]
    # A resume keeps two epochs (metrics.jsonl already cut back) and trains epoch 3 again with a new result:
    # TensorBoard must show each epoch once, the repeated one with its new value.
    open(tmp_path / "metrics.jsonl", "w").write("".join(json.dumps(r) + "\n" for r in ROWS[:2]))
    (first,) = glob.glob(str(tmp_path / "tensorboard" / "events.out.tfevents.*"))
    os.rename(first, str(tmp_path / "tensorboard" / "events.out.tfevents.1000000000.crashed"))  # an older process's
    again = dict(ROWS[2], **{"eval/return": 99.0})
    with MetricsLog(folder, Config(), resume_rows=ROWS[:2]) as log:
        log.append(again)
    events = read_events(tmp_path / "tensorboard")
    assert events["eval/episode_reward"] == [(400, 10.0), (800, 20.0), (1200, 99.0)]
    assert [json.loads(l) for l in open(tmp_path / "metrics.jsonl")] == ROWS[:2] + [again]


def test_wandb_offline_run_gets_every_row(tmp_path, monkeypatch):
    wandb = pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    log = MetricsLog(str(tmp_path), Config(seed=3), tracking=Tracking(project="arjax-test", group="g"))
    run = log._wandb
    for row in ROWS:
        log.append(row)
    assert run.summary["eval/episode_reward"] == 30.0 and run.summary["training/sps"] == 93.0
    assert run.config["seed"] == 3 and run.group == "g"
    log.close()
    assert glob.glob(str(tmp_path / "wandb" / "offline-run-*" / "*.wandb")), os.listdir(tmp_path / "wandb")
    assert wandb.run is None or wandb.run is not run


def test_track_without_wandb_is_one_line_before_any_run(monkeypatch):
    import argparse
    import importlib.util

    from arjax.metrics_log import tracking_from_args
    args = argparse.Namespace(track=True, wandb_project="p", wandb_entity=None)
    assert tracking_from_args(args) == Tracking(project="p") or importlib.util.find_spec("wandb") is None
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ValueError, match=r"--track needs the wandb package"):
        tracking_from_args(args)
    assert tracking_from_args(argparse.Namespace(track=False)) == Tracking()


def test_progress_lines_give_an_eta():
    from arjax.loop import eta_text
    from arjax.runner import _progress_line
    assert [eta_text(s) for s in (5, 125, 3725)] == ["ETA 5s", "ETA 2m05s", "ETA 1h02m"]
    row = {"epoch": 3, "env_steps": 1000, "steps_per_sec": 50.0, "training/critic_loss": 0.1, "wall_time": 12.0}
    assert _progress_line(row, epochs_left=7, epoch_seconds=2.0).endswith("| ETA 14s")
    assert "ETA" not in _progress_line(row)  # the last epoch


def test_tensorboards_own_reader_sees_the_scalars(tmp_path):
    """TensorBoard's event reader (the one `tensorboard --logdir` runs) loads the files with every scalar at
    its env step."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    with MetricsLog(str(tmp_path), Config()) as log:
        for row in ROWS:
            log.append(row)
    acc = EventAccumulator(str(tmp_path / "tensorboard"), size_guidance={"scalars": 0})
    acc.Reload()
    assert {"eval/episode_reward", "training/sps", "training/critic_loss"} <= set(acc.Tags()["scalars"])
    got = [(e.step, e.value) for e in acc.Scalars("eval/episode_reward")]
    assert got == [(400, 10.0), (800, 20.0), (1200, 30.0)]
    assert [e.value for e in acc.Scalars("training/critic_loss")] == pytest.approx([0.5, 0.25, 0.5 / 3])
