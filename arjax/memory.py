"""Device memory: what a train state needs, what the device has, and the check that refuses a config
before anything is allocated. A single run and a sweep's chunk planning use the same estimate.

The estimate is the TrainState's own bytes (from ``jax.eval_shape``, nothing allocated) plus the epoch's
largest transient: the env step makes a new batch of physics states beside the old one, so the env state
counts ``ENV_STATE_COPIES`` times. What XLA adds on top (activations of one update, its scratch) is small
beside a replay buffer of millions of rows, so a config that passes may still fail near the edge, and one
that is refused could not have run.
"""

from __future__ import annotations

from typing import Dict, Optional

import numpy as np

# The share of a device's memory a sweep plans its chunks on by default: the rest is left to XLA's own scratch.
MEMORY_FRACTION = 0.6
ENV_STATE_COPIES = 3  # the running state, the stepped one, and the restart select's output
# The flag that lowers each TrainState term the most.
LOWERED_BY = {"buffer": "--replay-capacity", "env": "--num-envs", "actor": "--hidden", "critic": "--hidden",
              "critic_opt": "--hidden", "critic_target": "--hidden"}


def tree_bytes(tree) -> int:
    import jax
    return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree))


def state_terms(abstract_state) -> Dict[str, int]:
    """Bytes per TrainState field of an abstract (eval_shape) state; the env counted with its transients."""
    terms = {name: tree_bytes(getattr(abstract_state, name)) for name in abstract_state._fields}
    terms["env"] *= ENV_STATE_COPIES
    return terms


def device_memory_budget(fraction: float) -> Optional[int]:
    """``fraction`` of the first device's memory limit (a GPU's), or of the host's available memory on a CPU;
    None where neither is known."""
    import jax
    stats = jax.local_devices()[0].memory_stats() or {}
    limit = stats.get("bytes_limit")
    if limit is None:
        try:
            import psutil
            limit = psutil.virtual_memory().available
        except ImportError:
            return None
    return int(limit * fraction)


def gib(n: int) -> str:
    return f"{n / 2**30:.1f} GiB"


def check_fits(terms: Dict[str, int], budget: Optional[int], what: str = "this run") -> None:
    """Raise ``ValueError`` in one line, naming the largest term and the flag that lowers it, when the
    estimate exceeds ``budget``."""
    total = sum(terms.values())
    if budget is None or total <= budget:
        return
    largest = max(terms, key=terms.get)
    flag = LOWERED_BY.get(largest)
    raise ValueError(f"{what} needs about {gib(total)} of device memory and {gib(budget)} is available; the largest "
                     f"part is {largest} ({gib(terms[largest])})" + (f", which {flag} lowers" if flag else ""))
