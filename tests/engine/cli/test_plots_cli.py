"""PNG plots and the analyze / predict / calibrate commands."""

import argparse
import io
import json

import httpx
import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest
from floclab.engine import laws
from floclab.engine.analysis import observables
from floclab.engine.calibration import fit as calibration_fit
from floclab.engine.cli import analysis as cli_analysis
from floclab.engine.dem.scene import Scene
from floclab.engine.plots import figures as engine_figures

PNG = b"\x89PNG\r\n\x1a\n"
TRAN = [
    "--G",
    "50",
    "--c-mg-l",
    "50",
    "--D-p-um",
    "5",
    "--rho-p",
    "2650",
    "--rho-f",
    "1000",
    "--mu",
    "1e-3",
    "--a1",
    "500",
    "--a2",
    "35",
]


def parser():
    p = argparse.ArgumentParser(prog="floclab")
    cli_analysis.register(p.add_subparsers(dest="command", required=True))
    return p


def run(argv):
    args = parser().parse_args(argv)
    out, err = io.StringIO(), io.StringIO()
    code = args.func(args, out=out, err_out=err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def summary(helpers):
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 200.0 + 1e-9, 0.5)
    n_f = helpers.synthetic_nf(t, 100, 20, -0.1, 1.0, rng, 100)
    res = helpers.make_result(n_f, t, Scene(N=100, D=0.1, St=0.5, Co=0.005), rng)
    return res, observables.summarize(res)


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


def test_analyze_results_table_and_plots(summary, tmp_path):
    res, s = summary
    out = io.StringIO()
    rep = cli_analysis.analyze_results([res, res], ["a", "b"], plot_dir=tmp_path, out=out)
    text = out.getvalue()
    assert "N_f,min" in text and f"{s['n_f_min']:.6g}" in text and "ensemble of 2 runs" in text
    assert rep["ensemble"]["n_f_min"]["std"] == 0.0
    assert (tmp_path / "a_nf.png").read_bytes()[:8] == PNG
    assert (tmp_path / "b_fsd.png").read_bytes()[:8] == PNG


def test_analyze_command_on_an_h5md_file(summary, tmp_path):
    h5md = pytest.importorskip("floclab.engine.io.h5md")
    res, s = summary
    path = tmp_path / "run.h5md"
    h5md.write_result(res, path)
    code, out, err = run(["analyze", str(path), "--json"])
    assert code == 0, err
    again = json.loads(out)["runs"]["run"]
    assert again["n_f_min"] == pytest.approx(s["n_f_min"], rel=1e-12)
    assert again["b"] == pytest.approx(s["b"], rel=1e-9)
    code, out, err = run(["analyze", str(tmp_path / "missing.h5")])
    assert code == 2 and "error" in err


def test_predict_command_local(tmp_path):
    code, out, _ = run(["predict", *TRAN, "--t", "0", "600", "3600", "--plot-dir", str(tmp_path)])
    assert code == 0
    assert "D_f,eq [um]" in out and "Co" in out
    direct = laws.predict(
        {
            "physical": {"G": 50, "c": 0.05, "D_p": 5e-6, "rho_p": 2650, "rho_f": 1000, "mu": 1e-3},
            "a1": 500,
            "a2": 35,
            "t": [0, 600, 3600],
        }
    )
    assert f"{direct['D_f_eq_um']:.6g}" in out
    assert (tmp_path / "predict.png").read_bytes()[:8] == PNG
    # the same from a JSON file
    f = tmp_path / "req.json"
    f.write_text(json.dumps({"physical": {"G": 50, "c": 0.05, "D_p": 5e-6}, "t": [0, 60]}))
    code, out, _ = run(["predict", "--json-file", str(f), "--json"])
    assert code == 0 and json.loads(out)["t_s"] == [0, 60]


def test_predict_command_names_bad_fields():
    code, _, err = run(["predict", "--G", "50", "--c", "0.05", "--D-p", "5"])
    assert code == 2 and "physical.D_p" in err


