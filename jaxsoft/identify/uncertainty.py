"""Gauss-Newton uncertainty: covariance, standard errors, intervals, identifiability."""

from __future__ import annotations

import dataclasses

import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
IDENTIFIABILITY_RATIO = 1e-8  # eigenvalue ratio of the scaled information matrix
CORRELATION_WARNING = 0.99
NEAR_BOUND = 0.05  # log distance (5 %) within which an entry whose interval crosses a bound is at it


def reduced_information(H, n_theta):
    """Information on theta with the nuisance unknowns (segment states) eliminated:
    the Schur complement `Htt - Hty Hyy^-1 Hyt`, shape `(P, P)`."""
    if H.shape[0] == n_theta:
        return H
    Htt, Hty, Hyy = H[:n_theta, :n_theta], H[:n_theta, n_theta:], H[n_theta:, n_theta:]
    return Htt - Hty @ np.linalg.lstsq(Hyy, Hty.T, rcond=None)[0]


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """Gauss-Newton statistics of theta = log(values), `(P,)` arrays unless noted:
    `residual_variance` (cost / dof) and `dof`; `covariance_log`, `correlation` `(P, P)`;
    `value`, `std_error` (delta method), `ci95_low`, `ci95_high` (exp of the log-space
    interval); `warnings` (identifiability)."""

    residual_variance: float
    dof: int
    covariance_log: np.ndarray
    value: np.ndarray
    std_error: np.ndarray
    ci95_low: np.ndarray
    ci95_high: np.ndarray
    correlation: np.ndarray
    warnings: list
    at_bound: np.ndarray | None = None


def summarize_within_bounds(theta, H, cost, n_residuals, labels, lower, upper, linear=None):
    """`summarize` with the entries at a bound held there: those on it (within 1e-9), and
    those within `NEAR_BOUND` of it (in log, `linear` `(P,)` entries excepted) whose 95 %
    interval reaches past it, which the data do not hold off it."""
    theta, lower, upper = (np.asarray(x, float) for x in (theta, lower, upper))
    at_bound = (theta <= lower + 1e-9) | (theta >= upper - 1e-9)
    stats = summarize(theta, H, cost, n_residuals, labels, at_bound)
    reach = Z95 * np.sqrt(np.maximum(np.diag(stats.covariance_log), 0.0))
    reach = np.where(np.isinf(stats.std_error), np.inf, reach)
    near = ((theta - lower < NEAR_BOUND) & (theta - reach < lower)) | (
        (upper - theta < NEAR_BOUND) & (theta + reach > upper)
    )
    near &= ~at_bound & ~(np.zeros(theta.size, bool) if linear is None else np.asarray(linear, bool))
    return summarize(theta, H, cost, n_residuals, labels, at_bound | near) if near.any() else stats


def summarize(theta, H, cost, n_residuals, labels, at_bound=None):
    """Covariance of theta = log(values) and derived statistics.

    **Arguments:** `theta` `(P,)`; `H` Gauss-Newton matrix of all unknowns (theta first);
    `cost` the weighted sum of squares; `n_residuals`; `labels` `(P,)` names; `at_bound`
    `(P,)` bool: entries the solver left on a bound, held there (their std error and
    interval are NaN, their covariance rows zero, and a warning names them).

    **Returns:** an `Uncertainty`.
    """
    theta = np.asarray(theta, float)
    P = theta.size
    at_bound = np.zeros(P, bool) if at_bound is None else np.asarray(at_bound, bool)
    if not at_bound.any():
        return dataclasses.replace(_summarize(theta, H, cost, n_residuals, labels), at_bound=at_bound)
    keep = np.flatnonzero(~at_bound)
    unknowns = np.concatenate([keep, np.arange(P, H.shape[0])])
    sub = _summarize(theta[keep], H[np.ix_(unknowns, unknowns)], cost, n_residuals, [labels[i] for i in keep])
    grid = np.ix_(keep, keep)
    covariance, correlation = np.zeros((P, P)), np.full((P, P), np.nan)
    covariance[grid], correlation[grid] = sub.covariance_log, sub.correlation

    def expand(values):
        out = np.full(P, np.nan)
        out[keep] = values
        return out

    notes = [
        f"{labels[i]} is at a bound ({np.exp(theta[i]):.6g}): held there, no interval"
        for i in np.flatnonzero(at_bound)
    ]
    return Uncertainty(
        residual_variance=sub.residual_variance, dof=sub.dof, covariance_log=covariance, value=np.exp(theta),
        std_error=expand(sub.std_error), ci95_low=expand(sub.ci95_low), ci95_high=expand(sub.ci95_high),
        correlation=correlation, warnings=notes + sub.warnings, at_bound=at_bound,
    )  # fmt: skip


def _summarize(theta, H, cost, n_residuals, labels):
    P = theta.size
    dof = max(n_residuals - H.shape[0], 1)
    variance = cost / dof
    info = reduced_information(H, P)
    scale = np.sqrt(np.maximum(np.diag(info), 1e-300))
    scaled = info / np.outer(scale, scale)
    eigval, eigvec = np.linalg.eigh(scaled)
    warnings = []
    weak = eigval < IDENTIFIABILITY_RATIO * eigval[-1]
    for k in np.flatnonzero(weak):
        v = eigvec[:, k]
        top = np.argsort(-np.abs(v))[:4]
        names = [f"{'+' if v[j] > 0 else '-'}{labels[j]}" for j in top if abs(v[j]) > 0.2]
        warnings.append(
            f"not identifiable from these data: the combination ({' '.join(names)}) in log-space "
            f"(scaled eigenvalue {eigval[k] / eigval[-1]:.1e})"
        )
    inv = np.linalg.pinv(scaled, rcond=IDENTIFIABILITY_RATIO)
    covariance_log = variance * inv / np.outer(scale, scale)
    std_log = np.sqrt(np.maximum(np.diag(covariance_log), 0.0))
    # The pseudo-inverse gives an undetermined direction zero variance: report the entries
    # that take part in one as unbounded instead (interval [0, inf), std error inf).
    undetermined = np.any(np.abs(eigvec[:, weak]) > 0.2, axis=1)
    std_log = np.where(undetermined, np.inf, std_log)
    correlation = covariance_log / np.outer(np.maximum(std_log, 1e-300), np.maximum(std_log, 1e-300))
    for i in range(P):
        for j in range(i + 1, P):
            if abs(correlation[i, j]) > CORRELATION_WARNING and not weak.any():
                warnings.append(
                    f"{labels[i]} and {labels[j]} are nearly confounded (correlation {correlation[i, j]:+.3f})"
                )
    for i in np.flatnonzero((std_log > 1.0) & ~undetermined):  # undetermined ones are warned above
        width = 2 * Z95 * std_log[i]
        span = (
            f"spans a factor {np.exp(width):.3g}"
            if width < 700
            else f"is 0 to inf (log std {std_log[i]:.3g})"
        )
        warnings.append(f"{labels[i]} is poorly determined: its 95 % interval {span}")
    value = np.exp(theta)
    with np.errstate(over="ignore", invalid="ignore"):  # an undetermined entry: inf (0 * inf at 0)
        high = np.exp(theta + Z95 * std_log)
        std_error = value * std_log
    return Uncertainty(
        residual_variance=float(variance),
        dof=int(dof),
        covariance_log=covariance_log,
        value=value,
        std_error=std_error,
        ci95_low=np.exp(theta - Z95 * std_log),
        ci95_high=high,
        correlation=correlation,
        warnings=warnings,
    )
