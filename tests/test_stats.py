"""arjax.stats against independent references: scipy's trimmed mean, brute-force pair counts, and a
bootstrap written out with loops over tasks and draws."""

import numpy as np
import pytest
import scipy.stats

from arjax import stats

RNG = np.random.default_rng(0)


@pytest.mark.parametrize("shape", [(5, 1), (5, 21), (3, 7), (10, 2), (1, 1), (7,)])
def test_iqm_is_scipys_quarter_trimmed_mean(shape):
    x = RNG.normal(size=shape) * 100 + RNG.integers(0, 3, size=shape)
    assert stats.iqm(x) == pytest.approx(scipy.stats.trim_mean(np.ravel(x), 0.25), rel=1e-12)
    assert stats.mean(x) == pytest.approx(np.mean(x), rel=1e-12)


def test_iqm_ignores_one_failed_seed():
    x = np.array([3000.0, 3100.0, 2900.0, 3050.0, 12.0])[:, None]
    assert stats.iqm(x) == pytest.approx(np.mean([2900.0, 3000.0, 3050.0]))


def test_probability_of_improvement_counts_pairs():
    x = RNG.integers(0, 5, size=(5, 4)).astype(float)  # small integers: ties happen
    y = RNG.integers(0, 5, size=(3, 4)).astype(float)
    per_task = []
    for t in range(4):
        wins = sum(1.0 if a > b else 0.5 if a == b else 0.0 for a in x[:, t] for b in y[:, t])
        per_task.append(wins / (5 * 3))
    assert stats.probability_of_improvement(x, y) == pytest.approx(np.mean(per_task), abs=1e-12)
    assert stats.probability_of_improvement(x, x) == pytest.approx(0.5)
    assert stats.probability_of_improvement(x + 10, y) == 1.0
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement(x, y[:, :3])


def _loop_bootstrap(x, statistic, reps, seed):
    """The stratified bootstrap written out: per draw, per task, the runs drawn with replacement."""
    rng = np.random.default_rng(seed)
    runs, tasks = x.shape
    draws = rng.integers(0, runs, size=(reps, runs, tasks))
    values = []
    for r in range(reps):
        sample = np.empty_like(x)
        for t in range(tasks):
            for i in range(runs):
                sample[i, t] = x[draws[r, i, t], t]
        values.append(statistic(sample))
    return np.percentile(values, [2.5, 97.5])


@pytest.mark.parametrize("statistic", [stats.iqm, stats.mean])
def test_interval_is_the_stratified_percentile_bootstrap(statistic):
    x = RNG.normal(size=(5, 3)) + np.arange(3) * 10
    est = stats.interval(x, statistic, reps=300, seed=4)
    lo, hi = _loop_bootstrap(x, statistic, 300, 4)
    assert (est.lo, est.hi) == (pytest.approx(lo, rel=1e-12), pytest.approx(hi, rel=1e-12))
    assert est.value == statistic(x) and est.lo <= est.value <= est.hi
    assert stats.interval(x, statistic, reps=300, seed=4) == est  # reproducible from the seed


def test_interval_covers_the_true_mean_at_about_its_level():
    hits = 0
    for k in range(200):
        sample = np.random.default_rng(k).normal(size=(30, 1))
        est = stats.interval(sample, stats.mean, reps=400, seed=k)
        hits += est.lo <= 0.0 <= est.hi
    assert 0.88 <= hits / 200 <= 0.99  # percentile intervals run a little narrow at n = 30


def test_poi_interval_resamples_both_sides():
    x, y = RNG.normal(1.0, 1.0, size=(5, 3)), RNG.normal(0.0, 1.0, size=(5, 3))
    est = stats.poi_interval(x, y, reps=400, seed=1)
    assert est.value == stats.probability_of_improvement(x, y)
    # The draws written out: per task, each side's runs with replacement, x's indices drawn first from one
    # generator; small integers, so that ties count too.
    a, b = RNG.integers(0, 3, size=(4, 5)).astype(float), RNG.integers(0, 3, size=(2, 5)).astype(float)
    rng = np.random.default_rng(3)
    ia, ib = rng.integers(0, 4, size=(300, 4, 5)), rng.integers(0, 2, size=(300, 2, 5))
    pick = lambda m, i: np.array([[m[i[k, t], t] for t in range(m.shape[1])] for k in range(m.shape[0])])
    values = [stats.probability_of_improvement(pick(a, ia[r]), pick(b, ib[r])) for r in range(300)]
    drawn = stats.poi_interval(a, b, reps=300, seed=3)
    lo, hi = np.percentile(values, [2.5, 97.5])
    assert (drawn.lo, drawn.hi) == (pytest.approx(lo, abs=1e-12), pytest.approx(hi, abs=1e-12)) and lo < hi
    assert 0.0 <= est.lo <= est.value <= est.hi <= 1.0 and est.hi - est.lo > 0.05
    with pytest.raises(ValueError, match="runs, tasks"):
        stats.iqm(np.zeros((2, 2, 2)))


