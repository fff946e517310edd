"""Figures of a simulated trajectory (matplotlib, Agg backend), written atomically as PNG.

`write_simulation_plots` makes the set `jaxsoft simulate` writes: section lengths,
curvatures, inputs for lengths and for curvatures (the paper's Figs. 3-6, 9, 10),
tracking errors when a desired trajectory is given (Figs. 7, 8), and backbone shapes.
"""

from __future__ import annotations

import io as _bytes_io
from pathlib import Path

import numpy as np

from jaxsoft.io import write_atomic

FIGSIZE, DPI = (5.0, 3.0), 90


# -- the one matplotlib set-up every figure of jaxsoft goes through -------------------------


def pyplot():
    """`matplotlib.pyplot` on the non-interactive Agg backend, imported on first use (so
    that importing jaxsoft does not import matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def subplots(*args, **kwargs):
    """A new figure and its axes: `pyplot().subplots(*args, **kwargs)`."""
    return pyplot().subplots(*args, **kwargs)


def png_bytes(fig, dpi=DPI):
    """`fig` rendered as PNG at `dpi` dots per inch; closes the figure."""
    buffer = _bytes_io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    pyplot().close(fig)
    return buffer.getvalue()


def save_figure(fig, path, force=False, dpi=DPI):
    """Write `fig` as PNG to `path` atomically (`FileExistsError` unless `force`), close it."""
    write_atomic(path, png_bytes(fig, dpi), force=force)
    return Path(path)


# -- figures of a simulated trajectory --------------------------------------------------------


def time_series(t, values, labels, ylabel, title, scale=1.0):
    """One line per column of `values` `(T, K)` against `t` `(T,)` s; returns the figure."""
    fig, ax = subplots(figsize=FIGSIZE, layout="constrained")
    for column, label in zip(np.asarray(values).T, labels):
        ax.plot(t, scale * column, label=label, lw=1.2)
    ax.set(xlabel="t [s]", ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return fig


def backbone_shapes(model, t, q, n_shapes=6, n_points=240):
    """Backbone curves (x-z plane, m) at `n_shapes` instants spread over the finite samples
    of `q` `(T, 2N)`, `t` `(T,)` s; returns the figure."""
    import jax
    import jax.numpy as jnp

    plt = pyplot()
    finite = np.flatnonzero(np.all(np.isfinite(np.asarray(q)), axis=1))
    picks = finite[np.linspace(0, len(finite) - 1, min(n_shapes, len(finite))).round().astype(int)]
    # Sample each section on its own (Paper2007's backbone jumps at section boundaries)
    # and break the line between sections.
    n = model.n_sections
    lam = jnp.linspace(1e-9, 1.0, max(2, n_points // n), dtype=jnp.asarray(q).dtype)

    def curve(q_):
        ends = jnp.cumsum(q_[:n]) / jnp.sum(q_[:n])
        starts = jnp.concatenate([jnp.zeros(1, ends.dtype), ends[:-1]])
        s = starts[:, None] + lam[None, :] * (ends - starts)[:, None]
        xz = model.backbone(q_, s)
        return jnp.concatenate([xz, jnp.full((n, 1, 2), jnp.nan, xz.dtype)], axis=1).reshape(-1, 2)

    points = np.asarray(jax.vmap(curve)(jnp.asarray(q)[picks]))
    fig, ax = subplots(figsize=(5.0, 4.0), layout="constrained")
    colors = plt.cm.viridis(np.linspace(0, 1, len(picks)))
    for xz, index, color in zip(points, picks, colors):
        ax.plot(xz[:, 0], xz[:, 1], color=color, label=f"t = {float(t[index]):.3g} s")
    ax.plot([0], [0], "ks", ms=5)
    ax.set(xlabel="x [m]", ylabel="z [m]", title=f"Backbone ({type(model).__name__})", aspect="equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return fig


def write_simulation_plots(out, model, trajectory, errors=None, force=False):
    """Write the figures of one rollout into folder `out`; returns their paths.

    **Arguments:**
    - `trajectory`: a `Trajectory` (`t` `(T,)`, `q`, `tau` `(T, 2N)`).
    - `errors`: tracking errors `q_d - q`, `(T, 2N)`, or None (no error figures).
    """
    n = model.n_sections
    t = np.asarray(trajectory.t)
    q, tau = np.asarray(trajectory.q), np.asarray(trajectory.tau)
    d_names = [f"$d_{i}$" for i in range(1, n + 1)]
    k_names = [f"$\\kappa_{i}$" for i in range(1, n + 1)]
    figures = {
        "lengths": time_series(t, q[:, :n], d_names, "section length [m]", "Section lengths"),
        "curvatures": time_series(t, q[:, n:], k_names, "curvature [1/m]", "Curvatures"),
        "inputs_lengths": time_series(
            t, tau[:, :n], [f"$\\tau_{i}$" for i in range(1, n + 1)], "force [N]", "Inputs on the lengths"
        ),
        "inputs_curvatures": time_series(
            t,
            tau[:, n:],
            [f"$\\tau_{i}$" for i in range(n + 1, 2 * n + 1)],
            "[N m$^2$]",
            "Inputs on the curvatures",
        ),
    }
    if errors is not None:
        errors = np.asarray(errors)
        figures["errors_lengths"] = time_series(
            t,
            errors[:, :n],
            [f"$e_{i}$" for i in range(1, n + 1)],
            "error [mm]",
            "Tracking error, lengths",
            1e3,
        )
        figures["errors_curvatures"] = time_series(
            t,
            errors[:, n:],
            [f"$e_{i}$" for i in range(n + 1, 2 * n + 1)],
            "error [1/m]",
            "Tracking error, curvatures",
        )
    figures["shapes"] = backbone_shapes(model, t, q)
    return [save_figure(fig, Path(out) / f"{name}.png", force) for name, fig in figures.items()]


def plot_names(with_errors):
    """File stems `write_simulation_plots` writes."""
    names = ["lengths", "curvatures", "inputs_lengths", "inputs_curvatures"]
    return names + (["errors_lengths", "errors_curvatures"] if with_errors else []) + ["shapes"]
