"""A fingerprint of named arrays that comes out the same for host NumPy arrays and for jax.Arrays sharded
over the devices of several processes, so that a checkpoint written by several processes verifies when
one process restores it, and the other way round.

Each array is read as n 32-bit words w_i in row-major order (4-byte dtypes reinterpreted, bool and 1- or
2-byte dtypes widened from their bits) and reduced to two sums mod 2**32:

    s1 = sum_i w_i * (0x9E3779B2 * i + 1)        s2 = sum_i (w_i ^ (w_i >> 15)) * (0x85EBCA6C * i + 0x27D4EB2F)

Sums mod 2**32 are exact in any order, so a sharded reduction equals the host's. Every multiplier is odd,
hence invertible mod 2**32: a change to any one word always changes s1, and two swapped words change it
unless their indices differ by a multiple of 2**31. The fingerprint is the sha256 of every array's name,
dtype, shape and sums.
"""

from __future__ import annotations

import hashlib

import numpy as np

A, B, B0 = 0x9E3779B2, 0x85EBCA6C, 0x27D4EB2F


def _host_words(x: np.ndarray) -> np.ndarray:
    x = np.ascontiguousarray(x)
    if x.dtype == np.bool_:
        return x.astype(np.uint32)
    if x.dtype.itemsize == 4:
        return x.view(np.uint32)
    if x.dtype.itemsize in (1, 2):
        return x.view(f"u{x.dtype.itemsize}").astype(np.uint32)
    raise TypeError(f"no fingerprint for {x.dtype} arrays: a train state holds 32-bit and smaller dtypes only")


CHUNK = 1 << 18  # words per step of the host sums: the multipliers and temporaries stay in cache


def _host_sums(x: np.ndarray) -> tuple:
    w = _host_words(x).reshape(-1)
    j = np.arange(min(CHUNK, w.size), dtype=np.uint32)
    m1, m2 = np.uint32(A) * j + np.uint32(1), np.uint32(B) * j + np.uint32(B0)
    s1 = s2 = 0
    for start in range(0, w.size, CHUNK):
        c = w[start:start + CHUNK]
        # the multipliers of words start + j: A * start + m1[j] and B * start + m2[j], all mod 2**32
        k1, k2 = np.uint32(A * start % 2**32), np.uint32(B * start % 2**32)
        s1 += int(np.dot(c, m1[:c.size] + k1))  # uint32 dot: wraps mod 2**32
        s2 += int(np.dot(c ^ (c >> np.uint32(15)), m2[:c.size] + k2))
    return s1 % 2**32, s2 % 2**32


def _device_words(x):
    import jax
    import jax.numpy as jnp
    if x.dtype == jnp.bool_:
        return x.astype(jnp.uint32)
    if x.dtype.itemsize == 4:
        return jax.lax.bitcast_convert_type(x, jnp.uint32)
    if x.dtype.itemsize in (1, 2):
        return jax.lax.bitcast_convert_type(x, jnp.dtype(f"u{x.dtype.itemsize}")).astype(jnp.uint32)
    raise TypeError(f"no fingerprint for {x.dtype} arrays: a train state holds 32-bit and smaller dtypes only")


def _device_sums_and_finite(arrays: dict):
    import jax.numpy as jnp
    sums, finite = {}, jnp.asarray(True)
    for name, x in arrays.items():
        w = _device_words(x)
        i = jnp.arange(x.size, dtype=jnp.uint32).reshape(x.shape)
        sums[name] = jnp.stack([jnp.sum(w * (jnp.uint32(A) * i + jnp.uint32(1)), dtype=jnp.uint32),
                                jnp.sum((w ^ (w >> jnp.uint32(15))) * (jnp.uint32(B) * i + jnp.uint32(B0)),
                                        dtype=jnp.uint32)])
        if jnp.issubdtype(x.dtype, jnp.floating):
            finite = finite & jnp.all(jnp.isfinite(x))
    return sums, finite


def _digest(arrays: dict, sums: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        x = arrays[name]
        h.update(f"{name}:{np.dtype(x.dtype).str}:{tuple(x.shape)}:{sums[name][0]}:{sums[name][1]}".encode())
    return h.hexdigest()


def fingerprint_and_finite(arrays: dict) -> tuple:
    """(fingerprint, whether every floating array is finite) of ``arrays`` (name -> array). Host arrays are
    read on the host; where any is a jax.Array, all are reduced on their devices in one compiled call whose
    few outputs are replicated, so every process of a multi-process run can read them."""
    import jax
    if not any(isinstance(x, jax.Array) for x in arrays.values()):
        host = {k: np.asarray(x) for k, x in arrays.items()}
        finite = all(np.all(np.isfinite(x)) for x in host.values() if np.issubdtype(x.dtype, np.floating))
        return _digest(host, {k: _host_sums(x) for k, x in host.items()}), bool(finite)
    from jax.sharding import NamedSharding, PartitionSpec
    meshes = [x.sharding.mesh for x in arrays.values() if isinstance(getattr(x, "sharding", None), NamedSharding)]
    out = None if not meshes else NamedSharding(meshes[0], PartitionSpec())
    sums, finite = jax.jit(_device_sums_and_finite, out_shardings=out)(arrays)
    sums = {k: tuple(int(s) for s in np.asarray(v)) for k, v in sums.items()}
    return _digest(arrays, sums), bool(np.asarray(finite))
