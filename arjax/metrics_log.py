"""Where an epoch's metrics row goes: metrics.jsonl, TensorBoard event files, and optionally Weights & Biases.

metrics.jsonl is the record; the others are views of it. TensorBoard events live in ``<run>/tensorboard/``
under brax's metric names where brax has one (``eval/episode_reward``, ``training/sps``, ...), with env
steps on the x axis. On resume metrics.jsonl is cut back to the checkpoint's epoch, so the event files are
rewritten from it: TensorBoard then never shows the epochs that a crash made the run repeat.

W&B (``Tracking``) is off unless asked for; it needs the ``wandb`` package and honours ``WANDB_MODE``
(``offline`` writes under ``<run>/wandb/`` without an account).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
from typing import NamedTuple, Optional

from arjax.run_io import names_its_file

METRICS = "metrics.jsonl"
TENSORBOARD = "tensorboard"

# Our row keys under the names brax's trainers log (brax/training/agents/*/train.py).
BRAX_NAMES = {
    "eval/return": "eval/episode_reward",
    "eval/return_std": "eval/episode_reward_std",
    "steps_per_sec": "training/sps",
    "env_steps": "training/env_steps",
    "grad_steps": "training/grad_steps",
    "wall_time": "training/walltime",
}
# Row keys that are bookkeeping, not curves.
NOT_SCALARS = ("epoch",)


class Tracking(NamedTuple):
    """W&B settings of a run or sweep: ``project`` None means no W&B."""
    project: Optional[str] = None
    entity: Optional[str] = None
    group: Optional[str] = None  # a sweep's members share one group


def scalar_name(key: str) -> str:
    return BRAX_NAMES.get(key, key if "/" in key else f"training/{key}")


def scalars(row: dict) -> dict:
    """The row's finite numbers under their logged names. A NaN in a row means "none this epoch" (the
    training return of an epoch in which no episode ended), so it is no point on a curve."""
    return {scalar_name(k): float(v) for k, v in row.items()
            if k not in NOT_SCALARS and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}


class EventFile:
    """A TensorBoard event file written in the calling thread, flushed with every row. tensorboardX's own
    writer runs a background thread and an exit hook, which turn a full disk into several tracebacks; here
    a failed write prints one warning, and the run goes on with metrics.jsonl, the record."""

    def __init__(self, folder: str):
        import socket
        import time

        from tensorboardX.proto import event_pb2
        from tensorboardX.record_writer import RecordWriter
        self._event = event_pb2.Event
        self._writer = None
        try:
            os.makedirs(folder, exist_ok=True)
            name = f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}.{os.getpid()}"
            self._writer = RecordWriter(os.path.join(folder, name))
            self._write(self._event(wall_time=time.time(), file_version="brain.Event:2"))
        except OSError as exc:
            self._stop(exc)

    def _stop(self, exc: OSError) -> None:
        print(f"warning: TensorBoard events stopped ({exc}); metrics.jsonl goes on", file=sys.stderr)
        self._writer = None

    def _write(self, event) -> None:
        self._writer.write(event.SerializeToString())
        self._writer.flush()

    def write(self, values: dict, step: int) -> None:
        if self._writer is None or not values:
            return
        import time

        from tensorboardX.summary import scalar
        summaries = [scalar(name, value) for name, value in values.items()]
        summary = summaries[0]
        for extra in summaries[1:]:
            summary.value.extend(extra.value)
        try:
            self._write(self._event(wall_time=time.time(), step=step, summary=summary))
        except OSError as exc:
            self._stop(exc)

    def close(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            except OSError as exc:
                self._stop(exc)
            self._writer = None


class MetricsLog:
    """Appends epoch rows of one run folder to every sink. ``resume_rows`` are the rows kept from before a
    resume (metrics.jsonl already cut back to them); None starts a fresh metrics.jsonl."""

    def __init__(self, folder: str, config, resume_rows: Optional[list] = None, tracking: Tracking = Tracking()):
        self.folder = folder
        self.path = os.path.join(folder, METRICS)
        if resume_rows is None:
            open(self.path, "w").close()
        tb_dir = os.path.join(folder, TENSORBOARD)
        shutil.rmtree(tb_dir, ignore_errors=True)  # rebuilt from metrics.jsonl: no stale or repeated epochs
        self._tb = EventFile(tb_dir)
        self._wandb = _wandb_run(folder, config, tracking) if tracking.project else None
        for row in resume_rows or ():  # W&B keeps its own history of a resumed run: only TensorBoard's is rebuilt
            self._views(row, to_wandb=False)

    def _views(self, row: dict, to_wandb: bool = True) -> None:
        step = int(row.get("env_steps", row.get("epoch", 0)))
        values = scalars(row)
        self._tb.write(values, step)
        if to_wandb and self._wandb is not None:
            self._wandb.log(values, step=step, commit=True)

    def append(self, row: dict) -> None:
        with names_its_file(self.path), open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
        self._views(row)

    def close(self) -> None:
        self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()
            self._wandb = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _wandb_run(folder: str, config, tracking: Tracking):
    import wandb
    import hashlib
    name = os.path.basename(os.path.normpath(folder))
    # One W&B run per run folder and config, resumed under the same id; create_new lets a sweep hold one
    # run per member.
    where = hashlib.sha256(f"{os.path.abspath(folder)}:{config.digest()}".encode()).hexdigest()[:12]
    run_id = f"{name[:48]}-{where}"
    return wandb.init(project=tracking.project, entity=tracking.entity, group=tracking.group, name=name,
                      id=run_id, resume="allow", dir=folder, config=config.to_dict(), reinit="create_new")


def add_tracking_flags(parser) -> None:
    g = parser.add_argument_group("Weights & Biases (off by default; WANDB_MODE=offline needs no account)")
    g.add_argument("--track", action="store_true", help="also log every epoch's metrics to W&B")
    g.add_argument("--wandb-project", default="arjax", help="W&B project (default arjax)")
    g.add_argument("--wandb-entity", default=None, help="W&B entity (default: your W&B default)")


def tracking_from_args(args, group: Optional[str] = None) -> Tracking:
    """The flags' Tracking; with --track and no wandb installed, a one-line ValueError before any run starts."""
    if not args.track:
        return Tracking()
    import importlib.util
    if importlib.util.find_spec("wandb") is None:
        raise ValueError("--track needs the wandb package: pip install 'arjax[track]'")
    return Tracking(project=args.wandb_project, entity=args.wandb_entity, group=group)
