"""Run folders on disk: metrics.jsonl, JSON written atomically, the grouping of run folders into methods,
their policies (exported, or restored from a checkpoint), the evaluation's result files, and a sweep's
members gathered into one file for results/.
"""

from __future__ import annotations

import contextlib
import json
import os
from typing import Optional, Sequence, Tuple

import numpy as np

from arjax.grid import EvaluationError


@contextlib.contextmanager
def names_its_file(path: str):
    """An OSError met while writing ``path`` carries that name: one raised by write(), flush() or close() of an
    open file has none, and a full disk's one-line error (checkpoint.disk_full_is_one_line) names the file."""
    try:
        yield
    except OSError as exc:
        if exc.filename is None and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror, path) from exc
        raise


def write_atomic(path: str, data: bytes) -> None:
    """``data`` into ``path`` through a synced temporary file and a rename, so a kill leaves the old file or
    the new one, never half of one."""
    tmp = f"{path}.tmp{os.getpid()}"  # per process: the shards of a sweep write the same sweep.json at once
    with names_its_file(path):
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: str, data) -> None:
    write_atomic(path, json.dumps(data, indent=2, sort_keys=True).encode())


def truncate_metrics(path: str, epoch: int) -> float:
    """Drop metric lines written after the checkpoint we resume from (they will be recomputed). Returns
    the wall time the kept lines had reached, so that a resumed run's ``wall_time`` goes on from there
    and a learning curve against wall time counts every process's setup, compile and training once."""
    rows = [r for r in read_metrics(path) if r["epoch"] <= epoch] if os.path.exists(path) else []
    with open(path + ".tmp", "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)
    os.replace(path + ".tmp", path)
    return float(rows[-1]["wall_time"]) if rows else 0.0


def read_metrics(path: str) -> list:
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:  # a line cut by a kill: everything before it is intact
                    break
    return rows


def read_config(folder: str):
    """The Config a run folder's config.json holds."""
    from arjax.config import Config
    with open(os.path.join(folder, "config.json")) as f:
        return Config.from_dict(json.load(f)["config"])


def split_member_label(label: str) -> Tuple[str, str]:
    """``experiments.common.Arm.member_label``'s inverse: (the arm's label, the alpha as written) of
    "<arm> a=<alpha>", and (label, "") of a label without an alpha."""
    name, sep, alpha = label.rpartition(" a=")
    return (name, alpha) if sep else (label, "")


def method_label(config) -> str:
    """The name a method gets from its config when no label is given. The training variants are named
    too, as the experiments name their arms, so runs evaluated in separate calls can be told apart."""
    from arjax.config import DOMAIN_RANDOMISATION
    label = "DDPG" if config.method == "baseline" else f"{config.method.upper()} a={config.alpha} N={config.ratio}"
    if config.mass_range is not None:
        lo, hi = config.mass_range
        label += " domain-randomised" + ("" if (lo, hi) == DOMAIN_RANDOMISATION else f" U({lo:g}, {hi:g})")
    if config.train_action_noise_prob > 0:
        label += f" random-action noise {config.train_action_noise_prob:g}"
    if config.off_policy:
        label += " off-policy"
    if config.flipped:
        label += " MaxMin"
    return label


def load_runs(folders: Sequence[str], labels: Optional[dict] = None):
    """Group run folders into methods (same config but the seed). Returns {label: [(folder, config)]}.
    ``labels`` ({folder: label}) names a method after its first folder instead of its config."""
    from arjax import export
    runs = []
    for folder in folders:
        exported = os.path.join(folder, export.LATEST)
        if os.path.isfile(os.path.join(folder, "config.json")):
            config = read_config(folder)
        elif os.path.isfile(exported):  # a folder that holds only the exported policy
            config = _exported(exported).config
        else:
            raise EvaluationError(f"run folder {folder!r} has no config.json nor {export.LATEST}")
        runs.append((folder, config))
    return group_runs(runs, labels)


def group_runs(runs: Sequence[tuple], labels: Optional[dict] = None):
    """{label: [(folder, config)]} of (folder, config) pairs, as ``load_runs`` groups them."""
    groups = {}
    for folder, config in runs:
        key = json.dumps({k: v for k, v in config.to_dict().items() if k not in ("seed", "total_steps")},
                         sort_keys=True, default=str)
        groups.setdefault(key, []).append((folder, config))
    labelled = {}
    for runs in groups.values():
        label = (labels or {}).get(runs[0][0], method_label(runs[0][1]))
        while label in labelled:
            label += "'"
        labelled[label] = runs
    envs = {c.env for runs in labelled.values() for _, c in runs}
    if len(envs) != 1:
        raise EvaluationError(f"runs mix environments {sorted(envs)}: evaluate one env at a time")
    return labelled


def _exported(path):
    from arjax import export
    try:
        return export.load_exported(path)
    except export.ExportError as exc:
        raise EvaluationError(str(exc)) from exc


POLICIES = ("latest", "best")


def load_policies(runs, which: str = "latest", progress=None):
    """Stack the actors and normalisers of one method's runs. ``which``: "latest", the latest checkpoint's
    policy, read from the exported policy.npz where it is of that epoch (or the folder has no checkpoints)
    and else restored from the checkpoint; or "best", policy_best.npz, the best evaluation's during
    training. ``progress`` is told, per folder, which epoch and source were used."""
    import jax

    from arjax import checkpoint, export
    from arjax.train import make_trainer
    if which not in POLICIES:
        raise EvaluationError(f"policy must be one of {', '.join(POLICIES)}, got {which!r}")
    params = []
    trainer = None
    for folder, config in runs:
        trainer = trainer or make_trainer(config)
        ckpt = os.path.join(folder, "checkpoints")
        latest = checkpoint.latest_epoch(ckpt)
        path = os.path.join(folder, export.BEST if which == "best" else export.LATEST)
        policy = _exported(path) if which == "best" or os.path.isfile(path) else None
        if which == "latest" and policy is not None and latest is not None and policy.meta["epoch"] != latest:
            policy = None  # the export lags a checkpoint (a kill between the two): the checkpoint is newer
        if policy is not None:
            if policy.meta["digest"] != config.digest():
                raise EvaluationError(f"{path!r} holds a policy of another config than {folder!r}/config.json")
            params.append((policy.actor, policy.obs_stats))
            epoch, source = policy.meta["epoch"], os.path.basename(path)
        elif latest is None:
            raise EvaluationError(f"run folder {folder!r} has no checkpoint nor {export.LATEST}")
        else:
            abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(config.seed))
            state, epoch, _ = checkpoint.restore(ckpt, abstract, config.digest())
            params.append((state.actor, state.obs_stats))
            source = "checkpoint"
        if progress is not None:
            progress(f"  {folder}: epoch {epoch} ({source})")
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params), trainer


