"""orbax save / restore / resume of the whole TrainState; the replay buffer is optional.

A checkpoint is one orbax step folder holding three items: ``state`` (the TrainState without its
buffer), ``buffer`` (when kept) and ``meta`` (JSON: the config digest, the package version, the epoch,
and the arrays' fingerprint (arjax.fingerprint), checked on restore).
A state may be host arrays or jax.Arrays sharded over the devices of several processes (a run under
--distributed): orbax then writes each process's shards, and every process must call ``save`` and
``restore`` together.
orbax writes each step into a temporary folder and renames it when complete, so a kill during a save
leaves the previous checkpoint as the latest usable one.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import sys
import threading
from typing import Optional, Tuple

import jax
import numpy as np
import orbax.checkpoint as ocp

from arjax import __version__
from arjax.fingerprint import fingerprint_and_finite
from arjax.sharding import writes_files


class CheckpointError(RuntimeError):
    pass


def _flat(tree) -> dict:
    """Leaves by position. orbax refuses zero-size arrays (MJX data has some), so those are left out
    and recreated from the abstract structure on restore."""
    return {f"{i:05d}": x if isinstance(x, jax.Array) else np.asarray(x)
            for i, x in enumerate(jax.tree.leaves(tree)) if np.size(x) > 0}


def _items(flat_state: dict, flat_buffer: dict) -> dict:
    """The saved arrays under one name each, as the fingerprint covers them."""
    return {**{f"state/{k}": x for k, x in flat_state.items()}, **{f"buffer/{k}": x for k, x in flat_buffer.items()}}


def _unflat(flat: dict, abstract):
    leaves, treedef = jax.tree.flatten(abstract)
    out = [flat[f"{i:05d}"] if f"{i:05d}" in flat else np.zeros(a.shape, a.dtype) for i, a in enumerate(leaves)]
    return jax.tree.unflatten(treedef, out)


def _abstract_flat(abstract, shardings=None) -> dict:
    """What orbax restores into: jax.Arrays laid out as ``shardings`` (a tree like ``abstract``) where given,
    else on this process's first device (which the caller fetches), however many devices wrote them."""
    leaves = jax.tree.leaves(abstract)
    places = ([jax.sharding.SingleDeviceSharding(jax.local_devices()[0])] * len(leaves) if shardings is None
              else jax.tree.leaves(shardings))
    return {f"{i:05d}": jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s)
            for i, (a, s) in enumerate(zip(leaves, places)) if int(np.prod(a.shape)) > 0}


def _manager(directory: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    # One process's own checkpoints: a distributed sweep trains each slice in a one-process trainer
    # (arjax.sweep_processes), since orbax inside a multi-process runtime writes host arrays from process 0.
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager(os.path.abspath(directory), options=options)


def save(directory: str, epoch: int, state, digest: str, include_buffer: bool = True) -> None:
    """Write ``state`` (host arrays or jax.Arrays) as checkpoint ``epoch``; a state holding non-finite
    values is refused (CheckpointError), as is a full disk, which leaves the older checkpoints as they were."""
    flat_state = _flat(state._replace(buffer=None))
    flat_buffer = _flat(state.buffer) if include_buffer else {}
    fingerprint, finite = fingerprint_and_finite(_items(flat_state, flat_buffer))
    if not finite:
        raise CheckpointError(f"refusing to save epoch {epoch}: the train state holds non-finite values")
    items = {"state": ocp.args.StandardSave(flat_state),
             "meta": ocp.args.JsonSave({"digest": digest, "version": __version__, "epoch": int(epoch),
                                        "has_buffer": bool(include_buffer), "fingerprint": fingerprint})}
    if include_buffer:
        items["buffer"] = ocp.args.StandardSave(flat_buffer)
    try:
        with _quiet_background_failures(), _manager(directory) as mgr:
            mgr.save(int(epoch), args=ocp.args.Composite(**items))
            mgr.wait_until_finished()
    except Exception as exc:
        if not _disk_full(exc):
            raise
        _silence_orbax_leftovers()
        for name in os.listdir(directory):  # orbax's half-written folder: free its space, keep the others
            if name.startswith(f"{int(epoch)}.") and "tmp" in name:
                shutil.rmtree(os.path.join(directory, name), ignore_errors=True)
        raise CheckpointError(f"disk full: the checkpoint of epoch {epoch} could not be written to {directory}; "
                              + _what_resumes(directory)) from None


def _what_resumes(directory: str) -> str:
    kept = latest_epoch(directory)
    return ((f"the newest complete one is epoch {kept}" if kept is not None else "no complete checkpoint is there yet")
            + " (free some space, then --resume)")


@contextlib.contextmanager
def disk_full_is_one_line(directory: str):
    """A full disk met by any other write of a run (its metrics, exported policy, event files, figures) ends
    as the same one line as a checkpoint's: what could not be written, and the checkpoint to resume from."""
    try:
        yield
    except CheckpointError:
        raise
    except Exception as exc:
        if not _disk_full(exc):
            raise
        what = getattr(exc, "filename", None) or "a file of the run"
        raise CheckpointError(f"disk full: {what} could not be written; in {directory} "
                              + _what_resumes(directory)) from None


def _disk_full(exc: BaseException) -> bool:
    """ENOSPC, however orbax or tensorstore wrapped it."""
    while exc is not None:
        if getattr(exc, "errno", None) == errno.ENOSPC or "No space left on device" in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _is_disk_full_noise(exc) -> bool:
    return _disk_full(exc) or "Event loop is closed" in str(exc)


@contextlib.contextmanager
def _quiet_background_failures():
    """orbax and tensorstore write from threads and callbacks; when the disk is full, each of them would
    print its own traceback and absl log line. While a save runs those are held back (the save still
    raises); after a failed save, ``_silence_orbax_leftovers`` keeps the late ones quiet too."""
    import logging
    absl = logging.getLogger("absl")
    hooks = (threading.excepthook, sys.excepthook, sys.unraisablehook)
    level = absl.level
    threading.excepthook = lambda args: None if _is_disk_full_noise(args.exc_value) else hooks[0](args)
    sys.excepthook = lambda t, v, tb: None if _is_disk_full_noise(v) else hooks[1](t, v, tb)
    sys.unraisablehook = lambda u: None if _is_disk_full_noise(u.exc_value) else hooks[2](u)
    absl.setLevel(logging.CRITICAL)
    try:
        yield
    except BaseException as exc:
        if not _disk_full(exc):
            threading.excepthook, sys.excepthook, sys.unraisablehook = hooks
            absl.setLevel(level)
        raise
    else:
        threading.excepthook, sys.excepthook, sys.unraisablehook = hooks
        absl.setLevel(level)


def _silence_orbax_leftovers() -> None:
    """After a failed save, orbax's pending futures log their errors when collected (asyncio's "exception
    was never retrieved"): the one CheckpointError already says it all."""
    import logging
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)


