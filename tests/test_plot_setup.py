"""The one matplotlib set-up (`jaxsoft.plot`) that every figure module goes through, and
what the fit's and the Monte-Carlo's figures show (their data, labels and titles)."""

import numpy as np
import pytest

from jaxsoft import plot
from jaxsoft.identify import plots as identify_plots
from jaxsoft.mc import plots as mc_plots
from jaxsoft.mc.result import MonteCarloResult


def test_png_bytes_renders_on_agg_and_closes_the_figure():
    plt = plot.pyplot()
    fig, ax = plot.subplots(figsize=(2.0, 1.0))
    ax.plot([0, 1], [1, 0])
    data = plot.png_bytes(fig, dpi=50)
    assert plt.get_backend().lower() == "agg"
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    assert int.from_bytes(data[16:20], "big") == 100  # width in pixels: 2 in at 50 dpi
    assert fig.number not in plt.get_fignums()


def test_save_figure_refuses_to_overwrite_without_force(tmp_path):
    path = tmp_path / "a.png"
    figures = [plot.subplots()[0] for _ in range(3)]
    plot.save_figure(figures[0], path)
    with pytest.raises(FileExistsError):
        plot.save_figure(figures[1], path)
    assert plot.save_figure(figures[2], path, force=True) == path
    assert not {fig.number for fig in figures} & set(plot.pyplot().get_fignums())


def test_identification_figures_keep_their_resolution():
    data = identify_plots.loss_png([3.0, 2.0, 1.0])
    assert int.from_bytes(data[16:20], "big") == 5 * identify_plots.DPI  # 5 in wide at 110 dpi


# -- what the figures show, read off their matplotlib objects ----------------------------------


@pytest.fixture
def figures(monkeypatch):
    """The figures the fit's and the Monte-Carlo's plot functions make, in order, left open:
    `[(figure, dpi)]` (rendering and writing are replaced by a stand-in)."""
    kept = []
    monkeypatch.setattr(identify_plots, "png_bytes", lambda fig, dpi: kept.append((fig, dpi)) or b"")
    monkeypatch.setattr(
        mc_plots, "save_figure", lambda fig, path, force, dpi: kept.append((fig, dpi)) or path
    )
    yield kept
    for fig, _ in kept:
        plot.pyplot().close(fig)


