"""``predict``: evaluate a flocculation law with a calibration; may run inline.

The law is the request's (``paper``, ``floclab`` or a stored fitted law),
else its calibration's; a1 and a2 come from the calibration the request
names, else from the law's default calibration on the laboratory series
(``lab-<law>``, :mod:`floclab.service.store.calibrations`), unless the
request gives a1/a2 or ``calibration: "none"``. The result's ``note`` says
which law and calibration produced it.
"""

from __future__ import annotations

import math
from typing import Any

from floclab.service.processes.base import InputError, JobContext, Process, outputs, to_json


def check_references(request: Any, store: Any) -> None:
    """The law and the calibration named exist (checked at submission, so a
    queued predict cannot fail later for an unknown reference)."""
    from floclab.engine.laws.prediction import NO_CALIBRATION

    if request.law not in (None, "paper") and not store.laws.exists(request.law):
        known = ", ".join(item["id"] for item in store.laws.list()) or "none"
        raise InputError([(("law",), f"no law with id {request.law!r}; known laws: {known}")])
    if request.calibration not in (None, NO_CALIBRATION):
        if store.calibrations.get(request.calibration) is None:
            known = ", ".join(c["id"] for c in store.calibrations.list()) or "none"
            raise InputError(
                [
                    (
                        ("calibration",),
                        f"no calibration with id {request.calibration!r}; known: {known}",
                    )
                ]
            )


def _first_non_finite(result: dict) -> str | None:
    for key, value in result.items():
        if isinstance(value, float):
            finite = math.isfinite(value)
        elif isinstance(value, list):
            finite = _all_finite(value)
        else:
            continue
        if not finite:
            return key
    return None


def _all_finite(values: list) -> bool:
    """Whether every float of ``values`` is finite."""
    try:
        # a curve (numbers only): a sum with an inf or NaN in it is not finite, and a
        # finite sum (one C loop, a third of the loop below) settles it
        if math.isfinite(sum(values)):
            return True
        return all(map(math.isfinite, values))  # an overflow of the sum, or a real one
    except TypeError:  # not only numbers (the warnings): each float
        return all(math.isfinite(v) for v in values if isinstance(v, float))


def _stored_law(store, law_id: str):
    from floclab.engine import laws

    if law_id == "paper" or store is None:
        return None
    from floclab.service.store.laws import SHIPPED_LAWS

    if law_id in SHIPPED_LAWS:
        # the store holds the shipped body (LawStore.ensure_shipped keeps it so): the
        # engine's one parsed copy answers, its surrogate factorised once per process
        from floclab.engine.laws.prediction import shipped_floclab_law

        return shipped_floclab_law()
    stored = store.laws.get(law_id)
    if stored is None:
        known = ", ".join(item["id"] for item in store.laws.list()) or "none"
        raise ValueError(f"law: no law with id {law_id!r}; known laws: {known}")
    return laws.FittedLaw.model_validate(stored["body"])


def _stored_calibration(store, request) -> dict | None:
    from floclab.engine.laws.prediction import NO_CALIBRATION
    from floclab.service.store.calibrations import default_calibration_id

    if store is None or request.calibration == NO_CALIBRATION:
        return None
    if request.calibration is not None:
        cal = store.calibrations.get(request.calibration)
        if cal is None:
            known = ", ".join(c["id"] for c in store.calibrations.list()) or "none"
            raise ValueError(
                f"calibration: no calibration with id {request.calibration!r}; known: {known}"
            )
        return cal
    if request.wants_default_calibration():
        return store.calibrations.get(default_calibration_id(request.law_id()))
    return None


def execute(inputs: dict, ctx: JobContext) -> dict:
    from floclab.engine import laws

    request = laws.PredictRequest.model_validate(inputs)
    calibration = _stored_calibration(ctx.store, request)
    law = _stored_law(ctx.store, request.law_id(calibration))
    if ctx.store is not None and calibration is None and request.wants_default_calibration():
        # a stored law without a laboratory calibration: the law as fitted, said so
        from floclab.engine.laws.prediction import NO_CALIBRATION

        request = request.model_copy(update={"calibration": NO_CALIBRATION})
    import numpy as np

    with np.errstate(all="ignore"):  # overflow is caught below, with the output named
        result = to_json(laws.predict(request, law=law, calibration=calibration))
    bad = _first_non_finite(result)
    if bad is not None:  # e.g. a power law evaluated far outside its data: inf or 0 * inf
        raise ValueError(
            f"the law gives a non-finite {bad} at these inputs; it does not extend this far "
            "(the paper's Table 1 ranges are in the warnings of a finite prediction)"
        )
    return result


