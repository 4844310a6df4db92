"""The clustered bootstrap and Holm's correction on data whose answer is known."""

import numpy as np
import pytest

from experiments.study_statistics import break_even_cost, clustered_bootstrap, compared, holm, resamples_for


def test_a_clear_difference_is_found_and_its_interval_covers_the_mean():
    rng = np.random.default_rng(1)
    d = 0.01 + 0.002 * rng.standard_normal((10, 30))
    r = clustered_bootstrap(d)
    assert r["ci95"][0] < r["mean"] < r["ci95"][1] and r["ci95"][0] > 0
    assert r["p"] < 0.001 and r["effect_dz"] > 3


def test_no_difference_gives_a_large_p_and_an_interval_across_zero():
    rng = np.random.default_rng(2)
    d = rng.standard_normal((10, 30))
    r = clustered_bootstrap(d - d.mean())
    assert r["ci95"][0] < 0 < r["ci95"][1] and r["p"] > 0.5


def test_the_interval_and_the_p_value_agree():
    rng = np.random.default_rng(3)
    for shift in np.linspace(0, 0.6, 13):
        r = clustered_bootstrap(shift + rng.standard_normal((10, 20)), resamples=2000)
        excludes = r["ci95"][0] > 0 or r["ci95"][1] < 0
        if abs(r["p"] - 0.05) > 0.01:  # away from the boundary the two verdicts are one
            assert excludes == (r["p"] < 0.05), (shift, r)


def test_seed_clusters_widen_the_interval():
    """A shared offset per seed: resampling targets alone would be too narrow."""
    rng = np.random.default_rng(4)
    d = rng.standard_normal((10, 1)) + 0.1 * rng.standard_normal((10, 40))
    clustered = clustered_bootstrap(d)
    width = clustered["ci95"][1] - clustered["ci95"][0]
    naive = 2 * 1.96 * d.std(ddof=1) / np.sqrt(d.size)
    assert width > 3 * naive


def test_zero_width_only_for_identical_differences():
    r = clustered_bootstrap(np.full((5, 4), 0.02))
    assert r["ci95"] == [pytest.approx(0.02), pytest.approx(0.02)]
    r = clustered_bootstrap(np.arange(20.0).reshape(5, 4))
    assert r["ci95"][1] - r["ci95"][0] > 0


def test_holm_matches_its_definition():
    p = [0.01, 0.04, 0.03, 0.5]
    np.testing.assert_allclose(holm(p), [0.04, 0.09, 0.09, 0.5])
    assert holm([0.2]).tolist() == [0.2]


def test_non_finite_differences_are_refused():
    with pytest.raises(ValueError, match="non-finite"):
        clustered_bootstrap([[0.1, np.nan]])


def test_the_break_even_cost_is_where_the_gradient_error_reaches_the_evolutionary_one():
    """Gradient error 1 + log2(cost) / 2 (1.5 at cost 2 ... 3 at cost 16), evolutionary 2.5:
    they meet at log2(cost) = 3, cost 8; noise-free data give a point interval."""
    costs = [2, 4, 8, 16]
    g = np.stack([np.full((5, 6), 1 + np.log2(c) / 2) for c in costs])
    r = break_even_cost(costs, {"adam": g}, {"ga": np.full((5, 6), 2.5)}, resamples=50)
    assert r["break_even"] == pytest.approx(8) and r["ci95"] == [pytest.approx(8), pytest.approx(8)]
    always = break_even_cost(costs, {"adam": g}, {"ga": np.full((5, 6), 9.0)}, resamples=20)
    never = break_even_cost(costs, {"adam": g}, {"ga": np.full((5, 6), 0.5)}, resamples=20)
    assert always["break_even"] == np.inf and never["break_even"] == 0.0


def test_a_large_table_resamples_enough_for_holm_to_reach_its_clear_effects():
    rng = np.random.default_rng(3)
    clear = [({"cell": k}, 1.0 + 0.1 * rng.standard_normal((3, 4))) for k in range(160)]
    rows = compared(clear, seed=0)
    assert resamples_for(160) == 32000 and all(r["resamples"] == 32000 for r in rows)
    assert all(r["p_holm"] < 0.01 for r in rows)  # at 4000 resamples the best reachable was 160 * 2 / 4001 = 0.08
    assert resamples_for(3) == 4000
