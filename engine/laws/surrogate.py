"""floclab's surrogate: a Gaussian process over the design points on top of the closed form.

docs/analysis.md "floclab's law". Inside the campaign's design the closed
form (engine.laws.floclab_form: a power law with its regimes) leaves a
residual that no product form captures; a Gaussian process (anisotropic
Matern 3/2 kernel, or the squared-exponential of laws fitted before it, plus
white noise; hyperparameters by maximum likelihood with scikit-learn at fit
time) over the design points models that residual of ln N_max (and of
ln|b|). A prediction is

* inside the design's range: closed form + the process's mean, with the
  process's predictive variance (of the ensemble mean, and of one run with
  the fitted seed noise added);
* outside it (the extrapolation rule): the closed form + the process's
  residual at the nearest point of the range (each input clipped into its
  range). The closed form is a power law within each regime and its regime
  changes (St = 1/4, W = 1/pi) lie inside the range, so this continues the
  prediction at the edge with the closed form's exponents of the edge's
  regime. Its variance: the process's at the edge plus the bootstrap
  variance (over design points) of the closed form's change from the edge.

Evaluation is plain numpy from the stored (JSON) parameters: the Cholesky
factor is rebuilt once per process, so no pickled model is shipped and a
prediction costs a kernel row and one triangular solve.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from floclab.engine.laws.power_law import INPUTS, PowerLaw
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr
from scipy import linalg

#: below St = 1/4 particles are trapped in the cells (docs/model.md), above they cross them
ST_TRAP = 0.25
#: above W = 1/pi settling beats the cell's largest upward velocity: nothing stays in a cell
W_RETAIN = 1.0 / math.pi
#: the surrogate's features of the law's inputs, in order: ln inputs, then the regimes of W
#: (how far above 1/pi; how far below it, linear: held out, the linear (1 - pi W)+ put 7
#: points more of the W < 1/pi runs within +-30 % than its square root, which laws fitted
#: before 2026-12-22 14:10 use and which :func:`features` still evaluates)
FEATURES = ("ln St", "ln Co", "ln D", "ln phi", "ln rho_s", "(W - 1/pi)+", "(1 - pi W)+")
#: the raw inputs whose range bounds the design
RANGE_KEYS = ("St", "Co", "D", "phi", "rho_s", "W")
#: two-sided 95 % normal quantile
Z95 = 1.959963984540054
#: an ln-input this close to the range's bound is inside (rounding at a bound)
_RANGE_TOL = 1e-9

#: each feature of the (n, 6) matrix X of ln-inputs (engine.laws.INPUTS order) and W
_FEATURE_OF = {
    "ln St": lambda X, w: X[:, 0],
    "ln Co": lambda X, w: X[:, 1],
    "ln D": lambda X, w: X[:, 2],
    "ln phi": lambda X, w: X[:, 3],
    "ln rho_s": lambda X, w: X[:, 4],
    "(W - 1/pi)+": lambda X, w: np.maximum(w - W_RETAIN, 0.0),
    "(1 - pi W)+": lambda X, w: np.maximum(1.0 - math.pi * w, 0.0),
    "sqrt((1 - pi W)+)": lambda X, w: np.sqrt(np.maximum(1.0 - math.pi * w, 0.0)),
}


def log_matrix(logs: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 6) ln-inputs (engine.laws.INPUTS order, inputs broadcast and flattened)."""
    cols = [np.asarray(logs[k], dtype=float) for k in INPUTS]
    if any(c.shape != cols[0].shape for c in cols):
        cols = list(np.broadcast_arrays(*cols))
    X = np.empty((cols[0].size, len(cols)))
    for j, c in enumerate(cols):
        X[:, j] = c.ravel()
    return X


def matrix_features(X: np.ndarray, names: Sequence[str] = FEATURES) -> np.ndarray:
    """(n, len(names)) features of the ln-input matrix X (:func:`log_matrix`)."""
    w = np.expm1(X[:, 5])
    try:
        return np.stack([_FEATURE_OF[name](X, w) for name in names], axis=1)
    except KeyError as err:
        raise ValueError(f"unknown surrogate feature {err.args[0]!r}") from None


