"""``predict``: evaluate a flocculation law (the paper's or a stored one); may run inline."""

from __future__ import annotations

import math
from typing import Any

from .base import InputError, JobContext, Process, outputs, to_json


def check_references(request: Any, store: Any) -> None:
    """The law named exists (checked at submission, so a queued predict cannot
    fail later for an unknown law)."""
    if request.law != "paper" and store.laws.get(request.law) is None:
        known = ", ".join(item["id"] for item in store.laws.list()) or "none"
        raise InputError([(("law",), f"no law with id {request.law!r}; known laws: {known}")])


def _first_non_finite(result: dict) -> str | None:
    for key, value in result.items():
        values = value if isinstance(value, list) else [value]
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            return key
    return None


def execute(inputs: dict, ctx: JobContext) -> dict:
    from floclab.engine import laws

    request = laws.PredictRequest.model_validate(inputs)
    law = None
    if request.law != "paper" and ctx.store is not None:
        stored = ctx.store.laws.get(request.law)
        if stored is None:
            known = ", ".join(item["id"] for item in ctx.store.laws.list()) or "none"
            raise ValueError(f"law: no law with id {request.law!r}; known laws: {known}")
        law = laws.FittedLaw.model_validate(stored["body"])
    import numpy as np

    with np.errstate(all="ignore"):  # overflow is caught below, with the output named
        result = to_json(laws.predict(request, law=law))
    bad = _first_non_finite(result)
    if bad is not None:  # e.g. a power law evaluated far outside its data: inf or 0 * inf
        raise ValueError(
            f"the law gives a non-finite {bad} at these inputs; it does not extend this far "
            "(the paper's Table 1 ranges are in the warnings of a finite prediction)"
        )
    return result


PROCESS = Process(
    id="predict",
    title="Predict floc size",
    description="Evaluate a flocculation law for given conditions (physical or "
    "dimensionless); fast, may run synchronously.",
    version="1.0.0",
    inputs_ref="floclab.engine.laws:PredictRequest",
    execute=execute,
    sync=True,
    outputs=outputs(
        ("law", "string", "law id", ""),
        ("dimensionless", "object", "dimensionless inputs", "St, Co, D, phi, rho_s, W used"),
        ("n_f", "number", "fractal dimension", ""),
        ("a1", "number", "a1", "calibration factor of N_max"),
        ("a2", "number", "a2", "calibration factor of b"),
        ("N_max", "number", "N_max", "equilibrium particles per floc"),
        ("N_int", "number", "N_int", "particles per floc at t = 0"),
        ("b", "number", "b", "decay exponent, model units"),
        ("Nbar", "array", "mean particles per floc", "at each output time"),
        ("t", "array", "times [L/U0]", "output times, model units"),
        ("warnings", "array", "warnings", "inputs outside the paper's ranges"),
        ("scales", "object", "flow scales", "L, U0, T (physical inputs)", True),
        ("c_to_phi", "string", "concentration mapping", "physical inputs", True),
        ("t_s", "array", "times [s]", "physical inputs", True),
        ("D_f_um", "array", "floc size [um]", "at each time (physical inputs)", True),
        ("D_f_eq_um", "number", "equilibrium floc size [um]", "physical inputs", True),
        ("b_per_s", "number", "b [1/s]", "physical inputs", True),
        ("D_f", "array", "floc size [L]", "at each time (dimensionless inputs)", True),
        ("D_f_eq", "number", "equilibrium floc size [L]", "dimensionless inputs", True),
        ("N_cap", "number", "N cap", "the box's N when given (dimensionless)", True),
    ),
    references=check_references,
)
