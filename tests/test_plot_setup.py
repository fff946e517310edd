"""The one matplotlib set-up (`jaxsoft.plot`) that every figure module goes through."""

import pytest

from jaxsoft import plot
from jaxsoft.identify import plots as identify_plots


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
