"""The surrogate's choices measured: quick cross-validation of variants of floclab's law.

docs/analysis.md "floclab's law", "Choices measured" and "Where it still fails"
(the learning curve). Folds by campaign design point as
floclab.engine.laws.validation.cross_validate (the same permutation); in each
fold the closed form (Tobit, no bootstrap) and the process are refitted, the
process with its own hyperparameters, so the figures sit a point or two below
the shipped law's, whose validation holds the full fit's hyperparameters.
Run it through /work/tools/cpu-run (about 7 s per variant on one core):

    python docs/scripts/law_choices.py cv [--window] [VARIANT ...]
    python docs/scripts/law_choices.py curve [--window] [--all-points]
    python docs/scripts/law_choices.py diag [--window]

``--window``: judge against every run's window mean instead of its
equilibrium estimate (the capped runs' free-fit asymptotes); ``curve``: the
held-out share at W < 1/pi training with 50 / 75 / 100 % of that region's
campaign points (``--all-points``: of all campaign points), four subsamples
each, the test folds unchanged; ``diag``: the seed scatter of one run and the
process's error at a held-out point, and the share if that error were halved
or removed.
"""

from __future__ import annotations

import argparse
import math
import warnings

import numpy as np
from floclab.engine.campaign.design import read_records_csv
from floclab.engine.io import shipped
from floclab.engine.laws import equilibrium, validation
from floclab.engine.laws import floclab_form as ff
from floclab.engine.laws.surrogate import matrix_features
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as Const

LOGS = ("ln St", "ln Co", "ln D", "ln phi", "ln rho_s")
SQRT = (*LOGS, "(W - 1/pi)+", "sqrt((1 - pi W)+)")
LINEAR = (*LOGS, "(W - 1/pi)+", "(1 - pi W)+")
#: name -> (kernel, features, known seed variance, censored points, closed form under it,
#: target of a design point)
VARIANTS = {
    "rbf-sqrt-white": ("rbf", SQRT, False, "tobit", True, "mean N_f"),
    "matern52-sqrt": ("matern52", SQRT, False, "tobit", True, "mean N_f"),
    "matern32-sqrt": ("matern32", SQRT, False, "tobit", True, "mean N_f"),
    "matern32-linear": ("matern32", LINEAR, False, "tobit", True, "mean N_f"),
    "shipped": ("matern32", LINEAR, True, "tobit", True, "mean N_f"),
    "shipped-bound": ("matern32", LINEAR, True, "bound", True, "mean N_f"),
    "shipped-no-form": ("matern32", LINEAR, True, "tobit", False, "mean N_f"),
    "shipped-mean-log": ("matern32", LINEAR, True, "tobit", True, "mean ln"),
}
REGIONS = ("all", "St < 1/4", "St >= 1/4", "W < 1/pi", "W >= 1/pi", "N < 10", "10 <= N < 50")
REGIONS += ("N >= 50",)


def _records(name: str) -> list[dict]:
    rows = read_records_csv(shipped.data_path(name))[0]
    return [r for r in rows if r.get("n_f_min") is not None]


def _kernel(kind: str, d: int):
    shape = RBF(np.ones(d), (1e-2, 1e2))
    if kind.startswith("matern"):
        shape = Matern(np.ones(d), (1e-2, 1e2), nu=1.5 if kind == "matern32" else 2.5)
    return Const(1.0, (1e-3, 1e2)) * shape + WhiteKernel(0.1, (1e-4, 1.0))


def _points(runs, forms, censored: str, target: str):
    """Per design point with a value: first run's index, target, seed variance, runs."""
    y = runs.log_n_max
    if censored == "tobit":
        imp = ff.tobit_impute(forms["mu"], forms["sigma"], runs.censor, np.log(runs.N))
        y = np.where(runs.censor == 0, y, imp)
    rows = []
    for j in range(runs.n_points):
        idx = np.flatnonzero(runs.point == j)
        yj = y[idx]
        if target == "mean ln":
            t = float(yj.mean())
        else:
            t = math.log(runs.N[idx[0]] / float(np.mean(runs.N[idx[0]] / np.exp(yj))))
        rows.append((idx[0], t, float(np.var(yj, ddof=1)) if yj.size > 1 else math.nan, yj.size))
    return rows