def test_predict_command_server(monkeypatch):
    """--server goes through the service's client (the engine speaks no HTTP)."""
    from floclab.service.cli.main import build_parser

    seen = {}

    def fake_post(self, url, json=None, headers=None):
        seen["url"], seen["json"] = str(self.base_url.join(url)), json
        outputs = laws.predict(json["inputs"])
        return httpx.Response(200, json=outputs, request=httpx.Request("POST", seen["url"]))

    def run_floclab(argv):
        args = build_parser().parse_args(argv)
        out, err = io.StringIO(), io.StringIO()
        return args.func(args, out=out, err_out=err), out.getvalue(), err.getvalue()

    monkeypatch.setattr(httpx.Client, "post", fake_post)
    code, out, err = run_floclab(["predict", *TRAN, "--server", "http://example.test/", "--json"])
    assert code == 0, err
    assert seen["url"] == "http://example.test/processes/predict/execution"
    assert seen["json"]["inputs"]["physical"]["D_p"] == pytest.approx(5e-6)
    assert json.loads(out)["D_f_eq_um"] == pytest.approx(89.0, rel=0.03)

    def failing_post(self, url, json=None, headers=None):
        problem = {
            "title": "invalid input",
            "errors": [{"field": "inputs.physical.G", "message": "bad"}],
        }
        return httpx.Response(422, json=problem, request=httpx.Request("POST", "http://x/"))

    monkeypatch.setattr(httpx.Client, "post", failing_post)
    code, _, err = run_floclab(["predict", *TRAN, "--server", "http://example.test"])
    assert code == 2 and "server answered 422: inputs.physical.G: bad" in err
    # the engine's parser alone has no client: it says so instead of trying
    code, _, err = run(["predict", *TRAN, "--server", "http://example.test"])
    assert code == 2 and "service's command line" in err


def test_calibrate_command(tmp_path):
    code, out, err = run(["calibrate", "--model", "all", "--lab-data", "--plot-dir", str(tmp_path)])
    assert code == 0, err
    for model in ("winterwerp", "kuprenas", "paper"):
        assert model in out
    assert (tmp_path / "calibration.png").read_bytes()[:8] == PNG
    # a CSV series
    lab = calibration_fit.load_lab_series()
    f = tmp_path / "series.csv"
    f.write_text("t_s,D_um\n" + "\n".join(f"{t},{d}" for t, d in zip(lab["t_s"], lab["D50_um"])))
    code, out, err = run(
        [
            "calibrate",
            "--model",
            "paper",
            "--csv",
            str(f),
            "--G",
            "35",
            "--c",
            "0.05",
            "--D-p",
            "7e-6",
            "--rho-p",
            "2500",
            "--n-f",
            "2.5",
            "--t0",
            "60",
            "--D0",
            "20e-6",
            "--json",
        ]
    )
    assert code == 0, err
    ref = calibration_fit.calibrate({"model": "paper", "use_lab_data": True})
    assert json.loads(out)[0]["coefficients"]["a1"] == pytest.approx(
        ref["coefficients"]["a1"], rel=1e-6
    )
    code, _, err = run(["calibrate", "--model", "paper", "--csv", str(f)])
    assert code == 2 and "G" in err


def test_bench_laws_reports_what_it_computed():
    """`floclab bench laws` times the law and the calibration it names (it prints the
    throughput; no timing is asserted here): its figures are those of the direct calls."""
    from floclab.engine.bench import laws as bench_laws

    rep = bench_laws.run(points=2000, repeat=2, model="paper", seed=3)
    law = rep["law"]
    direct = laws.predict_physical_arrays(n_f=2.0, a1=500.0, a2=35.0, **bench_laws._inputs(2000, 3))
    assert law["points"] == 2000
    assert law["median_D_f_eq_um"] == pytest.approx(np.median(direct["D_f_eq_um"]), rel=1e-12)
    assert law["points_per_s"] == pytest.approx(law["points"] / law["wall_s"])
    (cal,) = rep["calibration"]
    ref = calibration_fit.calibrate({"model": "paper", "use_lab_data": True})
    assert cal["model"] == "paper"
    assert cal["coefficients"] == pytest.approx(ref["coefficients"], rel=1e-9)
    assert cal["residual_rms_um"] == pytest.approx(ref["residual_rms_um"], rel=1e-9)
    with pytest.raises(ValueError, match="points must be >= 1"):
        bench_laws.run(points=0)
