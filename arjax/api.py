"""The Python API: train a config, load its exported policy, evaluate runs. ``import arjax`` exposes these
(lazily: importing arjax imports no JAX, so the command lines can refuse bad input before it loads).

    import arjax
    run = arjax.train(arjax.PRESETS["fast"].replace(env="hopper", method="pr", alpha=0.1), out="runs/x")
    act = arjax.load_policy(run)            # obs (batch, obs_size) -> deterministic actions, jitted
    arjax.evaluate([run], grid="mass", out="results/x")
"""

from __future__ import annotations

import os
import sys
import types
from typing import Callable, List, NamedTuple, Optional, Sequence, Union

from arjax.config import Config, validate


class Run(NamedTuple):
    """A finished (or stopped) run folder and what it recorded."""
    folder: str
    config: Config
    metrics: List[dict]  # metrics.jsonl, one row per epoch

    @property
    def last(self) -> dict:
        return self.metrics[-1] if self.metrics else {}


class Policy(NamedTuple):
    """``act(obs) -> action``, jitted: the run's deterministic actor on observations it normalises itself
    with ``obs_stats`` (its running mean, variance and count), for a batch of shape (n, obs_size)."""
    act: Callable
    obs_stats: object
    config: Config
    epoch: int
    source: str  # the file it came from


def train(config: Config, out: Optional[str] = None, resume: bool = False,
          progress_fn: Optional[Callable[[int, dict], None]] = None, quiet: bool = False) -> Run:
    """Train ``config`` into ``out`` (default runs/<env>-<method>-a<alpha>-s<seed>) as ``python -m
    arjax.train`` does. ``progress_fn(env_steps, metrics)`` is called once per epoch with that epoch's
    metrics row (the keys of metrics.jsonl); ``quiet`` drops the progress lines. Returns the Run."""
    from arjax.run_io import read_metrics
    from arjax.runner import run
    config = validate(config)
    out = out or os.path.join("runs", f"{config.env}-{config.method}-a{config.alpha}-s{config.seed}")
    on_epoch = None if progress_fn is None else (lambda row: progress_fn(int(row["env_steps"]), row))
    run(config, out, resume=resume, progress=(lambda s: None) if quiet else print, on_epoch=on_epoch)
    return Run(folder=out, config=config, metrics=read_metrics(os.path.join(out, "metrics.jsonl")))


def _folder(run: Union[Run, str]) -> str:
    return run.folder if isinstance(run, Run) else str(run)


def load_run(folder: str) -> Run:
    """A Run from its folder (config.json and metrics.jsonl)."""
    from arjax.run_io import read_config, read_metrics
    path = os.path.join(folder, "metrics.jsonl")
    return Run(folder=folder, config=read_config(folder), metrics=read_metrics(path) if os.path.exists(path) else [])


def load_policy(run: Union[Run, str], which: str = "latest") -> Policy:
    """The run's exported policy (policy.npz, or policy_best.npz with ``which="best"``): only that small
    file is read, never the checkpoint. Raises arjax.export.ExportError if it is missing or damaged."""
    import jax

    from arjax import export
    from arjax.networks import networks_of
    from arjax.train import deterministic_policy
    name = {"latest": export.LATEST, "best": export.BEST}.get(which)
    if name is None:
        raise ValueError(f"which={which!r} must be 'latest' or 'best'")
    path = os.path.join(_folder(run), name)
    p = export.load_exported(path)
    c = p.config
    obs_size = int(p.obs_stats.mean.shape[-1])
    layers = p.actor["params"]
    action_size = int(layers[max(layers, key=lambda k: int(k.rsplit("_", 1)[-1]))]["kernel"].shape[-1])
    policy = deterministic_policy(networks_of(c, obs_size, action_size).policy_apply, c)
    params = (p.actor, p.obs_stats)
    # The params are an argument of the compiled function, not constants folded into it: the actions are
    # then the trainer's evaluation policy's bit for bit.
    jitted = jax.jit(lambda params, obs: policy(params, obs, None))
    act = lambda obs: jitted(params, obs)
    return Policy(act=act, obs_stats=p.obs_stats, config=c, epoch=int(p.meta["epoch"]), source=path)


def evaluate(runs: Sequence[Union[Run, str]], out: str, grid: str = "mass", episodes: Optional[int] = None,
             masses: Optional[Sequence[float]] = None, probs: Optional[Sequence[float]] = None, seed: int = 0,
             policy: str = "latest", quiet: bool = False) -> dict:
    """``python -m arjax.evaluate`` on run folders (or Runs): writes eval_<grid>.{json,npz,png} into ``out``
    and returns {grid: results}, the JSON's contents. ``grid="custom"`` takes ``masses`` and ``probs``."""
    from arjax.evaluate import evaluate_runs, grid_names
    return evaluate_runs([_folder(r) for r in runs], grid_names(grid), out, episodes, masses, probs, seed,
                         progress=(lambda s: None) if quiet else print, policy=policy)


def make_module_callable(module_name: str, function_name: str) -> None:
    """Make module ``module_name`` callable as this module's ``function_name``: ``arjax.train(config)`` and
    ``arjax.evaluate(runs, out)`` are the API's functions, while ``arjax.train`` stays the module that
    ``python -m arjax.train``, imports and monkeypatching find."""
    def call(self, *args, **kwargs):
        return globals()[function_name](*args, **kwargs)
    module = sys.modules[module_name]
    module.__class__ = type("CallableModule", (types.ModuleType,), {"__call__": call,
                                                                    "__doc__": module.__doc__})