def write_grid(out: str, results: dict, arrays: dict) -> None:
    """``eval_<grid>.{npz,json,png}`` of one grid's results (schema above) and its npz arrays, each file
    replaced whole."""
    from arjax.plots import plot_grid
    name = results["grid"]
    tmp = os.path.join(out, f"eval_{name}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, os.path.join(out, f"eval_{name}.npz"))
    write_json_atomic(os.path.join(out, f"eval_{name}.json"), results)
    plot_grid(results, os.path.join(out, f"eval_{name}.png"))


GATHERED = "members.json"
# What a finished member folder holds once its checkpoints are gone; anything else keeps it a folder.
MEMBER_FILES = {"config.json", "metrics.jsonl", "curve.png", "train.log"}


def gather_members(sweep: str) -> list:
    """Fold the member folders of ``sweep`` (each a finished run of config.json, metrics.jsonl and perhaps
    curve.png and train.log) into one ``members.json`` beside them, {name: {"config": config.json's
    contents, "metrics": [rows], "log": train.log or ""}}, and remove them: results/ then holds one file
    per sweep, not several per member. The per-member curve.png is dropped (the sweep's learning curves
    draw the same rows). A folder holding anything else (checkpoints, an exported policy) is left as it
    is, since a run can be resumed or evaluated only from its folder. Returns the names gathered."""
    import shutil
    path = os.path.join(sweep, GATHERED)
    gathered = {}
    if os.path.isfile(path):
        with open(path) as f:
            gathered = json.load(f)
    names = []
    for name in sorted(os.listdir(sweep)):
        folder = os.path.join(sweep, name)
        if not os.path.isdir(folder):
            continue
        files = set(os.listdir(folder))
        if not {"config.json", "metrics.jsonl"} <= files or not files <= MEMBER_FILES:
            continue
        if name in gathered:
            raise EvaluationError(f"{path!r} already holds a member {name!r}; {folder!r} is another")
        with open(os.path.join(folder, "config.json")) as f:
            record = {"config": json.load(f), "metrics": read_metrics(os.path.join(folder, "metrics.jsonl"))}
        log = os.path.join(folder, "train.log")
        record["log"] = ""
        if os.path.isfile(log):
            with open(log) as f:
                record["log"] = f.read()
        gathered[name] = record
        names.append(name)
    if names:
        write_json_atomic(path, gathered)  # written before anything is removed: a kill loses nothing
        for name in names:
            shutil.rmtree(os.path.join(sweep, name))
    return names


def sweep_members(sweep: str) -> list:
    """[(folder, config, metrics rows)] of every member of ``sweep``: its member folders, and those that
    ``gather_members`` folded into members.json (named by the folder they came from)."""
    from arjax.config import Config
    members = []
    path = os.path.join(sweep, GATHERED)
    if os.path.isfile(path):
        with open(path) as f:
            for name, record in json.load(f).items():
                members.append((os.path.join(sweep, name), Config.from_dict(record["config"]["config"]),
                                record["metrics"]))
    for name in sorted(os.listdir(sweep)) if os.path.isdir(sweep) else []:
        folder = os.path.join(sweep, name)
        if os.path.isfile(os.path.join(folder, "config.json")) and os.path.isfile(os.path.join(folder, "metrics.jsonl")):
            members.append((folder, read_config(folder), read_metrics(os.path.join(folder, "metrics.jsonl"))))
    return sorted(members, key=lambda m: m[0])