def test_point_estimates_and_improvement_equal_rliables():
    """rliable itself (Agarwal et al.'s package) as the reference: IQM, mean and the probability of
    improvement agree to float precision, ties included."""
    from rliable import metrics
    for shape in [(5, 21), (3, 7), (10, 1)]:
        x = RNG.normal(size=shape) * 100
        y = RNG.normal(size=shape) * 100 + 20
        assert stats.iqm(x) == pytest.approx(metrics.aggregate_iqm(x), rel=1e-12)
        assert stats.mean(x) == pytest.approx(metrics.aggregate_mean(x), rel=1e-12)
        assert stats.probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))
    ties = RNG.integers(0, 4, size=(5, 6)).astype(float), RNG.integers(0, 4, size=(5, 6)).astype(float)
    assert stats.probability_of_improvement(*ties) == pytest.approx(metrics.probability_of_improvement(*ties))


def test_interval_matches_rliables_stratified_bootstrap():
    """rliable's stratified percentile bootstrap (arch's StratifiedBootstrap) draws other random numbers, so
    the two 95% intervals agree only up to the Monte Carlo error of their ends: with 5000 draws each, well
    under a tenth of the interval's width."""
    from rliable import library, metrics
    x = RNG.normal(size=(5, 21)) * 100 + np.linspace(0, 300, 21)
    ours = stats.interval(x, stats.iqm, reps=5000)
    _, cis = library.get_interval_estimates({"m": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=5000)
    lo, hi = cis["m"][:, 0]
    width = hi - lo
    assert ours.lo == pytest.approx(lo, abs=0.1 * width) and ours.hi == pytest.approx(hi, abs=0.1 * width)


def test_ratio_interval_matches_the_exact_bootstrap_of_three_runs():
    """With 3 runs there are 27 equally likely paired resamples: their ratio-of-means percentiles are the
    interval a long bootstrap converges to."""
    import itertools
    x, y = np.array([900.0, 1500.0, 2400.0]), np.array([1000.0, 2500.0, 3000.0])
    ratios = np.array([x[list(i)].mean() / y[list(i)].mean() for i in itertools.product(range(3), repeat=3)])
    est = stats.ratio_interval(x, y, reps=200_000)
    assert est.value == pytest.approx(x.sum() / y.sum(), rel=1e-12)
    # percentiles of a discrete distribution: the long bootstrap lands on (or beside) the exact atoms
    for got, q in ((est.lo, 2.5), (est.hi, 97.5)):
        exact = np.percentile(ratios, q, method="inverted_cdf")
        assert abs(got - exact) <= 0.02 * exact, (got, exact)
    assert est.lo < est.value < est.hi
    # Paired: a policy that keeps a fixed share of its nominal return has that share as a point interval,
    # however much the runs differ; unpaired resampling would spread it.
    same = stats.ratio_interval(0.7 * y, y)
    assert same.value == pytest.approx(0.7) and same.lo == pytest.approx(0.7) and same.hi == pytest.approx(0.7)


def test_ratio_interval_says_nothing_for_a_return_that_is_not_positive():
    assert all(np.isnan(stats.ratio_interval([1.0, 2.0], [-1.0, 0.5])))
    value, lo, hi = stats.ratio_interval([1.0, 2.0, 3.0], [-50.0, 60.0, 60.0])  # some resamples' mean < 0
    assert value == pytest.approx(6.0 / 70.0) and np.isnan(lo) and np.isnan(hi)
    with pytest.raises(ValueError, match="one value per run"):
        stats.ratio_interval([1.0, 2.0], [1.0])
