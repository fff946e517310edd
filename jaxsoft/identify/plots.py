"""PNG figures of a fit: measured vs simulated per channel, residuals, loss curve."""

from __future__ import annotations

import numpy as np

from jaxsoft.plot import png_bytes, subplots

DPI = 110


def channel_names(n_sections):
    return [f"d{i} [m]" for i in range(1, n_sections + 1)] + [
        f"kappa{i} [1/m]" for i in range(1, n_sections + 1)
    ]


def _figure(n_joints):
    return subplots(n_joints // 2, 2, figsize=(11, 2.2 * (n_joints // 2) + 0.8), sharex=True, squeeze=False)


def trajectories_png(t, measured, simulated, title):
    """Measured (dots) and simulated (line) `q` `(T, 2N)` against `t` `(T,)`: PNG bytes."""
    fig, axes = _figure(measured.shape[1])
    names = channel_names(measured.shape[1] // 2)
    n = measured.shape[1] // 2
    for j in range(measured.shape[1]):
        ax = axes[j % n, j // n]
        ax.plot(t, measured[:, j], ".", ms=1.5, color="0.55", label="measured")
        ax.plot(t, simulated[:, j], "-", lw=1.0, color="C0", label="simulated")
        ax.set_ylabel(names[j])
    axes[0, 0].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return png_bytes(fig, DPI)


def observations_png(t, names, measured, simulated, title):
    """Observed coordinates `names` `(K,)` (`m1_x`, ..., `tip_theta`): measured `(T, K)`
    (dots) and simulated (lines) against `t` `(T,)`, one panel per axis (x and z in mm,
    angles in rad): PNG bytes."""
    axes_of = [(axis, unit, scale) for axis, unit, scale in (("x", "mm", 1e3), ("z", "mm", 1e3),
               ("theta", "rad", 1.0)) if any(name.endswith(f"_{axis}") for name in names)]  # fmt: skip
    fig, axes = subplots(len(axes_of), 1, figsize=(9, 3 * len(axes_of)), sharex=True, squeeze=False,
                         layout="constrained")  # fmt: skip
    for ax, (axis, unit, scale) in zip(axes[:, 0], axes_of):
        for j, name in enumerate(names):
            if name.endswith(f"_{axis}"):
                line = ax.plot(t, scale * measured[:, j], ".", ms=2, alpha=0.5)[0]
                ax.plot(t, scale * simulated[:, j], "-", lw=1.2, color=line.get_color(), label=name)
        ax.set(ylabel=f"{axis} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best", ncol=4)
    axes[0, 0].set(title=title)
    axes[-1, 0].set(xlabel="t [s]")
    return png_bytes(fig, DPI)


def residuals_png(t, residual, noise_std, title):
    """Residuals `(T, 2N)` with the +-2 sigma noise band: PNG bytes."""
    fig, axes = _figure(residual.shape[1])
    names = channel_names(residual.shape[1] // 2)
    n = residual.shape[1] // 2
    for j in range(residual.shape[1]):
        ax = axes[j % n, j // n]
        ax.plot(t, residual[:, j], ".", ms=1.5, color="C3")
        ax.axhspan(-2 * noise_std[j], 2 * noise_std[j], color="C2", alpha=0.2, lw=0)
        ax.set_ylabel(names[j])
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return png_bytes(fig, DPI)


def loss_png(history):
    """Cost per Levenberg-Marquardt iteration (log scale): PNG bytes."""
    fig, ax = subplots(figsize=(5, 3.5))
    ax.semilogy(np.arange(len(history)), history, "o-")
    ax.set_xlabel("iteration")
    ax.set_ylabel("weighted sum of squares")
    ax.set_title("output-error loss")
    fig.tight_layout()
    return png_bytes(fig, DPI)
