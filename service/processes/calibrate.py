"""``calibrate``: fit a model's free coefficients to a measured floc-size series."""

from __future__ import annotations

from .base import JobContext, Process, outputs, to_json


def execute(inputs: dict, ctx: JobContext) -> dict:
    from floclab.engine import calibrate

    request = calibrate.CalibrationRequest.model_validate(inputs)
    return to_json(calibrate.calibrate(request))


PROCESS = Process(
    id="calibrate",
    title="Calibrate a model on a measured series",
    description="Fit the free coefficients of Winterwerp, Kuprenas or the paper's law "
    "to a measured floc-size series.",
    version="1.0.0",
    inputs_ref="floclab.engine.calibrate:CalibrationRequest",
    execute=execute,
    outputs=outputs(
        ("model", "string", "model", "winterwerp, kuprenas or paper"),
        ("coefficients", "object", "fitted coefficients", "k_A, k_B (k_A', k_B') or a1, a2"),
        ("standard_errors", "object", "standard errors", "of the coefficients"),
        ("log_standard_errors", "object", "log-space standard errors", "of ln(coefficient)"),
        ("correlation", "number|null", "correlation", "of the two ln(coefficients); null if none"),
        ("residual_rms_um", "number", "rms residual [um]", "model - measured"),
        ("loss", "string", "loss", "linear (um) or log"),
        ("n_points", "integer", "points fitted", "measurements after t0"),
        ("success", "boolean", "converged", "the optimiser's success flag"),
        ("message", "string", "optimiser message", ""),
        ("nfev", "integer", "function evaluations", ""),
        ("t0_s", "number", "t0 [s]", "start of the model"),
        ("D0_um", "number", "D0 [um]", "floc size at t0"),
        ("fitted", "object", "fitted curve", "t_s, D_um on a fine grid"),
        ("at_measurements", "object", "model at the measurements", "t_s, D_um"),
        ("measured", "object", "measured series", "t_s, D_um after t0"),
        ("late_time", "object", "late-time comparison", "measured and model D, relative error"),
        ("equilibrium_um", "number", "equilibrium size [um]", "of the fitted model"),
        ("inputs", "object", "inputs used", "SI, with the defaults filled in"),
        ("dimensionless", "object", "dimensionless inputs", "paper law only", True),
    ),
)
