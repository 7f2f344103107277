"""Statistics over seeds, in the style of rliable (Agarwal et al. 2021, "Deep RL at the Edge of the
Statistical Precipice"): point estimates with stratified bootstrap intervals, and the probability of
improvement. NumPy only.

Scores are arrays of shape (runs, tasks): one row per seed, one column per task (a domain, or a point of
a robustness grid). *Stratified* resampling draws the runs of each task with replacement, independently
per task, so every task keeps its share of the aggregate.

- ``mean`` and ``iqm`` (interquartile mean: the mean of the middle 50% of all run x task scores, robust to
  a seed that failed or one that got lucky) aggregate a score matrix.
- ``interval(scores, statistic)`` is the statistic and its percentile bootstrap interval.
- ``probability_of_improvement(x, y)`` is P(X > Y) + P(X = Y) / 2 for a run of x against a run of y on
  the same task, averaged over tasks (the Mann-Whitney U statistic over n m); ``poi_interval`` resamples
  both sides, stratified.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np


class Estimate(NamedTuple):
    value: float
    lo: float
    hi: float


def _matrix(scores) -> np.ndarray:
    x = np.asarray(scores, np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"scores must be (runs, tasks) with at least one of each, got shape {x.shape}")
    return x


def mean(scores) -> float:
    return float(_matrix(scores).mean())


def iqm(scores) -> float:
    """Interquartile mean of all run x task scores: the mean after cutting floor(n / 4) scores from each
    end, as rliable computes it (scipy.stats.trim_mean with 0.25)."""
    return float(_iqm_of_rows(_matrix(scores).reshape(1, -1))[0])


def _iqm_of_rows(flat: np.ndarray) -> np.ndarray:
    """The interquartile mean of each row of ``flat``."""
    cut = int(0.25 * flat.shape[1])
    return np.sort(flat, axis=1)[:, cut:flat.shape[1] - cut].mean(axis=1)


def _stratified_indices(rng, runs: int, tasks: int, reps: int) -> np.ndarray:
    """(reps, runs, tasks) row indices: each task's runs drawn with replacement, independently."""
    return rng.integers(0, runs, size=(reps, runs, tasks))


def interval(scores, statistic: Callable = iqm, reps: int = 2000, level: float = 0.95, seed: int = 0) -> Estimate:
    """``statistic(scores)`` and its stratified percentile bootstrap interval at ``level``."""
    x = _matrix(scores)
    runs, tasks = x.shape
    idx = _stratified_indices(np.random.default_rng(seed), runs, tasks, reps)
    samples = x[idx, np.arange(tasks)]  # (reps, runs, tasks): draw r is x[idx[r], cols]
    values = _statistic_per_draw(samples, statistic)
    lo, hi = np.percentile(values, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return Estimate(statistic(x), float(lo), float(hi))


def _statistic_per_draw(samples: np.ndarray, statistic: Callable) -> np.ndarray:
    """``statistic`` of each draw of ``samples`` (reps, runs, tasks); the IQM and the mean as one array
    operation (a Python loop over 2000 draws made the grids' statistics take seconds), others draw by draw."""
    flat = samples.reshape(samples.shape[0], -1)
    if statistic is iqm:
        return _iqm_of_rows(flat)
    if statistic is mean:
        return flat.mean(axis=1)
    return np.array([statistic(draw) for draw in samples])


def probability_of_improvement(x, y) -> float:
    """P(a run of x beats a run of y on the same task), ties counted half, averaged over tasks."""
    a, b = _matrix(x), _matrix(y)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"x and y must score the same tasks: {a.shape[1]} against {b.shape[1]}")
    return float(_improvement_per_draw(a[None], b[None])[0])


def _improvement_per_draw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``probability_of_improvement`` of each draw: a (draws, runs of x, tasks) against b (draws, runs of y, tasks)."""
    sa, sb = a[:, :, None, :], b[:, None, :, :]
    greater, ties = (sa > sb).mean(axis=(1, 2)), (sa == sb).mean(axis=(1, 2))
    return (greater + 0.5 * ties).mean(axis=1)


def poi_interval(x, y, reps: int = 2000, level: float = 0.95, seed: int = 0) -> Estimate:
    """``probability_of_improvement(x, y)`` with both sides' runs resampled per task."""
    a, b = _matrix(x), _matrix(y)
    rng = np.random.default_rng(seed)
    ia = _stratified_indices(rng, a.shape[0], a.shape[1], reps)
    ib = _stratified_indices(rng, b.shape[0], b.shape[1], reps)
    cols = np.arange(a.shape[1])
    values = _improvement_per_draw(a[ia, cols], b[ib, cols])
    lo, hi = np.percentile(values, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return Estimate(probability_of_improvement(a, b), float(lo), float(hi))


def bootstrap_ci(per_seed: np.ndarray, key: int = 0, resamples: int = 2000, level: float = 0.95):
    """Mean over the leading (seed) axis and its percentile bootstrap interval."""
    rng = np.random.default_rng(key)
    n = per_seed.shape[0]
    idx = rng.integers(0, n, size=(resamples, n))
    means = per_seed[idx].mean(axis=1)
    lo, hi = np.percentile(means, [100 * (1 - level) / 2, 100 * (1 + level) / 2], axis=0)
    return per_seed.mean(axis=0), lo, hi


def ratio_interval(numerator, denominator, reps: int = 2000, level: float = 0.95, seed: int = 0) -> Estimate:
    """mean(numerator) / mean(denominator) over runs, with a percentile bootstrap interval that resamples
    the runs in pairs (a run's two values stay together: they come from one policy). NaN where the
    denominator's mean is not positive, or where a resample's is not (the ratio then says nothing)."""
    x, y = np.asarray(numerator, np.float64), np.asarray(denominator, np.float64)
    if x.shape != y.shape or x.ndim != 1 or x.size < 1:
        raise ValueError(f"numerator and denominator must be one value per run each, got {x.shape} and {y.shape}")
    if y.mean() <= 0:
        return Estimate(float("nan"), float("nan"), float("nan"))
    idx = np.random.default_rng(seed).integers(0, x.size, size=(reps, x.size))
    num, den = x[idx].mean(axis=1), y[idx].mean(axis=1)
    if (den <= 0).any():
        return Estimate(float(x.mean() / y.mean()), float("nan"), float("nan"))
    lo, hi = np.percentile(num / den, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return Estimate(float(x.mean() / y.mean()), float(lo), float(hi))
