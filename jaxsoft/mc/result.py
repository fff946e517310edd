"""What a Monte-Carlo run returns: `MonteCarloResult` (statistics, counts, first failures)
and `Failure` (one failed rollout)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxsoft.integrate import NONFINITE, NONPOSITIVE_LENGTH, STATUS_MESSAGES

# Status code -> cause name, as `MonteCarloResult.failures` and summary files spell it.
CAUSES = {NONFINITE: "nonfinite", NONPOSITIVE_LENGTH: "nonpositive_length"}


@dataclasses.dataclass(frozen=True)
class Failure:
    """A failed rollout: `sample` index, `cause` (a `CAUSES` name), `step` (first failed
    RK4 step) and `time_s` (s, the end of that step)."""

    sample: int
    cause: str
    step: int
    time_s: float

    def message(self) -> str:
        code = {name: code for code, name in CAUSES.items()}[self.cause]
        return f"sample {self.sample} failed at t = {self.time_s:.6g} s (step {self.step}): {STATUS_MESSAGES[code]}"


def _json_number(value):
    """`value` as a float, or None where it is NaN or infinite (strict JSON has neither)."""
    value = float(value)
    return value if math.isfinite(value) else None


@dataclasses.dataclass(frozen=True)
class MonteCarloResult:
    """Statistics of a Monte-Carlo run over the successful rollouts.

    - `t` `(T,)` s; `channels`: names of the C channels (`d1..dN, kappa1..kappaN,
      tip_x, tip_z`); `mean`, `std` (sample std, ddof 1), `min`, `max` `(T, C)`;
    - `quantiles`: levels `(Q,)`, `quantile_values` `(Q, T, C)` (histogram estimates,
      error at most `bin_width` `(T, C)` inside the histogram range `[hist_lo, hist_hi]`
      `(T, C)`, see `jaxsoft.mc.stats`);
    - `final_counts` `(C, n_bins + 2)` and `final_edges` `(C, n_bins + 3)`: the histogram at
      the last time (under/overflow bins bounded by the exact min and max);
    - `n_samples`, `n_ok`, `failures` (`{cause: count}`), `failed_samples` (the first
      failed sample indices), `first_failures` (a `Failure` for each of them, in sample
      order), and the run settings.

    Statistics without a value (every rollout failed; the std of a single rollout) are NaN.
    """

    t: np.ndarray
    channels: tuple
    n_samples: int
    n_ok: int
    failures: dict
    failed_samples: tuple
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray
    quantiles: tuple
    quantile_values: np.ndarray
    bin_width: np.ndarray
    hist_lo: np.ndarray
    hist_hi: np.ndarray
    final_counts: np.ndarray
    final_edges: np.ndarray
    settings: dict
    first_failures: tuple = ()

    @property
    def n_failed(self) -> int:
        return self.n_samples - self.n_ok

    def quantile(self, level):
        """The estimate `(T, C)` of one of the computed quantile levels."""
        matches = [k for k, q in enumerate(self.quantiles) if abs(q - level) < 1e-12]
        if not matches:
            raise ValueError(f"quantile {level} was not computed (levels: {self.quantiles})")
        return self.quantile_values[matches[0]]

    def summary(self):
        """A dict ready for strict JSON: counts, first failures, settings and the end-of-run
        statistics per channel; a statistic without a value (NaN) is None (JSON null)."""
        final = {
            name: {
                "mean": _json_number(self.mean[-1, c]),
                "std": _json_number(self.std[-1, c]),
                "min": _json_number(self.min[-1, c]),
                "max": _json_number(self.max[-1, c]),
                "quantiles": {
                    f"{q:g}": _json_number(self.quantile_values[k, -1, c])
                    for k, q in enumerate(self.quantiles)
                },
                "quantile_error_bound": _json_number(self.bin_width[-1, c]),
            }
            for c, name in enumerate(self.channels)
        }
        return {
            "n_samples": self.n_samples,
            "n_ok": self.n_ok,
            "failures": self.failures,
            "failed_samples": list(self.failed_samples),
            "first_failures": [dataclasses.asdict(f) for f in self.first_failures],
            "t1": float(self.t[-1]),
            "final": final,
            "settings": self.settings,
        }

    def arrays(self):
        """The statistics as a dict of arrays (for `np.savez`)."""
        return {
            "t": self.t,
            "channels": np.array(self.channels),
            "mean": self.mean,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "quantiles": np.array(self.quantiles),
            "quantile_values": self.quantile_values,
            "bin_width": self.bin_width,
            "hist_lo": self.hist_lo,
            "hist_hi": self.hist_hi,
            "final_counts": self.final_counts,
            "final_edges": self.final_edges,
        }