def features(logs: dict[str, np.ndarray], names: Sequence[str] = FEATURES) -> np.ndarray:
    """(n, len(names)) features of ln-inputs (keys of engine.laws.INPUTS; W1 = ln(1 + W))."""
    return matrix_features(log_matrix(logs), names)


def raw_inputs(logs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {
        "St": np.exp(logs["St"]),
        "Co": np.exp(logs["Co"]),
        "D": np.exp(logs["D"]),
        "phi": np.exp(logs["phi"]),
        "rho_s": np.exp(logs["rho_s"]),
        "W": np.expm1(logs["W1"]),
    }


def kernel_of_distance(kind: str, amplitude: float, d2: np.ndarray) -> np.ndarray:
    """k of the squared scaled distance r^2 = |(a - b) / length_scales|^2.

    "rbf": amplitude exp(-r^2 / 2); "matern32": amplitude (1 + sqrt(3) r) exp(-sqrt(3) r)
    (scikit-learn's RBF and Matern(nu=1.5)). Matern 3/2 is the rougher prior (its samples
    are once differentiable, the RBF's infinitely): on the campaign it held out more runs
    within +-30 % (floclab_form.SURROGATE_KERNEL).
    """
    if kind == "rbf":
        return amplitude * np.exp(-0.5 * d2)
    if kind == "matern32":
        r = math.sqrt(3.0) * np.sqrt(np.maximum(d2, 0.0))
        return amplitude * (1.0 + r) * np.exp(-r)
    raise ValueError(f"unknown kernel {kind!r} (rbf, matern32)")


class GaussianProcess(BaseModel):
    """A fitted GP on standardised features: y = y_mean + y_std * f, f ~ GP(0, k) + noise.

    k(a, b) = kernel_of_distance(kernel, amplitude, |(a - b) / length_scales|^2);
    the white noise (variance ``noise``, in f units) is the seed-to-seed
    scatter of a design point's mean left after the kernel.
    """

    model_config = ConfigDict(extra="forbid")

    kernel: Literal["rbf", "matern32"] = "rbf"
    center: list[float]
    scale: list[float]
    train_x: list[list[float]] = Field(description="standardised features of the design points")
    train_y: list[float] = Field(description="targets (residuals of the closed form)")
    y_mean: float
    y_std: float = Field(gt=0)
    amplitude: float = Field(gt=0)
    length_scales: list[float]
    noise: float = Field(ge=0)
    point_noise: list[float] | None = Field(
        None,
        description="known variance of each training target (f units): the seed scatter of "
        "a design point's mean, pooled run variance / its runs; ``noise`` is what is left",
    )
    log_marginal_likelihood: float | None = None
    _cache: Any = PrivateAttr(None)

    def _factor(self):
        if self._cache is None:
            Z = np.asarray(self.train_x, dtype=float)
            ls = np.asarray(self.length_scales, dtype=float)
            K = self._kernel(Z, Z, ls) + (self.noise + 1e-10) * np.eye(Z.shape[0])
            if self.point_noise is not None:
                K[np.diag_indices_from(K)] += np.asarray(self.point_noise, dtype=float)
            L = linalg.cholesky(K, lower=True)
            f = (np.asarray(self.train_y) - self.y_mean) / self.y_std
            alpha = linalg.cho_solve((L, True), f)
            # L^-1 once: a prediction's variance is then one matrix-vector product
            L_inv = linalg.solve_triangular(L, np.eye(L.shape[0]), lower=True)
            # the query's standardisation and scaling folded into one shift and one scale,
            # and the training rows' squared norms: a prediction's distances are then one
            # matrix product
            shift = np.asarray(self.center, dtype=float)
            div = np.asarray(self.scale, dtype=float) * ls
            Zs = Z / ls
            self._cache = (Zs, L_inv, alpha, ls, shift, div, (Zs * Zs).sum(1))
        return self._cache[:4]

    def _scaled(self, F: np.ndarray) -> np.ndarray:
        """Squared scaled distances of raw features F (n, d) to every training row."""
        Zs = self._factor()[0]
        _, _, _, _, shift, div, z2 = self._cache
        Q = (np.atleast_2d(F) - shift) / div
        d2 = (Q * Q).sum(1)[:, None] + z2[None, :] - 2.0 * Q @ Zs.T
        return np.maximum(d2, 0.0)

    def _kernel(self, A, B, ls):
        d = ((A[:, None, :] - B[None, :, :]) / ls) ** 2
        return kernel_of_distance(self.kernel, self.amplitude, d.sum(-1))

    def predict(
        self, F: np.ndarray, *, var: bool = True, var_rows: int | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Mean and variance (of the latent mean, y units; None unless ``var``) at raw
        features F (n, d); the variance of the first ``var_rows`` rows only when given."""
        _, L_inv, alpha, _ = self._factor()
        d2 = self._scaled(F)
        Ks = kernel_of_distance(self.kernel, self.amplitude, d2)
        mean = self.y_mean + self.y_std * (Ks @ alpha)
        if not var:
            return mean, None
        v = L_inv @ (Ks if var_rows is None else Ks[:var_rows]).T
        variance = np.maximum(self.amplitude - (v * v).sum(0), 0.0) * self.y_std**2
        return mean, variance

    def nearest_distance(self, F: np.ndarray) -> np.ndarray:
        """Distance to the nearest design point in length-scale units."""
        d2 = self._scaled(F)
        return np.sqrt(d2.min(1))


def fit_gp(
    F: np.ndarray,
    y: np.ndarray,
    *,
    hyper: dict | None = None,
    seed: int = 0,
    kernel: str = "rbf",
    point_var: np.ndarray | None = None,
) -> GaussianProcess:
    """Fit a GP to features F (n, d) and targets y (n,) (scikit-learn, at fit time only).

    ``hyper`` ({amplitude, length_scales, noise}) holds the hyperparameters
    instead of maximising the marginal likelihood (fast refits in
    cross-validation); they are in the units of the standardised problem.
    ``point_var`` (n,): the known variance of each target (y units), added to
    the kernel's diagonal; the fitted white noise is then what is left. (Without
    it the Matern kernel's likelihood drives the white noise to its bound on the
    campaign, and the process interpolates the seeds' noise.)
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, Matern, WhiteKernel
    from sklearn.gaussian_process.kernels import ConstantKernel as Const

    F = np.asarray(F, dtype=float)
    y = np.asarray(y, dtype=float)
    if F.shape[0] < 10:
        raise ValueError(f"{F.shape[0]} design points are too few for the surrogate (>= 10)")
    center = F.mean(0)
    scale = F.std(0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    Z = (F - center) / scale
    d = F.shape[1]
    y_std = float(y.std()) if y.std() > 1e-12 else 1.0
    known = None if point_var is None else np.asarray(point_var, dtype=float) / y_std**2
    if hyper is None:
        shape = (
            RBF(np.ones(d), (1e-2, 1e2))
            if kernel == "rbf"
            else Matern(np.ones(d), (1e-2, 1e2), nu=1.5)
            if kernel == "matern32"
            else None
        )
        if shape is None:
            raise ValueError(f"unknown kernel {kernel!r} (rbf, matern32)")
        k_all = Const(1.0, (1e-3, 1e2)) * shape + WhiteKernel(0.1, (1e-4, 1.0))
        with warnings.catch_warnings():
            # a length scale at its upper bound only says that feature hardly matters
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp = GaussianProcessRegressor(
                k_all,
                alpha=1e-10 if known is None else known + 1e-10,
                normalize_y=True,
                random_state=seed,
            ).fit(Z, y)
        k = gp.kernel_
        amp = float(k.k1.k1.constant_value)
        ls = [float(v) for v in np.atleast_1d(k.k1.k2.length_scale)]
        noise = float(k.k2.noise_level)
        lml = float(gp.log_marginal_likelihood_value_)
    else:
        amp, ls, noise = float(hyper["amplitude"]), list(hyper["length_scales"]), hyper["noise"]
        kernel = hyper.get("kernel", kernel)
        lml = None
    return GaussianProcess(
        kernel=kernel,
        center=[float(v) for v in center],
        scale=[float(v) for v in scale],
        train_x=[[float(v) for v in row] for row in Z],
        train_y=[float(v) for v in y],
        y_mean=float(y.mean()),
        y_std=y_std,
        amplitude=amp,
        length_scales=ls,
        noise=float(noise),
        point_noise=None if known is None else [float(v) for v in known],
        log_marginal_likelihood=lml,
    )


class Prediction(BaseModel):
    """One quantity at a set of points: ln value, its standard deviations, who answered."""

    log_value: Any
    sd_mean: Any  # of the ensemble mean
    sd_run: Any  # of one run (seed noise added)
    in_range: Any  # bool per point (None when evaluated without its variance)


class Surrogate(BaseModel):
    """The surrogate of floclab's law (module doc), JSON round trip."""

    model_config = ConfigDict(extra="forbid")

    features: list[str] = Field(default_factory=lambda: list(FEATURES))
    range: dict[str, list[float]] = Field(description="the design's range of each raw input")
    n_max_form: PowerLaw = Field(description="the closed form of N_max (the law's n_max)")
    b_form: PowerLaw | None = Field(None, description="the closed form of |b|")
    n_max: GaussianProcess
    b: GaussianProcess | None = None
    n_max_boot: list[list[float]] = Field(
        default_factory=list,
        description="closed-form coefficients of N_max by bootstrap over design points "
        "[ln A, exponents (INPUTS order), hinge slopes (St, W1)]",
    )
    b_boot: list[list[float]] = Field(default_factory=list)
    run_sd_n_max: float = Field(
        description="seed-to-seed sd of one run's ln N_max about its point's mean"
    )
    run_sd_b: float | None = None
    design_nn_median: float = Field(
        description="median distance of a design point to its nearest neighbour (length-scale units)"
    )
    n_points: int
    _arrays: dict = PrivateAttr(default_factory=dict)
    rule: str = (
        "inside the design's range: closed form + Gaussian-process residual; outside: the "
        "closed form + the residual at the nearest in-range point (each input clipped into "
        "its range), i.e. the closed form's exponents of the edge's regime from the edge on"
    )

    def _log_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The range's bounds as ln-inputs (INPUTS order), computed once."""
        if "bounds" not in self._arrays:
            lo = [math.log(self.range[k][0]) for k in RANGE_KEYS[:5]]
            hi = [math.log(self.range[k][1]) for k in RANGE_KEYS[:5]]
            lo.append(math.log1p(self.range["W"][0]))
            hi.append(math.log1p(self.range["W"][1]))
            self._arrays["bounds"] = (np.array(lo), np.array(hi))
        return self._arrays["bounds"]

    def in_range(self, logs: dict[str, np.ndarray]) -> np.ndarray:
        X = log_matrix(logs)
        lo, hi = self._log_bounds()
        return np.all(np.abs(X - np.clip(X, lo, hi)) <= _RANGE_TOL, axis=1)

    def _quantity(
        self,
        logs,
        form: PowerLaw,
        gp: GaussianProcess,
        boot: str,
        run_sd,
        var: bool = True,
        var_rows: int | None = None,
    ) -> Prediction:
        X = log_matrix(logs)
        lo, hi = self._log_bounds()
        E = np.clip(X, lo, hi)  # the nearest in-range point (the extrapolation rule)
        resid, variance = gp.predict(matrix_features(E, self.features), var=var, var_rows=var_rows)
        base = np.ravel(np.broadcast_to(form.log_value(logs), np.shape(logs["St"])))
        log_value = base + resid
        if variance is None:  # a value only (the law's evaluation): no interval, no range test
            return Prediction(log_value=log_value, sd_mean=None, sd_run=None, in_range=None)
        inside = np.all(np.abs(X - E) <= _RANGE_TOL, axis=1)
        rows = slice(None) if var_rows is None else slice(0, var_rows)
        var_total = variance.copy()
        if getattr(self, boot) and not inside[rows].all():
            # the bootstrap of the closed form's change from the edge: B @ (cols(X) - cols(E))
            delta = self._boot(boot) @ (_boot_columns(X[rows]) - _boot_columns(E[rows])).T
            var_total = var_total + np.where(inside[rows], 0.0, delta.var(0))
        sd_mean = np.sqrt(var_total)
        sd_run = np.sqrt(var_total + run_sd**2)
        return Prediction(log_value=log_value, sd_mean=sd_mean, sd_run=sd_run, in_range=inside)

    def _boot(self, name: str) -> np.ndarray:
        """The bootstrap coefficients ``name`` as an array, converted once per process."""
        if name not in self._arrays:
            self._arrays[name] = np.asarray(getattr(self, name), dtype=float)
        return self._arrays[name]

    def n_max_prediction(
        self, logs, *, var: bool = True, var_rows: int | None = None
    ) -> Prediction:
        """ln N_max at the points of ``logs`` (flattened), with the standard deviations
        of the first ``var_rows`` points (all when None) unless not ``var``."""
        return self._quantity(
            logs, self.n_max_form, self.n_max, "n_max_boot", self.run_sd_n_max, var, var_rows
        )

    def b_prediction(self, logs, *, var: bool = True, var_rows: int | None = None) -> Prediction:
        if self.b is None or self.b_form is None:
            raise ValueError("this surrogate has no b model")
        return self._quantity(
            logs, self.b_form, self.b, "b_boot", self.run_sd_b or 0.0, var, var_rows
        )

    def log_n_max(self, logs) -> np.ndarray:
        """ln N_max (unbounded) at ln-inputs ``logs``, shaped like them."""
        return _shape_like(self.n_max_prediction(logs, var=False).log_value, logs)

    def log_b(self, logs) -> np.ndarray:
        """ln|b| at ln-inputs ``logs``, shaped like them."""
        return _shape_like(self.b_prediction(logs, var=False).log_value, logs)

    def distance(self, logs) -> dict[str, Any]:
        """How far each query lies from the design (scalars for one point)."""
        F = features(logs, self.features)
        d = self.n_max.nearest_distance(F)
        raw = raw_inputs(logs)
        outside: dict[str, Any] = {}
        for key in RANGE_KEYS:
            lo, hi = self.range[key]
            x = np.atleast_1d(raw[key]).astype(float)
            if key == "W":
                gap = np.where(x < lo, lo - x, np.where(x > hi, x - hi, 0.0))
            else:
                gap = np.where(x < lo, np.log(lo / x), np.where(x > hi, np.log(x / hi), 0.0))
            outside[key] = np.where(gap > 1e-9, gap, 0.0)  # rounding at a bound is inside
        return {"nearest": d, "outside": outside}


def _boot_columns(X: np.ndarray) -> np.ndarray:
    """The closed form's columns (1, ln-inputs, hinges) at the rows of the ln-input matrix
    X: a bootstrap row B's ln value there is B @ columns.T."""
    return np.column_stack(
        [
            np.ones(X.shape[0]),
            X,
            np.maximum(X[:, 0] - math.log(ST_TRAP), 0.0),
            np.maximum(X[:, 5] - math.log1p(W_RETAIN), 0.0),
        ]
    )


def _shape_like(values: np.ndarray, logs) -> np.ndarray:
    shape = np.broadcast_shapes(*(np.shape(v) for v in logs.values()))
    return np.asarray(values).reshape(shape) if shape else np.asarray(values).reshape(())