def _fit_predict(v, train, test_inputs, test_N):
    kind, names, known, censored, with_form, target = v
    forms = ff.fit_closed_forms(train, n_boot=0)
    rows = _points(train, forms, censored, target)
    first = np.array([r[0] for r in rows])
    logs = ff.logs_of({k: c[first] for k, c in train.inputs.items()})
    F = matrix_features(np.column_stack([logs[k] for k in ff.INPUTS]), names)
    y = np.array([r[1] for r in rows])
    if with_form:
        y = y - forms["n_max"].log_value(logs)
    center, scale = F.mean(0), np.where(F.std(0) > 1e-12, F.std(0), 1.0)
    ym, ys = y.mean(), y.std()
    alpha = 1e-10
    if known:  # each point's mean: the pooled run variance over its runs
        var = np.array([r[2] for r in rows])
        alpha = np.nanmean(var) / np.array([r[3] for r in rows]) / ys**2 + 1e-10
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gp = GaussianProcessRegressor(_kernel(kind, F.shape[1]), alpha=alpha, random_state=0)
        gp.fit((F - center) / scale, (y - ym) / ys)
    lt = ff.logs_of(test_inputs)
    Ft = matrix_features(np.column_stack([lt[k] for k in ff.INPUTS]), names)
    pred = gp.predict((Ft - center) / scale) * ys + ym
    if with_form:
        pred = pred + forms["n_max"].log_value(lt)
    return np.clip(pred, 0.0, np.log(test_N))


def cross_validate(v, *, window=False, keep=1.0, sub=0, region="W < 1/pi", folds=5, seed=0):
    """Held-out ln N_max of every campaign run (and the runs' estimates)."""
    records, oat = _records(shipped.RECORDS), _records(shipped.OAT_RECORDS)
    runs = equilibrium.run_estimates(records, correct=not window)
    perm = np.random.default_rng(seed).permutation(runs.n_points)
    fold_of = np.empty(runs.n_points, dtype=int)
    fold_of[perm] = np.arange(runs.n_points) % folds
    fold = fold_of[runs.point]
    pred = np.empty(runs.N.shape)
    for f in range(folds):
        test = fold == f
        train = ~test
        if keep < 1.0:  # the learning curve: a share of the region's training points only
            inside = validation.REGIONS[region](runs.inputs, runs.N)
            pts = np.unique(runs.point[train & inside])
            rng = np.random.default_rng(1000 * sub + f)
            drop = rng.choice(pts, int(round((1 - keep) * pts.size)), replace=False)
            train &= ~np.isin(runs.point, drop)
        kept = [r for r, k in zip(records, train) if k] + oat
        fitted = equilibrium.run_estimates(kept, correct=not window)
        x = {k: c[test] for k, c in runs.inputs.items()}
        pred[test] = _fit_predict(v, fitted, x, runs.N[test])
    return pred, runs


def _line(fig) -> str:
    return " ".join(f"{100 * fig[r]['share_within_30pct']:5.1f}" for r in REGIONS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("cv", "curve", "diag"))
    ap.add_argument("variants", nargs="*")
    ap.add_argument("--window", action="store_true")
    ap.add_argument("--all-points", action="store_true")
    a = ap.parse_intermixed_args()
    print("within +-30 %:", " | ".join(REGIONS), "(window means)" if a.window else "(estimates)")
    if a.what == "cv":
        for name in a.variants or list(VARIANTS):
            pred, runs = cross_validate(VARIANTS[name], window=a.window)
            print(
                f"{name:18s}", _line(validation.figures(pred, runs.log_n_max, runs.inputs, runs.N))
            )
    elif a.what == "curve":
        region = "all" if a.all_points else "W < 1/pi"
        for keep in (0.5, 0.75, 1.0):
            shares = []
            for sub in range(4) if keep < 1 else [0]:
                pred, runs = cross_validate(
                    VARIANTS["shipped"], window=a.window, keep=keep, sub=sub, region=region
                )
                fig = validation.figures(pred, runs.log_n_max, runs.inputs, runs.N)
                shares.append([fig[r]["share_within_30pct"] for r in ("all", "W < 1/pi")])
            m, s = 100 * np.mean(shares, 0), 100 * np.std(shares, 0)
            print(
                f"{keep:.0%} of the {region} points: all {m[0]:.1f} +- {s[0]:.1f}, "
                f"W < 1/pi {m[1]:.1f} +- {s[1]:.1f}"
            )
    else:
        pred, runs = cross_validate(VARIANTS["shipped"], window=a.window)
        y, err, var, n = runs.log_n_max, [], [], []
        for j in range(runs.n_points):
            m = (runs.point == j) & (runs.censor == 0)
            if m.sum() > 1:
                err.append(pred[m].mean() - y[m].mean())
                var.append(np.var(y[m], ddof=1))
                n.append(m.sum())
        e, v, k = map(np.asarray, (err, var, n))
        model = math.sqrt(max(np.mean(e**2) - np.mean(v / k), 0.0))
        print(
            f"seed sd of one run {math.sqrt(v.mean()):.3f}; process error at a held-out "
            f"point {model:.3f}"
        )
        for shrink in (1.0, 0.5, 0.0):
            ok = []
            for j in range(runs.n_points):
                m = runs.point == j
                if m.sum() < 2:
                    continue
                ym = y[m].mean()
                dev = (y[m] - ym) * math.sqrt(m.sum() / (m.sum() - 1))
                ok.extend(np.abs(np.exp(shrink * (pred[m].mean() - ym) - dev) - 1) <= 0.3)
            print(f"  the process's error x {shrink}: {100 * np.mean(ok):.1f} % within +-30 %")


if __name__ == "__main__":
    main()
