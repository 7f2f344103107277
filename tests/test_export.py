"""The exported policy (arjax.export): a bit-exact round trip, refusal of a cut or altered file, the run's
policy.npz equal to its checkpoint's actor, policy_best.npz holding the best evaluation, and arjax.evaluate
on a folder that holds only the export giving the full run folder's returns."""

import json
import os
import shutil

import jax
import numpy as np
import pytest

from arjax import checkpoint, export
from arjax.run_io import read_metrics
from arjax.runner import run
from arjax.train import make_trainer
from tiny_runner import TINY


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("export") / "run")
    run(TINY, folder, progress=lambda s: None)
    return folder


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb) and len(la) > 0
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_round_trip_is_bit_exact_and_damage_is_refused(tmp_path):
    trainer = make_trainer(TINY)
    ts = jax.device_get(jax.jit(trainer.init)(jax.random.PRNGKey(3)))
    path = str(tmp_path / "p.npz")
    export.export_policy(path, ts.actor, ts.obs_stats, TINY, 7, 12.5, adversary=ts.adversary)
    got = export.load_exported(path)
    _leaves_equal(got.actor, ts.actor)
    _leaves_equal(got.adversary, ts.adversary)
    _leaves_equal(got.obs_stats, ts.obs_stats)
    export.export_policy(str(tmp_path / "ddpg.npz"), ts.actor, ts.obs_stats, TINY, 7)
    assert export.load_exported(str(tmp_path / "ddpg.npz")).adversary is None
    assert got.config == TINY and got.meta["epoch"] == 7 and got.meta["eval_return"] == 12.5
    data = open(path, "rb").read()
    open(tmp_path / "cut.npz", "wb").write(data[: len(data) // 2])
    flipped = bytearray(data)
    i = data.index(np.asarray(ts.actor["params"]["Dense_0"]["kernel"]).tobytes()[:16])  # inside an array
    flipped[i] ^= 0xFF
    open(tmp_path / "flip.npz", "wb").write(bytes(flipped))
    for bad in ("cut.npz", "flip.npz", "missing.npz"):
        with pytest.raises(export.ExportError, match=bad):
            export.load_exported(str(tmp_path / bad))


def test_the_run_exports_its_checkpoints_policy_and_its_best_evaluation(trained):
    latest = export.load_exported(os.path.join(trained, export.LATEST))
    trainer = make_trainer(TINY)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(TINY.seed))
    state, epoch, _ = checkpoint.restore(os.path.join(trained, "checkpoints"), abstract, TINY.digest())
    assert latest.meta["epoch"] == epoch == TINY.epochs
    _leaves_equal(latest.actor, state.actor)
    _leaves_equal(latest.adversary, state.adversary)
    _leaves_equal(latest.obs_stats, state.obs_stats)
    # The exported policy acts as the trainer's deterministic policy does, bit for bit.
    from arjax.grid import make_policy
    policy = jax.jit(make_policy(trainer.env, TINY))
    obs = np.random.default_rng(0).normal(size=(5, trainer.env.obs_size)).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(policy((latest.actor, latest.obs_stats), obs, None)),
                                  np.asarray(policy((state.actor, state.obs_stats), obs, None)))
    best = export.load_exported(os.path.join(trained, export.BEST))
    evals = {r["epoch"]: r["eval/return"] for r in read_metrics(os.path.join(trained, "metrics.jsonl"))}
    top = max(evals.values())
    assert best.meta["eval_return"] == top and evals[best.meta["epoch"]] == top
    assert min(e for e, v in evals.items() if v == top) == best.meta["epoch"]  # the first epoch that reached it
    assert os.path.getsize(os.path.join(trained, export.LATEST)) < 64 * 1024


def test_evaluate_on_a_folder_with_only_the_export_equals_the_run_folder(trained, tmp_path, capsys):
    from arjax.evaluate import main
    alone = tmp_path / "exported-only"
    alone.mkdir()
    shutil.copy(os.path.join(trained, export.LATEST), alone / export.LATEST)
    restored = tmp_path / "checkpoint-only"  # the same run without its exports: evaluate restores the checkpoint
    shutil.copytree(trained, restored)
    for name in (export.LATEST, export.BEST):
        os.remove(restored / name)
    flags = ["--grid", "custom", "--masses", "0.5,2", "--noise-probs", "0", "--episodes", "2"]
    assert main([str(restored), "--out", str(tmp_path / "full")] + flags) == 0
    assert f"epoch {TINY.epochs} (checkpoint)" in capsys.readouterr().out
    assert main([str(alone), "--out", str(tmp_path / "alone")] + flags) == 0
    assert f"epoch {TINY.epochs} ({export.LATEST})" in capsys.readouterr().out
    full = json.loads((tmp_path / "full" / "eval_custom.json").read_text())
    only = json.loads((tmp_path / "alone" / "eval_custom.json").read_text())
    assert list(full["methods"].values())[0]["seeds"] == list(only["methods"].values())[0]["seeds"] == [TINY.seed]
    a = np.load(tmp_path / "full" / "eval_custom.npz")
    b = np.load(tmp_path / "alone" / "eval_custom.npz")
    ka = [k for k in a.files if k.startswith("returns")]
    assert ka and all(np.array_equal(a[k], b[k]) for k in ka)
    assert main([trained, "--out", str(tmp_path / "best"), "--policy", "best"] + flags) == 0
    assert f"({export.BEST})" in capsys.readouterr().out