def latest_epoch(directory: str) -> Optional[int]:
    if not os.path.isdir(directory):
        return None
    with _manager(directory) as mgr:
        return mgr.latest_step()


def restore(directory: str, abstract_state, digest: str, epoch: Optional[int] = None,
            shardings=None) -> Tuple[object, int, bool]:
    """Restore into the structure of ``abstract_state`` (e.g. ``jax.eval_shape(trainer.init, key)``): host
    arrays, or jax.Arrays laid out as ``shardings`` (a tree like it) where given.

    Returns (state, epoch, had_buffer). Without a saved buffer the abstract buffer's zeros come back and
    the caller refills it. A checkpoint from another config or version raises CheckpointError.
    """
    with _manager(directory) as mgr:
        epoch = mgr.latest_step() if epoch is None else epoch
        if epoch is None:
            raise CheckpointError(f"no checkpoint in {directory}")
        try:
            meta = mgr.restore(epoch, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as exc:  # orbax raises several types for unreadable folders
            raise CheckpointError(f"checkpoint {directory}/{epoch} is unreadable: "
                                  f"{str(exc).splitlines()[0][:300]}") from exc
        if meta.get("digest") != digest or meta.get("version") != __version__:
            raise CheckpointError(
                f"checkpoint {directory}/{epoch} was written by config {meta.get('digest')} / arjax "
                f"{meta.get('version')}, not this run's config {digest} / arjax {__version__}")
        placed = (None, None) if shardings is None else (shardings._replace(buffer=None), shardings.buffer)
        items = {"state": ocp.args.StandardRestore(_abstract_flat(abstract_state._replace(buffer=None), placed[0]))}
        if meta["has_buffer"]:
            items["buffer"] = ocp.args.StandardRestore(_abstract_flat(abstract_state.buffer, placed[1]))
        try:
            got = mgr.restore(epoch, args=ocp.args.Composite(**items))
        except Exception as exc:
            raise CheckpointError(f"checkpoint {directory}/{epoch} is corrupt or truncated: "
                                  f"{str(exc).splitlines()[0][:300]}") from exc
    if shardings is None:
        got = {k: {i: np.asarray(x) for i, x in v.items()} for k, v in got.items()}
    if fingerprint_and_finite(_items(got["state"], got.get("buffer", {})))[0] != meta.get("fingerprint"):
        raise CheckpointError(f"checkpoint {directory}/{epoch} is corrupt: its arrays do not match the fingerprint "
                              "written with them")
    state = _unflat(got["state"], abstract_state._replace(buffer=None))
    if meta["has_buffer"]:
        buffer = _unflat(got["buffer"], abstract_state.buffer)
    else:
        buffer = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), abstract_state.buffer)
    return state._replace(buffer=buffer), int(epoch), bool(meta["has_buffer"])


def restore_newest_intact(directory: str, abstract_state, digest: str, warn=print,
                          shardings=None) -> Tuple[object, int, bool]:
    """``restore`` of the newest checkpoint that verifies. A damaged newer one (unreadable, truncated, or
    failing its fingerprint) is moved aside to ``<directory>-damaged/<epoch>``, and ``warn`` says so in one
    line, once an older one has restored; if none does, nothing is moved and the newest one's error is
    raised. A checkpoint of another config or version is not damage: it is refused as ``restore`` does.
    Under several processes, process 0 alone moves folders."""
    with _manager(directory) as mgr:
        epochs = sorted(mgr.all_steps(), reverse=True)
    if not epochs:
        raise CheckpointError(f"no checkpoint in {directory}")
    damaged = []
    for epoch in epochs:
        try:
            result = restore(directory, abstract_state, digest, epoch, shardings)
        except CheckpointError as exc:
            if "was written by config" in str(exc):
                raise
            damaged.append((epoch, exc))
            continue
        aside = directory.rstrip("/") + "-damaged"
        for bad, exc in damaged:
            if writes_files():
                os.makedirs(aside, exist_ok=True)
                os.replace(os.path.join(directory, str(bad)), os.path.join(aside, str(bad)))
            warn(f"checkpoint of epoch {bad} is damaged ({str(exc).split(': ', 1)[-1][:120]}); moved it to "
                 f"{aside}/{bad} and resumed from epoch {epoch}, the newest that verifies")
        return result
    raise damaged[0][1]