def test_fit_figures_show_each_channel_its_noise_band_and_the_loss(figures):
    """Two sections: rows are sections, columns lengths then curvatures."""
    t = np.linspace(0.0, 0.4, 5)
    measured = np.arange(20.0).reshape(5, 4)
    noise = np.array([0.1, 0.2, 0.3, 0.4])
    identify_plots.trajectories_png(t, measured, measured + 0.5, "fit of a.csv")
    identify_plots.residuals_png(t, measured - 7.0, noise, "residuals of a.csv")
    identify_plots.loss_png([3.0, 2.0, 1.0])
    (fit, fit_dpi), (residuals, residuals_dpi), (loss, loss_dpi) = figures
    assert fit_dpi == residuals_dpi == loss_dpi == identify_plots.DPI
    names = ["d1 [m]", "d2 [m]", "kappa1 [1/m]", "kappa2 [1/m]"]
    for j, name in enumerate(names):
        dots, line = fit.axes[2 * (j % 2) + j // 2].get_lines()
        np.testing.assert_array_equal(dots.get_xydata(), np.stack([t, measured[:, j]], 1))
        np.testing.assert_array_equal(line.get_xydata(), np.stack([t, measured[:, j] + 0.5], 1))
        ax = residuals.axes[2 * (j % 2) + j // 2]
        (points,) = ax.get_lines()
        np.testing.assert_array_equal(points.get_xydata(), np.stack([t, measured[:, j] - 7.0], 1))
        (band,) = ax.patches
        np.testing.assert_allclose(
            [band.get_y(), band.get_y() + band.get_height()], [-2 * noise[j], 2 * noise[j]]
        )
        assert fit.axes[2 * (j % 2) + j // 2].get_ylabel() == ax.get_ylabel() == name
    for figure, title in ((fit, "fit of a.csv"), (residuals, "residuals of a.csv")):
        assert [ax.get_xlabel() for ax in figure.axes] == ["", "", "t [s]", "t [s]"]
        assert figure.get_suptitle() == title
        np.testing.assert_allclose(figure.get_size_inches(), [11.0, 2.2 * 2 + 0.8])
    assert [text.get_text() for text in fit.axes[0].get_legend().get_texts()] == ["measured", "simulated"]
    assert all(ax.get_legend() is None for ax in fit.axes[1:])
    np.testing.assert_allclose(loss.get_size_inches(), [5.0, 3.5])
    (ax,) = loss.axes
    np.testing.assert_array_equal(ax.get_lines()[0].get_xydata(), [[0, 3.0], [1, 2.0], [2, 1.0]])
    assert (ax.get_yscale(), ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) == (
        "log", "iteration", "weighted sum of squares", "output-error loss"
    )  # fmt: skip


def test_observation_figure_has_a_panel_per_axis_in_mm_and_rad(figures):
    """Markers and a tip angle: x and z panels in mm, the angle in rad, each coordinate's
    measured dots and predicted line on its own axis's panel, named in the legend."""
    t = np.linspace(0.0, 0.4, 5)
    names = ("m1_x", "m1_z", "tip_x", "tip_z", "tip_theta")
    measured = np.arange(25.0).reshape(5, 5)
    identify_plots.observations_png(t, names, measured, measured + 0.5, "prediction of b.csv")
    ((fig, dpi),) = figures
    assert dpi == identify_plots.DPI and len(fig.axes) == 3
    for ax, axis, unit, columns, scale in zip(fig.axes, "xz", ("mm", "mm"), ((0, 2), (1, 3)), (1e3, 1e3)):
        assert ax.get_ylabel() == f"{axis} [{unit}]"
        lines = ax.get_lines()
        for k, j in enumerate(columns):
            np.testing.assert_array_equal(lines[2 * k].get_xydata(), np.stack([t, scale * measured[:, j]], 1))
            np.testing.assert_array_equal(
                lines[2 * k + 1].get_xydata(), np.stack([t, scale * (measured[:, j] + 0.5)], 1)
            )
        assert [text.get_text() for text in ax.get_legend().get_texts()] == [names[j] for j in columns]
    (dots, line) = fig.axes[2].get_lines()
    np.testing.assert_array_equal(dots.get_xydata(), np.stack([t, measured[:, 4]], 1))
    np.testing.assert_array_equal(line.get_xydata(), np.stack([t, measured[:, 4] + 0.5], 1))
    assert fig.axes[2].get_ylabel() == "theta [rad]" and fig.axes[2].get_xlabel() == "t [s]"
    assert fig.axes[0].get_title() == "prediction of b.csv"
    np.testing.assert_allclose(fig.get_size_inches(), [9.0, 9.0])


def result_with_tip():
    """One section, 6 times, levels 0.1 0.25 0.3 0.5 0.75 0.9 (0.3 has no partner), an
    end-of-run histogram of 80 inner bins; every statistic distinct."""
    T, C = 6, 4
    t = np.linspace(0.0, 0.5, T)
    base = np.arange(T * C, dtype=float).reshape(T, C)
    levels = (0.1, 0.25, 0.3, 0.5, 0.75, 0.9)
    counts = np.arange(C * 82).reshape(C, 82) % 7
    edges = np.cumsum(np.ones((C, 83)), axis=1) + np.arange(C)[:, None]
    return MonteCarloResult(
        t=t, channels=("d1", "kappa1", "tip_x", "tip_z"), n_samples=5, n_ok=4, failures={"nonfinite": 1},
        failed_samples=(3,), mean=base + 0.5, std=base, min=base - 9, max=base + 9, quantiles=levels,
        quantile_values=np.stack([base + 2 * k for k in range(len(levels))]), bin_width=base,
        hist_lo=base, hist_hi=base + 1, final_counts=counts, final_edges=edges, settings={},
        first_failures=(),
    )  # fmt: skip


def test_coarse_histogram_merges_inner_bins_and_keeps_the_open_ends():
    """5 inner bins shown as about 2: groups of 3 (the last group the remaining 2)."""
    edges, counts = mc_plots._coarse(np.arange(8.0), np.array([1, 2, 3, 4, 5, 6, 7]), 2)
    np.testing.assert_array_equal(edges, [0.0, 1.0, 4.0, 6.0, 7.0])
    np.testing.assert_array_equal(counts, [1, 9, 11, 7])
    edges, counts = mc_plots._coarse(np.arange(5.0), np.array([1, 2, 3, 4]), 40)
    np.testing.assert_array_equal(edges, np.arange(5.0))
    np.testing.assert_array_equal(counts, [1, 2, 3, 4])


def test_monte_carlo_figures_show_the_bands_the_tip_path_and_the_histograms(figures, tmp_path):
    result = result_with_tip()
    q = result.quantile
    mc_plots.write_plots(result, tmp_path, histograms=["kappa1", "tip_z"])
    (envelopes, dpi), (tip, _), (histograms, _) = figures
    assert dpi == 110 and [len(f.axes) for f, _ in figures] == [6, 1, 2]
    sizes = [f.get_size_inches() for f, _ in figures]
    np.testing.assert_allclose(sizes, [[3.2 * 2, 7.5], [5.5, 4.5], [3.4 * 2, 3.2]])
    grid = [envelopes.axes[i] for i in (0, 2, 4, 5)]  # (3, 2) axes: one section, then the tip
    assert [ax.get_visible() for ax in envelopes.axes] == [True, False, True, False, True, True]
    assert envelopes.get_suptitle() == "4 of 5 rollouts ok"
    assert [ax.get_xlabel() for ax in envelopes.axes[4:]] == ["t (s)", "t (s)"]
    for c, (ax, unit) in enumerate(zip(grid, ["m", "1/m", "m", "m"])):
        assert (ax.get_title(), ax.get_ylabel()) == (result.channels[c], unit)
        wide, narrow = ax.collections  # the bands 0.1-0.9 and 0.25-0.75, widest first
        for band, (lo, hi) in ((wide, (0.1, 0.9)), (narrow, (0.25, 0.75))):
            y = band.get_paths()[0].vertices[:, 1]
            assert set(y) == set(q(lo)[:, c]) | set(q(hi)[:, c]) and band.get_label() == f"{lo:g}-{hi:g}"
        assert wide.get_alpha() < narrow.get_alpha()
        median, mean = ax.get_lines()
        np.testing.assert_array_equal(median.get_xydata(), np.stack([result.t, q(0.5)[:, c]], 1))
        np.testing.assert_array_equal(mean.get_xydata(), np.stack([result.t, result.mean[:, c]], 1))
    assert [text.get_text() for text in grid[0].get_legend().get_texts()] == [
        "0.1-0.9", "0.25-0.75", "median", "mean"
    ]  # fmt: skip
    (ax,) = tip.axes
    paths = [line.get_xydata() for line in ax.get_lines()]
    for k, level in enumerate((0.1, 0.9, 0.25, 0.75, 0.5)):
        np.testing.assert_array_equal(paths[k], q(level)[:, 2:])
    np.testing.assert_array_equal(paths[5], result.mean[:, 2:])
    boxes = [(box.get_x(), box.get_y(), box.get_width(), box.get_height()) for box in ax.patches]
    low, high = q(0.1)[1:, 2:], q(0.9)[1:, 2:]  # at samples 1 to 5 of 6
    np.testing.assert_array_equal(boxes, np.concatenate([low, high - low], 1))
    assert [text.get_text() for text in ax.texts] == [f"{s:g} s" for s in result.t[1:]]
    np.testing.assert_array_equal([text.xy for text in ax.texts], high)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("tip x (m)", "tip z (m)")
    for ax, c, unit in zip(histograms.axes, (1, 3), ("1/m", "m")):
        (stairs,) = ax.patches
        values, edges, _ = stairs.get_data()
        shown = mc_plots._coarse(result.final_edges[c], result.final_counts[c], 40)
        np.testing.assert_array_equal(edges, shown[0])
        np.testing.assert_array_equal(values, shown[1])
        assert len(values) == 42 and ax.get_xlabel() == f"{result.channels[c]} at t = 0.5 s ({unit})"
    assert [ax.get_ylabel() for ax in histograms.axes] == ["rollouts", ""]
    with pytest.raises(ValueError, match=r"histograms: unknown channels \['tip_y'\]"):
        mc_plots.write_plots(result, tmp_path, histograms=["tip_y"])
