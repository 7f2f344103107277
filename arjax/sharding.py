"""Scale-out over several devices with JAX's own sharding (a ``Mesh`` and ``NamedSharding``s).

One agent (``train_state_shardings``): the envs and the replay buffer are split over the devices along
their leading axis; params, optimiser states, the normaliser and the keys are replicated. The epoch is
the same program as on one device: XLA's partitioner places each env's physics on the device that holds
it and inserts the collectives (the gather of a sampled batch, the all-reduce of the gradients), so the
result equals the one-device run up to the order of float additions.

Under JAX's multi-controller runtime (--distributed) a single run's mesh spans the devices of every
process: each process runs the same programs on its own shards, checkpoints are written by orbax from
the sharded arrays, and process 0 alone writes metrics, figures, JSON and exported policies.

A population (``population_shardings``): every member lives whole on one device; members are split
over the devices along the leading member axis and no collective is needed.
"""

from __future__ import annotations

from typing import Optional

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "devices"


def make_mesh(n_devices: Optional[int] = None) -> Optional[Mesh]:
    """A 1-D mesh over the first ``n_devices`` of this process's devices (default all), or over every
    process's devices under several processes; None when only one would be used."""
    if jax.process_count() > 1:
        return Mesh(np.asarray(jax.devices()), (AXIS,))
    devices = jax.local_devices()[: n_devices or len(jax.local_devices())]
    return Mesh(np.asarray(devices), (AXIS,)) if len(devices) > 1 else None


def writes_files() -> bool:
    """Whether this process writes a run's files: process 0 of several, or the only one."""
    return jax.process_index() == 0


def any_process(flag: bool) -> bool:
    """``flag`` or'ed over every process (each must call it), so that all of them take the same branch:
    a SIGTERM that reaches one process stops every process after the same epoch."""
    if jax.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils
    return bool(np.any(multihost_utils.process_allgather(np.asarray(flag, np.int32))))


def train_state_shardings(ts, mesh: Mesh):
    """Shardings for a TrainState: env state, OU state and replay rows split, the rest replicated."""
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    whole = NamedSharding(mesh, PartitionSpec())
    shardings = jax.tree.map(lambda _: whole, ts)
    return shardings._replace(
        env=jax.tree.map(lambda _: split, ts.env),
        ou=split,
        buffer=shardings.buffer._replace(data=jax.tree.map(lambda _: split, ts.buffer.data)))


def population_shardings(population, mesh: Mesh):
    """Every leaf of a stacked population split along its leading (member) axis."""
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    return jax.tree.map(lambda _: split, population)
