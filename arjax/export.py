"""The exported policy of a run: the deterministic actor, its observation normaliser and the config, in one
small NPZ file with a checksum, and the adversary where the run has one (so that a video or an evaluation
can show the run's own joint policy). No critic, optimiser or replay: a Hopper `fast` policy is ~300 KiB
where a checkpoint with its replay is ~430 MiB, so training and evaluation can run as separate short jobs
with only this file travelling between them.

A run folder holds ``policy.npz`` (the policy of its latest checkpoint, rewritten with each checkpoint) and,
where it evaluates during training, ``policy_best.npz`` (the policy of its best evaluation so far). The file
is plain NPZ: arrays under their parameter paths (``actor/params/Dense_0/kernel``, ``adversary/...``, ``obs_stats/mean``) and
``meta``, a JSON string with the config, the epoch, the evaluation return if any, the arjax version and a
sha256 of the arrays, checked on load.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from typing import Any, NamedTuple, Optional

import numpy as np

from arjax import __version__
from arjax.run_io import write_atomic

LATEST = "policy.npz"
BEST = "policy_best.npz"


class ExportError(RuntimeError):
    """A missing, truncated or altered policy file; the message names the file."""


class ExportedPolicy(NamedTuple):
    actor: Any  # flax params of the actor
    obs_stats: Any  # normalizer.RunningStats
    config: Any  # arjax.config.Config
    meta: dict  # epoch, eval_return, version, sha256
    adversary: Any = None  # flax params of the adversary; None for DDPG runs and files without one


def _flatten(tree, prefix: str) -> dict:
    out = {}
    for k, v in tree.items():
        path = f"{prefix}/{k}"
        if isinstance(v, dict) or hasattr(v, "items"):
            out.update(_flatten(dict(v), path))
        else:
            out[path] = np.asarray(v)
    return out


def _nest(flat: dict, prefix: str) -> dict:
    root = {}
    for path, v in flat.items():
        if not path.startswith(prefix + "/"):
            continue
        node = root
        *parents, leaf = path[len(prefix) + 1:].split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return root


def _checksum(arrays: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        h.update(k.encode())
        h.update(str(arrays[k].dtype).encode())
        h.update(np.ascontiguousarray(arrays[k]).tobytes())
    return h.hexdigest()


def export_policy(path: str, actor, obs_stats, config, epoch: int, eval_return: Optional[float] = None,
                  adversary=None) -> None:
    """Write the policy file atomically (a temporary file, then a rename)."""
    arrays = _flatten(dict(actor), "actor")
    if adversary is not None:
        arrays.update(_flatten(dict(adversary), "adversary"))
    arrays.update({f"obs_stats/{k}": np.asarray(v) for k, v in obs_stats._asdict().items()})
    meta = {"config": config.to_dict(), "digest": config.digest(), "epoch": int(epoch), "version": __version__,
            "eval_return": None if eval_return is None else float(eval_return), "sha256": _checksum(arrays)}
    buf = io.BytesIO()
    np.savez(buf, meta=np.asarray(json.dumps(meta)), **arrays)
    write_atomic(path, buf.getvalue())


def load_exported(path: str) -> ExportedPolicy:
    """Read and verify a policy file (ExportError in one line if it is missing, cut or altered)."""
    from arjax.config import Config
    from arjax.normalizer import RunningStats
    if not os.path.isfile(path):
        raise ExportError(f"{path!r}: no exported policy there")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except Exception as exc:  # a cut zip raises one of several errors, each meaning the same here
        raise ExportError(f"{path!r} is not a readable policy file ({type(exc).__name__}: {exc})")
    if _checksum(arrays) != meta.get("sha256"):
        raise ExportError(f"{path!r} fails its checksum: the file was altered or cut")
    stats = RunningStats(**{f: arrays[f"obs_stats/{f}"] for f in RunningStats._fields})
    return ExportedPolicy(actor=_nest(arrays, "actor"), obs_stats=stats, config=Config.from_dict(meta["config"]),
                          meta=meta, adversary=_nest(arrays, "adversary") or None)


def best_return(folder: str) -> float:
    """The evaluation return of the folder's best exported policy so far (-inf if none): where a resumed run
    goes on comparing."""
    path = os.path.join(folder, BEST)
    try:
        value = load_exported(path).meta.get("eval_return")
    except ExportError:  # none yet, or a file cut by a kill: the next evaluation writes a new one
        return float("-inf")
    return float("-inf") if value is None else float(value)
