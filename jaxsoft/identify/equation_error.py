"""Equation-error initializer: linear least squares on smoothed derivatives (MODEL.md s.5).

Given `q, qd, qdd`, `M qdd + N = tau` is linear in the masses, `kb`, `ke`, `ke d*` and the
damping: the regressor is the exact Jacobian of the equations with respect to them.
Derivatives come from Savitzky-Golay filters (local polynomial fits), so noise in the
numerically differentiated `qdd` biases the estimate: it is a starting point.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.parameterization import field_size

MAX_ROWS = 2000  # samples used per fit (evenly strided): enough for a starting point


def savgol_coefficients(window, order, deriv=0, dt=1.0, position=0):
    """Weights `(window,)` of the Savitzky-Golay filter: the `deriv`-th derivative at
    offset `position` (samples from the window's centre) of the least-squares polynomial
    of degree `order` through `window` samples spaced `dt`."""
    half = window // 2
    x = np.arange(-half, half + 1, dtype=float)
    vandermonde = x[:, None] ** np.arange(order + 1)[None, :]
    fit = np.linalg.pinv(vandermonde)  # (order + 1, window): samples -> coefficients
    powers = np.arange(order + 1)
    factor = np.array([math.perm(k, deriv) if k >= deriv else 0 for k in powers], dtype=float)
    at = factor * float(position) ** np.maximum(powers - deriv, 0)
    return (at @ fit) / dt**deriv


def savgol(x, window, order, deriv=0, dt=1.0):
    """Savitzky-Golay smoothing or derivative of `x` `(T, C)` along time, same shape.

    Interior samples use the centred filter; the first and last `window // 2` samples
    evaluate the polynomial fitted to the first (last) window (scipy's `mode="interp"`).
    """
    x = np.asarray(x, dtype=float)
    if window % 2 == 0 or window <= order or x.shape[0] < window:
        raise ValueError(
            f"Savitzky-Golay: need an odd window > order {order} and <= {x.shape[0]} samples, got {window}"
        )
    half = window // 2
    windows = np.lib.stride_tricks.sliding_window_view(x, window, axis=0)  # (T - 2 half, C, window)
    out = np.empty_like(x)
    out[half:-half] = windows @ savgol_coefficients(window, order, deriv, dt)
    for j in range(half):
        out[j] = x[:window].T @ savgol_coefficients(window, order, deriv, dt, position=j - half)
        out[-half + j] = x[-window:].T @ savgol_coefficients(window, order, deriv, dt, position=j + 1)
    return out


def smoothing_window(dt, window_s):
    """Odd window (samples) spanning about `window_s` seconds, at least 7."""
    window = max(7, round(window_s / dt))
    return window + 1 - window % 2


def smoothed_states(q, dt, window_s=0.05, order=4):
    """`(q, qd, qdd)` smoothed and differentiated, each `(T, 2N)`."""
    window = smoothing_window(dt, window_s)
    window = min(window, q.shape[0] - 1 + q.shape[0] % 2)
    order = min(order, window - 2)
    return tuple(savgol(q, window, order, deriv, dt) for deriv in range(3))


def estimate_noise(q, dt, window_s=0.05, order=4):
    """Per-channel noise std `(2N,)` from the residual of Savitzky-Golay smoothing
    (divided by `sqrt(1 - c_0)`, the share of white noise the smoother leaves)."""
    window = smoothing_window(dt, window_s)
    order = min(order, window - 2)
    smooth = savgol(q, window, order, 0, dt)
    half = window // 2
    centre = savgol_coefficients(window, order)[half]
    return np.std((q - smooth)[half:-half], axis=0) / np.sqrt(1.0 - centre)


@functools.partial(jax.jit, static_argnums=0)
def _regressors(model, base, q, qd, qdd):
    """Per sample: `(Phi1, Phic)` with `M qdd + N = Phi1 [mass, kb, ke, damping] + Phic (ke d*)`."""
    n = model.n_sections

    def equations(lin, rest, q_, qd_, qdd_):
        mass, kb, ke, damping = jnp.split(lin, np.cumsum([n, n, n]))
        p = jax.tree_util.tree_unflatten(
            jax.tree_util.tree_structure(base), [mass, kb, ke, rest, damping, base.gravity]
        )
        M, N = model.dynamics_terms(p, q_, qd_)
        return M @ qdd_ + N

    lin0 = jnp.concatenate([base.mass, base.kb, base.ke, base.damping])

    def one(q_, qd_, qdd_):
        zero_rest = jnp.zeros(n, q_.dtype)
        phi1 = jax.jacfwd(equations)(lin0, zero_rest, q_, qd_, qdd_)
        unit = jnp.concatenate([base.mass, base.kb, jnp.ones(n, q_.dtype), base.damping])
        # d(equations)/d(d*) at ke = 1 is the column of c = ke d* (the extension force is ke d - c).
        phic = jax.jacfwd(equations, argnums=1)(unit, zero_rest, q_, qd_, qdd_)
        return phi1, phic

    return jax.vmap(one)(q, qd, qdd)


def initialize(model, logs, free, base, window_s=0.05):
    """Equation-error estimate of the free fields.

    **Arguments:** `model`; `logs`: list of `Log`; `free`: a `FreeSet`; `base`: `Params`
    holding the fixed values (and fallbacks). **Returns:** `(params, info)`: `base` with
    the free fields replaced where the estimate is positive and determined, and `info`
    (`rank`, `condition`, `warnings` list, `rows`).
    """
    n = model.n_sections
    blocks_y, blocks_1, blocks_c = [], [], []
    for log in logs:
        q, qd, qdd = smoothed_states(log.q, log.dt, window_s)
        if log.qd is not None:
            window = smoothing_window(log.dt, window_s)
            qd = savgol(log.qd, window, min(4, window - 2), 0, log.dt)
            qdd = savgol(log.qd, window, min(4, window - 2), 1, log.dt)
        half = smoothing_window(log.dt, window_s) // 2
        rows = np.arange(half, log.t.shape[0] - half)
        rows = rows[:: max(1, math.ceil(rows.size / MAX_ROWS))]
        phi1, phic = _regressors(model, base, *(jnp.asarray(x[rows]) for x in (q, qd, qdd)))
        blocks_y.append(log.tau[rows])
        blocks_1.append(np.asarray(phi1))
        blocks_c.append(np.asarray(phic))
    y = np.concatenate(blocks_y)  # (S, 2N)
    phi1 = np.concatenate(blocks_1)  # (S, 2N, 5N)
    phic = np.concatenate(blocks_c)  # (S, 2N, N)
    groups = {
        "mass": phi1[..., :n],
        "kb": phi1[..., n : 2 * n],
        "ke": phi1[..., 2 * n : 3 * n],
        "damping": phi1[..., 3 * n :],
    }
    known = {
        name: np.asarray(getattr(base, name), dtype=float)
        for name in ("mass", "kb", "ke", "rest_length", "damping")
    }
    free_names = set(free.names)
    columns, labels, rhs = [], [], y.copy()
    for name in ("mass", "kb", "damping"):
        for i in range(field_size(name, n)):
            if name in free_names:
                columns.append(groups[name][..., i])
                labels.append((name, i))
            else:
                rhs -= known[name][i] * groups[name][..., i]
    for i in range(n):
        ke_free, rest_free = "ke" in free_names, "rest_length" in free_names
        if ke_free and not rest_free:
            columns.append(groups["ke"][..., i] + known["rest_length"][i] * phic[..., i])
            labels.append(("ke", i))
            continue
        if ke_free:
            columns.append(groups["ke"][..., i])
            labels.append(("ke", i))
        else:
            rhs -= known["ke"][i] * groups["ke"][..., i]
        if rest_free:
            columns.append(phic[..., i])
            labels.append(("c", i))
        else:
            rhs -= known["ke"][i] * known["rest_length"][i] * phic[..., i]
    A = np.stack(columns, axis=-1)  # (S, 2N, P)
    row_scale = 1.0 / np.maximum(np.sqrt(np.mean(rhs**2, axis=0)), 1e-300)  # per joint equation
    A = (A * row_scale[None, :, None]).reshape(-1, len(columns))
    b = (rhs * row_scale[None, :]).reshape(-1)
    col_scale = np.linalg.norm(A, axis=0)
    col_scale[col_scale == 0] = 1.0
    U, s, Vt = np.linalg.svd(A / col_scale, full_matrices=False)
    warnings = []
    tol = 1e-8 * s[0]
    rank = int(np.sum(s > tol))
    if rank < len(columns):
        for k in np.flatnonzero(s <= tol):
            names = [f"{labels[j][0]}[{labels[j][1] + 1}]" for j in np.flatnonzero(np.abs(Vt[k]) > 0.3)]
            warnings.append(
                f"equation error: the data do not determine the combination of {', '.join(names)}"
            )
    inv_s = np.where(s > tol, 1.0 / np.where(s > tol, s, 1.0), 0.0)
    solution = (Vt.T @ (inv_s * (U.T @ b))) / col_scale
    values = {name: known[name].copy() for name in known}
    c = np.full(n, np.nan)
    for (name, i), value in zip(labels, solution):
        if name == "c":
            c[i] = value
        else:
            values[name][i] = value
    if "rest_length" in free_names:
        values["rest_length"] = c / values["ke"]
    for name in free.names:
        bad = ~(np.isfinite(values[name]) & (values[name] > 0))
        if np.any(bad):
            warnings.append(
                f"equation error: {name}{[int(i) + 1 for i in np.flatnonzero(bad)]} estimated <= 0 or undetermined: "
                f"starting from {known[name][bad]} instead"
            )
            values[name][bad] = known[name][bad]
    params = base.replace(**{name: values[name] for name in free.names})
    info = {
        "rank": rank,
        "n_unknowns": len(columns),
        "condition": float(s[0] / s[-1]) if s[-1] > 0 else float("inf"),
        "rows": int(y.shape[0]),
        "warnings": warnings,
    }
    return params, info
