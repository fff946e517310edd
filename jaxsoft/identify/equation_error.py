"""Equation-error initializer: linear least squares on smoothed derivatives (MODEL.md s.5).

Given `q, qd, qdd`, `M qdd + N = tau` is linear in the masses, `kb`, `ke`, `ke d*` and each
dissipation field: the regressor is the exact Jacobian of the equations with respect to them.
Rayleigh and Kelvin-Voigt terms are products (`rayleigh M(mass)`, `loss_time ke`, `loss_time kb`):
their columns are taken at the starting masses and stiffnesses, with the free products set to 0,
and the loss times rescaled to the estimated stiffnesses.
Derivatives come from Savitzky-Golay filters (local polynomial fits), so noise in the
numerically differentiated `qdd` biases the estimate: it is a starting point.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.smoothing import bridged, savgol, smoothed_states, smoothing_window
from jaxsoft.params import Params, field_shape, field_size

MAX_ROWS = 2000  # samples used per fit (evenly strided): enough for a starting point
# Fields the equations are linear in (with c = ke d*), each alone.
LINEAR = ("mass", "kb", "ke", "damping", "rayleigh", "loss_time")
PRODUCTS = ("rayleigh", "loss_time")  # multiply mass or stiffness: regressed at the start's values


@dataclasses.dataclass(frozen=True)
class InitialEstimate:
    """The equation-error start: `params` (`base` with the free fields estimated where
    positive and determined), `rank` and `n_unknowns` of the regressor, its `condition`
    number, the `rows` (samples) used, `warnings`, `gains` `(K,)` (with `inputs`), and `misfit` (RMS of the
    equations' residual, each joint's equation scaled to unit RMS right-hand side)."""

    params: Params
    rank: int
    n_unknowns: int
    condition: float
    rows: int
    warnings: list
    gains: np.ndarray | None = None
    misfit: float = float("nan")

    def summary(self):
        """JSON-ready dict of the diagnostics (without the estimate)."""
        return {
            "rank": self.rank, "n_unknowns": self.n_unknowns, "condition": self.condition, "rows": self.rows,
        }  # fmt: skip


@functools.partial(jax.jit, static_argnums=0)
def _regressors(model, base, q, qd, qdd):
    """Per sample: `(Phi1, Phic)` with `M qdd + N = Phi1 [LINEAR fields] + Phic (ke d*)`."""
    n = model.n_sections

    def equations(lin, rest, q_, qd_, qdd_):
        fields = {
            name: x.reshape(field_shape(name, n)) for name, x in zip(LINEAR, jnp.split(lin, _offsets(n)))
        }
        M, N = model.dynamics_terms(base.replace(rest_length=rest, **fields), q_, qd_)
        return M @ qdd_ + N

    lin0 = jnp.concatenate([jnp.ravel(getattr(base, name)) for name in LINEAR])

    def one(q_, qd_, qdd_):
        zero_rest = jnp.zeros(n, q_.dtype)
        phi1 = jax.jacfwd(equations)(lin0, zero_rest, q_, qd_, qdd_)
        unit = jnp.concatenate(
            [jnp.ones(n, q_.dtype) if name == "ke" else jnp.ravel(getattr(base, name)) for name in LINEAR]
        )
        # d(equations)/d(d*) at ke = 1 is the column of c = ke d* (the extension force is ke d - c).
        phic = jax.jacfwd(equations, argnums=1)(unit, zero_rest, q_, qd_, qdd_)
        return phi1, phic

    return jax.vmap(one)(q, qd, qdd)


def _offsets(n):
    """Where each `LINEAR` field's entries start in the regressor (after the first)."""
    return np.cumsum([field_size(name, n) for name in LINEAR[:-1]])


