"""The analyze / predict / calibrate commands (floclab.engine.cli.analysis).

The figures they draw are tested in tests/engine/plots/test_figures.py; the
``summary`` fixture (a synthetic run and its summary) is tests/engine/conftest.py's.
"""

import argparse
import io
import json

import httpx
import pytest
from floclab.engine import laws
from floclab.engine.calibration import fit as calibration_fit
from floclab.engine.cli import analysis as cli_analysis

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
