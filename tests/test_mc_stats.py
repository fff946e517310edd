"""Streamed Monte-Carlo statistics (`mc/stats.py`) on numbers worked out by hand: histogram
bins with their under- and overflow, quantiles read off them, moments of no samples. Fast,
for the mutation run (issue 15)."""

import numpy as np

from jaxsoft.mc.stats import Moments, Tree, bin_counts, quantiles_from_histogram

X = np.array([-5.0, -0.1, 0.0, 0.24, 0.25, 0.99, 1.0, 7.0]).reshape(8, 1, 1)
LO, HI = np.zeros((1, 1)), np.ones((1, 1))


def test_bins_hold_their_half_open_ranges_and_the_outliers():
    counts = bin_counts(X, LO, HI, 4)  # [0, .25), [.25, .5), [.5, .75), [.75, 1), under, over
    np.testing.assert_array_equal(counts[0, 0], [2, 2, 1, 0, 1, 2])
    assert counts.dtype == np.int64


def test_quantiles_interpolate_inside_the_bin_holding_the_rank():
    counts = bin_counts(X, LO, HI, 4)  # edges -5 (the min), 0, .25, .5, .75, 1, 7 (the max)
    levels = (0.0, 0.1, 0.5, 0.7, 1.0)
    estimate = quantiles_from_histogram(counts, LO, HI, X.min(axis=0), X.max(axis=0), levels)
    # rank q n = 0, 0.8, 4, 5.6, 8 of 8: 0.8 is 0.4 of the way through the underflow bin's 2 samples,
    # 5.6 is 0.6 through the bin [.75, 1) after 5 samples below it.
    np.testing.assert_allclose(estimate[:, 0, 0], [-5.0, -3.0, 0.25, 0.9, 7.0], rtol=1e-12)


def test_moments_of_no_samples_are_zero_not_nan():
    empty = Moments.of(np.zeros((0, 2, 3)))
    assert empty.n == 0
    np.testing.assert_array_equal(empty.mean, np.zeros((2, 3)))
    np.testing.assert_array_equal(empty.m2, np.zeros((2, 3)))
    full = Moments.of(np.arange(6.0).reshape(3, 2, 1))
    np.testing.assert_array_equal(full.mean[:, 0], [2.0, 3.0])
    np.testing.assert_array_equal(full.m2[:, 0], [8.0, 8.0])
    assert empty.merge(full) is full and full.merge(empty) is full


def test_tree_merges_each_node_with_its_sibling_as_soon_as_both_are_known():
    tree, unit = Tree(), Moments.of(np.ones((2, 1, 1)))
    shapes = []
    for start in range(7):
        tree.push(0, start, unit)
        shapes.append([(level, first) for level, first, _ in tree.stack])
    assert shapes[1] == [(1, 0)] and shapes[3] == [(2, 0)]
    assert shapes[6] == [(2, 0), (1, 4), (0, 6)] and tree.total((1, 1)).n == 14