def reads_store(inputs: dict[str, Any]) -> bool:
    """Whether a request reads the store: the paper's law with its default (shipped)
    calibration, or none, does not; a law or a calibration named by id does."""
    from floclab.engine.io import shipped

    return not (
        inputs.get("law") in (None, "paper")
        and inputs.get("calibration") in (None, "none", shipped.default_calibration_id("paper"))
    )


PROCESS = Process(
    id="predict",
    title="Predict floc size",
    description="Evaluate a flocculation law for given conditions (physical or "
    "dimensionless) with a calibration (default: the law's on the laboratory series); "
    "fast, may run synchronously.",
    version="1.1.0",
    inputs_ref="floclab.engine.laws:PredictRequest",
    execute=execute,
    store=True,  # a stored law or calibration, when the request names one
    store_inputs=reads_store,
    inline=True,
    example={
        "inputs": {
            "physical": {"G": 35.0, "D_p": 7e-6, "c": 0.05, "rho_p": 2500.0},
            "n_f": 2.5,
            "n_t": 11,
        }
    },
    outputs=outputs(
        ("law", "string", "law id", ""),
        ("calibration", "string|null", "calibration id", "whose a1, a2 were used; null: none"),
        ("note", "string", "provenance", "which law and calibration produced the prediction"),
        (
            "in_campaign_range",
            "boolean",
            "inside the campaign's range",
            "false when an input lies outside Table 1 (the law is extrapolated; see warnings)",
        ),
        ("dimensionless", "object", "dimensionless inputs", "St, Co, D, phi, rho_s, W used"),
        ("n_f", "number", "fractal dimension", ""),
        ("a1", "number", "a1", "calibration factor of N_max"),
        ("a2", "number", "a2", "calibration factor of b"),
        ("N_max", "number", "N_max", "equilibrium particles per floc"),
        ("N_int", "number", "N_int", "particles per floc at t = 0"),
        ("b", "number", "b", "decay exponent, model units"),
        ("Nbar", "array", "mean particles per floc", "at each output time"),
        ("t", "array", "times [L/U0]", "output times, model units"),
        ("warnings", "array", "warnings", "inputs outside the campaign's (Table 1) ranges"),
        ("scales", "object", "flow scales", "L, U0, T (physical inputs)", True),
        ("c_to_phi", "string", "concentration mapping", "physical inputs", True),
        ("t_s", "array", "times [s]", "physical inputs", True),
        ("D_f_um", "array", "floc size [um]", "at each time (physical inputs)", True),
        ("D_f_eq_um", "number", "equilibrium floc size [um]", "physical inputs", True),
        ("b_per_s", "number", "b [1/s]", "physical inputs", True),
        (
            "d_ln_D_eq_d_ln_G",
            "object",
            "d ln D_eq / d ln G",
            "value, 95 % interval (from the law's exponent intervals; null if none), physical",
            True,
        ),
        (
            "d_ln_D_eq_d_ln_c",
            "object",
            "d ln D_eq / d ln c",
            "value, 95 % interval (from the law's exponent intervals; null if none), physical",
            True,
        ),
        ("D_f", "array", "floc size [L]", "at each time (dimensionless inputs)", True),
        ("D_f_eq", "number", "equilibrium floc size [L]", "dimensionless inputs", True),
        ("N_cap", "number", "N cap", "the box's N when given (dimensionless)", True),
        (
            "answered_by",
            "string",
            "who answered",
            "'power law'; floclab's law: 'surrogate' in the design's range, else 'closed form, "
            "extrapolated from the design's edge' (docs/analysis.md)",
        ),
        (
            "extrapolation_rule",
            "string|null",
            "extrapolation rule",
            "the rule followed outside the design's range (floclab's law)",
            True,
        ),
        (
            "uncertainty",
            "object",
            "uncertainty at the query",
            "95 % intervals N_max_95, b_95, D_f_eq(_um)_95 (and N_max_one_run_95 for a box), "
            "sd of ln N_max and ln|b|, method (floclab's law)",
            True,
        ),
        (
            "design_distance",
            "object",
            "distance from the design",
            "to the nearest design point (kernel length scales) beside the design's median "
            "spacing, and how far each input lies outside the range (floclab's law)",
            True,
        ),
        (
            "local_exponents",
            "object",
            "local exponents",
            "d ln N_max / d ln x at the query (floclab's law)",
            True,
        ),
    ),
    references=check_references,
)
