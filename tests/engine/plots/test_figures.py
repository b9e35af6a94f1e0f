"""The figures of floclab.engine.plots.figures draw what they are given.

Each plot function is called on known data and the matplotlib Figure it rendered
is read back (its lines, bars and points against the inputs), and the PNG is
checked for the colours of what it should show. The ``summary`` fixture (a
synthetic run and its summary) is tests/engine/conftest.py's.
"""

import io

import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest
from floclab.engine import laws
from floclab.engine.calibration import fit as calibration_fit
from floclab.engine.plots import figures as engine_figures

PNG = b"\x89PNG\r\n\x1a\n"


def _is_png(data):
    return data[:8] == PNG and len(data) > 5000


@pytest.fixture
def figures(monkeypatch):
    """The matplotlib Figures the plot functions render (their PNG is still made)."""
    seen = []
    render = engine_figures._png

    def capture(fig, path):
        seen.append(fig)
        return render(fig, path)

    monkeypatch.setattr(engine_figures, "_png", capture)
    return seen


def _drawn_pixels(png: bytes, rgb: tuple[float, float, float], tol: float = 0.08) -> int:
    """Pixels of the rendered PNG within ``tol`` of the colour ``rgb`` (0-1 floats)."""
    image = matplotlib.image.imread(io.BytesIO(png))[..., :3]
    return int(np.sum(np.all(np.abs(image - np.asarray(rgb)) <= tol, axis=-1)))


def _line(ax, label_start: str):
    lines = [line for line in ax.get_lines() if str(line.get_label()).startswith(label_start)]
    assert len(lines) == 1, [line.get_label() for line in ax.get_lines()]
    return lines[0]


def _law_records(n, seed):
    rng = np.random.default_rng(seed)
    recs = []
    for _ in range(n):
        x = dict(
            St=float(rng.uniform(0.05, 5)),
            Co=float(rng.uniform(1e-3, 0.02)),
            D=float(rng.uniform(0.04, 0.1)),
            phi=float(rng.uniform(0.005, 0.09)),
            rho_s=float(rng.uniform(1, 3)),
            W=float(rng.uniform(0, 2)),
        )
        recs.append(
            dict(
                x,
                N=1e6,
                n_f_min=1e6 / float(laws.n_max(**x)) * rng.uniform(0.8, 1.2),
                b=float(laws.b_coefficient(**x)) * rng.uniform(0.8, 1.2),
            )
        )
    return recs


def test_nf_plot_draws_the_series_and_its_fit(summary, tmp_path, figures):
    _, s = summary
    png = engine_figures.plot_nf(s["t"], s["n_f"], s["fit"], path=tmp_path / "nf.png")
    assert _is_png(png) and (tmp_path / "nf.png").read_bytes() == png
    (ax,) = figures[-1].axes
    data = _line(ax, "simulation")
    np.testing.assert_array_equal(data.get_xdata(), s["t"])
    np.testing.assert_array_equal(data.get_ydata(), s["n_f"])
    fit = _line(ax, "fit:")
    y = np.asarray(fit.get_ydata())
    assert y[0] == pytest.approx(s["fit"]["n_f_int"], rel=1e-9)
    assert y[-1] == pytest.approx(s["fit"]["n_f_min"], rel=0.02)  # t_end >> 1/|b|
    # and the PNG shows them: the fit (C3 red) spans the axes (about 950 pixels;
    # its legend swatch alone is about 50), the 401 points are grey 0.3 (about 2600
    # pixels; the anti-aliased text of an empty plot has about 350 of that grey)
    assert _drawn_pixels(png, matplotlib.colors.to_rgb("C3")) > 300
    assert _drawn_pixels(png, (0.3, 0.3, 0.3)) > 1000


def test_size_distribution_plot_draws_the_histogram(summary, figures):
    _, s = summary
    fsd = s["size_distribution"]
    assert _is_png(engine_figures.plot_size_distribution(fsd))
    (ax,) = figures[-1].axes
    heights = [bar.get_height() for bar in ax.patches]
    np.testing.assert_allclose(heights, fsd["pdf"])
    assert sum(heights) == pytest.approx(1.0)
    model = np.asarray(_line(ax, "log-normal").get_ydata())
    assert np.all(model >= 0) and model.sum() <= 1.0 + 1e-9


def test_law_deviation_plot_draws_every_kept_run(figures):
    recs = _law_records(30, seed=1)
    law = laws.refit_law(recs, n_boot=10)
    assert _is_png(engine_figures.plot_law_deviation(law, recs))
    axes = figures[-1].axes
    assert len(axes) == 2
    cols = laws.records_to_columns(recs)
    keep_n, keep_b, _ = laws.exclusion_masks(cols)
    simulated = {0: cols["N"] / cols["n_f_min"], 1: -cols["b"]}
    for i, keep in ((0, keep_n), (1, keep_b)):
        points = [line for line in axes[i].get_lines() if line.get_marker() in ("o", "s")]
        x = np.concatenate([line.get_xdata() for line in points])
        assert x.size == int(keep.sum()) == 30
        np.testing.assert_allclose(np.sort(x), np.sort(simulated[i][keep]))


def test_calibration_and_prediction_plots_draw_their_curves(figures):
    cal = calibration_fit.calibrate({"model": "paper", "use_lab_data": True})
    assert _is_png(engine_figures.plot_calibration([cal]))
    (ax,) = figures[-1].axes
    np.testing.assert_allclose(_line(ax, "measured").get_ydata(), cal["measured"]["D_um"])
    np.testing.assert_allclose(_line(ax, "paper").get_ydata(), cal["fitted"]["D_um"])
    pred = laws.predict({"physical": {"G": 50, "c": 0.05, "D_p": 5e-6}})
    assert _is_png(engine_figures.plot_prediction(pred))
    (ax,) = figures[-1].axes
    curve = ax.get_lines()[0]
    np.testing.assert_allclose(curve.get_xdata(), pred["t_s"])
    np.testing.assert_allclose(curve.get_ydata(), pred["D_f_um"])
