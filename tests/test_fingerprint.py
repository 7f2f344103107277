"""arjax.fingerprint against a pure-Python reference of its formula, host against device, and what it tells
apart. (Sharded over devices of two processes against one process: tests/test_distributed.py.)"""

import hashlib

import jax.numpy as jnp
import numpy as np
import pytest

from arjax import fingerprint
from arjax.fingerprint import fingerprint_and_finite

M = 2 ** 32


def reference_sums(x: np.ndarray) -> tuple:
    """The module docstring's sums, one Python int at a time."""
    raw = np.ascontiguousarray(x).tobytes()
    size = np.dtype(x.dtype).itemsize
    words = [int.from_bytes(raw[i:i + size], "little") for i in range(0, len(raw), size)]
    s1 = sum(w * ((0x9E3779B2 * i + 1) % M) for i, w in enumerate(words)) % M
    s2 = sum((w ^ (w >> 15)) * ((0x85EBCA6C * i + 0x27D4EB2F) % M) for i, w in enumerate(words)) % M
    return s1, s2


def reference(arrays: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        x = np.asarray(arrays[name])
        s1, s2 = reference_sums(x)
        h.update(f"{name}:{x.dtype.str}:{tuple(x.shape)}:{s1}:{s2}".encode())
    return h.hexdigest()


def arrays(seed=0) -> dict:
    r = np.random.default_rng(seed)
    return {"f": r.normal(size=(7, 3)).astype(np.float32), "i": r.integers(-2**31, 2**31 - 1, 5).astype(np.int32),
            "u": r.integers(0, 2**32 - 1, (2, 2), dtype=np.uint32), "b": r.random(9) > 0.5,
            "u8": r.integers(0, 255, 6).astype(np.uint8), "i16": r.integers(-300, 300, 4).astype(np.int16),
            "scalar": np.float32(-2.5), "empty": np.zeros((0, 3), np.float32)}


@pytest.mark.parametrize("chunk", [4, None])  # 4: the arrays span several steps of the host sums
def test_host_and_device_match_the_reference(chunk, monkeypatch):
    if chunk:
        monkeypatch.setattr(fingerprint, "CHUNK", chunk)
    host = arrays()
    want = reference(host)
    assert fingerprint_and_finite(host) == (want, True)
    assert fingerprint_and_finite({k: jnp.asarray(v) for k, v in host.items()}) == (want, True)


def test_any_one_changed_word_swapped_pair_name_dtype_or_shape_changes_it():
    base = arrays(1)
    seen = {fingerprint_and_finite(base)[0]}
    f = base["f"].reshape(-1)
    for i in range(f.size):
        changed = dict(base, f=f.copy())
        changed["f"].view(np.uint32)[i] ^= np.uint32(1 << (i % 32))  # one bit of one word
        seen.add(fingerprint_and_finite({**changed, "f": changed["f"].reshape(7, 3)})[0])
    swapped = dict(base, i=base["i"][[1, 0, 2, 3, 4]])
    assert swapped["i"][0] != swapped["i"][1]
    seen.add(fingerprint_and_finite(swapped)[0])
    seen.add(fingerprint_and_finite({**{k: v for k, v in base.items() if k != "u"}, "v": base["u"]})[0])
    seen.add(fingerprint_and_finite(dict(base, u=base["u"].view(np.int32)))[0])
    seen.add(fingerprint_and_finite(dict(base, f=base["f"].reshape(3, 7)))[0])
    assert len(seen) == 1 + f.size + 4


def test_finite_flag_covers_floating_arrays_only():
    bad = dict(arrays(), f=np.array([1.0, np.inf], np.float32))
    assert fingerprint_and_finite(bad)[1] is False
    assert fingerprint_and_finite({k: jnp.asarray(v) for k, v in bad.items()})[1] is False
    assert fingerprint_and_finite(dict(arrays(), i=np.array([2**31 - 1], np.int32)))[1] is True


def test_8_byte_dtypes_are_refused_in_one_line():
    with pytest.raises(TypeError, match="no fingerprint for float64"):
        fingerprint_and_finite({"x": np.zeros(2)})
    with pytest.raises(TypeError, match="no fingerprint for complex64"):
        fingerprint_and_finite({"x": jnp.zeros(2, jnp.complex64)})
