"""What a Monte-Carlo run returns (`mc/result.py`), built by hand: the summary reads the last
time of every statistic, quantiles by level. Fast, for the mutation run (issue 15)."""

import json

import numpy as np
import pytest

from jaxsoft.mc.result import Failure, MonteCarloResult


def made_by_hand():
    """Two times, two channels; every statistic distinct, so a wrong index shows."""
    T, C = 2, 2
    base = np.arange(T * C, dtype=float).reshape(T, C)
    return MonteCarloResult(
        t=np.array([0.0, 0.5]), channels=("d1", "kappa1"), n_samples=5, n_ok=4,
        failures={"nonfinite": 1}, failed_samples=(3,), mean=base + 10, std=base + 20,
        min=base + 30, max=base + 40, quantiles=(0.1, 0.9),
        quantile_values=np.stack([base + 50, base + 60]), bin_width=base + 70, hist_lo=base, hist_hi=base + 1,
        final_counts=np.zeros((C, 3)), final_edges=np.zeros((C, 4)), settings={"seed": 1},
        first_failures=(Failure(3, "nonfinite", 7, 0.007),),
    )  # fmt: skip


def test_summary_reads_the_last_time_of_each_statistic():
    summary = made_by_hand().summary()
    assert summary["final"]["kappa1"] == {
        "mean": 13.0, "std": 23.0, "min": 33.0, "max": 43.0,
        "quantiles": {"0.1": 53.0, "0.9": 63.0}, "quantile_error_bound": 73.0,
    }  # fmt: skip
    assert summary["final"]["d1"]["quantile_error_bound"] == 72.0 and summary["t1"] == 0.5
    assert summary["first_failures"] == [{"sample": 3, "cause": "nonfinite", "step": 7, "time_s": 0.007}]
    assert summary["n_samples"] == 5 and summary["n_ok"] == 4 and summary["failed_samples"] == [3]
    json.dumps(summary, allow_nan=False)


def test_a_quantile_is_read_by_its_level():
    result = made_by_hand()
    np.testing.assert_array_equal(result.quantile(0.9), result.quantile_values[1])
    np.testing.assert_array_equal(result.quantile(0.1 + 1e-14), result.quantile_values[0])
    with pytest.raises(ValueError, match=r"quantile 0.5 was not computed \(levels: \(0.1, 0.9\)\)"):
        result.quantile(0.5)
    assert result.n_failed == 1
