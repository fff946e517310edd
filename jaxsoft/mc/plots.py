"""Figures of a `MonteCarloResult`: quantile envelopes over time, the tip path, and
histograms of end-of-run quantities."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxsoft.plot import pyplot, save_figure, subplots

_DISPLAY_BINS = 40
_DPI = 110
_UNITS = {"d": "m", "kappa": "1/m", "tip": "m"}


def _unit(channel):
    return _UNITS[channel.rstrip("0123456789").split("_")[0]]


def _bands(result):
    """Pairs of quantile levels `(low, high)` symmetric about the median, widest first."""
    levels = sorted(result.quantiles)
    pairs = [(lo, hi) for lo in levels for hi in levels if lo < 0.5 and abs(lo + hi - 1.0) < 1e-9]
    return sorted(pairs)


def _coarse(edges, counts, n_display):
    """Merge the inner bins of a histogram (under/overflow kept) into about `n_display`."""
    group = max(1, -(-(len(counts) - 2) // n_display))
    inner = counts[1:-1]
    inner = np.add.reduceat(inner, np.arange(0, len(inner), group))
    inner_edges = np.append(edges[1:-2][::group], edges[-2])
    return np.concatenate([edges[:1], inner_edges, edges[-1:]]), np.concatenate(
        [counts[:1], inner, counts[-1:]]
    )


def envelopes(result, ax_grid):
    """Quantile bands, median and mean of every channel over time, one axis each."""
    t = result.t
    bands = _bands(result)
    for c, (ax, name) in enumerate(zip(ax_grid, result.channels)):
        for k, (lo, hi) in enumerate(bands):
            ax.fill_between(
                t, result.quantile(lo)[:, c], result.quantile(hi)[:, c], color="C0",
                alpha=0.2 + 0.2 * k, lw=0, label=f"{lo:g}-{hi:g}",
            )  # fmt: skip
        if 0.5 in result.quantiles:
            ax.plot(t, result.quantile(0.5)[:, c], color="C0", lw=1.2, label="median")
        ax.plot(t, result.mean[:, c], color="k", lw=0.8, ls="--", label="mean")
        ax.set_title(name, fontsize=9)
        ax.set_ylabel(_unit(name))
    ax_grid[0].legend(fontsize=7)


def write_plots(result, out, histograms=None, force=False):
    """Write `envelopes.png`, `tip_path.png` and `final_histograms.png` under `out`;
    `histograms`: channel names for the end-of-run histograms (default: the tip)."""
    out = Path(out)
    n_channels = len(result.channels)
    n = (n_channels - 2) // 2
    columns = max(n, 2)
    fig, axes = subplots(3, columns, figsize=(3.2 * columns, 7.5), sharex=True, squeeze=False)
    grid = list(axes[0][:n]) + list(axes[1][:n]) + list(axes[2][:2])
    for ax in list(axes[0][n:]) + list(axes[1][n:]) + list(axes[2][2:]):
        ax.set_visible(False)
    envelopes(result, grid)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{result.n_ok} of {result.n_samples} rollouts ok", fontsize=10)
    fig.tight_layout()
    paths = [save_figure(fig, out / "envelopes.png", force, _DPI)]

    fig, ax = subplots(figsize=(5.5, 4.5))
    x, z = result.channels.index("tip_x"), result.channels.index("tip_z")
    for k, (lo, hi) in enumerate(_bands(result)):
        for level, style in ((lo, "-"), (hi, "--")):
            ax.plot(result.quantile(level)[:, x], result.quantile(level)[:, z], color="C0", lw=0.7, ls=style,
                    alpha=0.4 + 0.3 * k, label=f"quantile {level:g} of x and z")  # fmt: skip
    for i in np.linspace(0, len(result.t) - 1, 6).astype(int)[1:]:
        bands = _bands(result)
        if bands:
            lo, hi = bands[0]
            ax.add_patch(pyplot().Rectangle(
                (result.quantile(lo)[i, x], result.quantile(lo)[i, z]),
                result.quantile(hi)[i, x] - result.quantile(lo)[i, x], result.quantile(hi)[i, z] - result.quantile(lo)[i, z],
                fill=False, color="C1", lw=0.8,
            ))  # fmt: skip
            ax.annotate(
                f"{result.t[i]:g} s", (result.quantile(hi)[i, x], result.quantile(hi)[i, z]), fontsize=7
            )
    if 0.5 in result.quantiles:
        ax.plot(result.quantile(0.5)[:, x], result.quantile(0.5)[:, z], color="C0", lw=1.5, label="median")
    ax.plot(result.mean[:, x], result.mean[:, z], color="k", lw=0.8, ls=":", label="mean")
    ax.set_xlabel("tip x (m)")
    ax.set_ylabel("tip z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("tip path (boxes: outer quantile band at 5 instants)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(save_figure(fig, out / "tip_path.png", force, _DPI))

    names = list(histograms or ("tip_x", "tip_z"))
    unknown = [name for name in names if name not in result.channels]
    if unknown:
        raise ValueError(f"histograms: unknown channels {unknown} (choose from {list(result.channels)})")
    fig, axes = subplots(1, len(names), figsize=(3.4 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names):
        c = result.channels.index(name)
        edges, counts = _coarse(result.final_edges[c], result.final_counts[c], _DISPLAY_BINS)
        ax.stairs(counts, edges, fill=True, alpha=0.7)
        ax.set_xlabel(f"{name} at t = {result.t[-1]:g} s ({_unit(name)})")
    axes[0][0].set_ylabel("rollouts")
    fig.tight_layout()
    paths.append(save_figure(fig, out / "final_histograms.png", force, _DPI))
    return paths