def initialize(model, logs, free, base, window_s=0.05, inputs=None, gains=None):
    """Equation-error estimate of the free fields.

    **Arguments:** `model`; `logs`: list of `Log` (rows of NaN `q`: frames a kinematic
    inversion did not determine, bridged for the smoothing; the samples whose smoothing
    window holds one are left out); `free`: a `FreeSet`; `base`: `Params`
    holding the fixed values (and fallbacks); `inputs`: optional, per log `(T, 2N, K)` the
    generalized forces of each input channel at unit gain (the log's `tau` is then the
    rest), whose gains `(K,)` are estimated too (`gains`: their fallbacks, default 1).
    **Returns:** an `InitialEstimate`.
    """
    n = model.n_sections
    free_names = set(free.names)
    linear_base = base.replace(**{name: 0.0 for name in PRODUCTS if name in free_names})
    blocks_y, blocks_1, blocks_c, blocks_u = [], [], [], []
    for log in logs:
        unseen = ~np.all(np.isfinite(log.q), axis=1)  # frames an inversion did not determine
        q, qd, qdd = smoothed_states(bridged(log.q, log.t), log.dt, window_s)
        if log.qd is not None:
            window = smoothing_window(log.dt, window_s)
            qd = savgol(log.qd, window, min(4, window - 2), 0, log.dt)
            qdd = savgol(log.qd, window, min(4, window - 2), 1, log.dt)
        half = smoothing_window(log.dt, window_s) // 2
        rows = np.arange(half, log.t.shape[0] - half)
        near = np.convolve(unseen, np.ones(2 * half + 1), mode="same") > 0  # a window holding one
        rows = rows[~near[rows]]
        if not rows.size:
            raise ValueError(
                f"equation error: every sample of {log.source} is within {half} samples of a frame whose joints "
                "are not determined (too many markers occluded)"
            )
        rows = rows[:: max(1, math.ceil(rows.size / MAX_ROWS))]
        phi1, phic = _regressors(model, linear_base, *(jnp.asarray(x[rows]) for x in (q, qd, qdd)))
        blocks_y.append(log.tau[rows])
        if inputs is not None:
            blocks_u.append(-np.asarray(inputs[len(blocks_u)])[rows])
        blocks_1.append(np.asarray(phi1))
        blocks_c.append(np.asarray(phic))
    y = np.concatenate(blocks_y)  # (S, 2N)
    phi1 = np.concatenate(blocks_1)  # (S, 2N, 9N + 1)
    phic = np.concatenate(blocks_c)  # (S, 2N, N)
    groups = dict(zip(LINEAR, np.split(phi1, _offsets(n), axis=-1)))
    known = {
        name: np.asarray(getattr(base, name), dtype=float).reshape(-1)
        for name in groups | {"rest_length": None}
    }
    columns, labels, rhs = [], [], y.copy()
    if inputs is not None:
        channels = np.concatenate(blocks_u)  # (S, 2N, K): the input side, moved to the left
        columns += [channels[..., k] for k in range(channels.shape[-1])]
        labels += [("gain", k) for k in range(channels.shape[-1])]
        known["gain"] = np.ones(channels.shape[-1]) if gains is None else np.asarray(gains, float).copy()
    for name in ("mass", "kb", "damping", "rayleigh", "loss_time"):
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
    misfit = float(np.sqrt(np.mean((A @ solution - b) ** 2)))
    values = {name: known[name].copy() for name in known}
    c = np.full(n, np.nan)
    for (name, i), value in zip(labels, solution):
        if name == "c":
            c[i] = value
        else:
            values[name][i] = value
    if "rest_length" in free_names:
        values["rest_length"] = c / values["ke"]
    if "loss_time" in free_names:  # regressed as loss_time * (starting stiffness)
        start = np.concatenate([known["ke"], known["kb"]])
        values["loss_time"] = values["loss_time"] * start / np.concatenate([values["ke"], values["kb"]])
    for name in free.names + (("gain",) if inputs is not None else ()):
        bad = ~(np.isfinite(values[name]) & (values[name] > 0))
        if np.any(bad):
            warnings.append(
                f"equation error: {name}{[int(i) + 1 for i in np.flatnonzero(bad)]} estimated <= 0 or undetermined: "
                f"starting from {known[name][bad]} instead"
            )
            values[name][bad] = known[name][bad]
    return InitialEstimate(
        params=base.replace(**{name: values[name].reshape(field_shape(name, n)) for name in free.names}),
        rank=rank,
        n_unknowns=len(columns),
        condition=float(s[0] / s[-1]) if s[-1] > 0 else float("inf"),
        rows=int(y.shape[0]),
        warnings=warnings,
        gains=values.get("gain"),
        misfit=misfit,
    )
