"""``validate``: every model against the shipped laboratory series; joint calibrations stored.

engine.validation.crossval.validate. Laws other than 'paper' and 'floclab'
are read from the law store. Each model's grouped calibration on every
compared series is stored as a calibration (id uuid5 of the job and the
model), a law's also with one level for all series (what a prediction can
name): ``calibration_ids`` of the result.
"""

from __future__ import annotations

import uuid

from floclab.service.processes.base import InputError, JobContext, Process, outputs

#: calibration ids of a validation: uuid5(VALIDATION_NAMESPACE, "<job id> <model> <kind>")
VALIDATION_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "https://floclab/validations")


def check_references(request, store) -> None:
    from floclab.engine.validation import models

    for m in request.models:
        if m not in models.KIND and m != "floclab" and not store.laws.exists(m):
            known = ", ".join(item["id"] for item in store.laws.list()) or "none"
            raise InputError([(("models",), f"no law with id {m!r}; known laws: {known}")])


def execute(inputs: dict, ctx: JobContext) -> dict:
    from floclab.engine import laws
    from floclab.engine.validation import crossval, models, table

    request = crossval.ValidateRequest.model_validate(inputs)
    stored = {}
    for m in request.models:
        if m not in models.KIND and ctx.store is not None:
            body = ctx.store.laws.get(m)
            if body is None:
                raise ValueError(f"models: no law with id {m!r}")
            stored[m] = laws.FittedLaw.model_validate({**body["body"], "id": m})
    ctx.progress(0.05, "calibrating and predicting")
    result = crossval.validate(
        tuple(request.models),
        train=request.train,
        fit_n_f=request.fit_n_f,
        laws_by_id=stored,
        fit_bridge=request.fit_bridge,
        c_to_phi=request.c_to_phi,
    )
    result["verdict"] = table.verdicts(result)
    result["table"] = table.render(result)
    ids: dict[str, str] = {}
    if ctx.store is not None:
        key = ctx.job_id or str(uuid.uuid4())
        for m, res in result["models"].items():
            law_id = m if models.kind(m) == "law" else None
            model = "paper" if law_id else m
            docs = [("grouped", res["calibration"])]
            if "joint_calibration" in res:
                docs.append(("one level", res["joint_calibration"]))
            for kind, doc in docs:
                cal_id = str(uuid.uuid5(VALIDATION_NAMESPACE, f"{key} {m} {kind}"))
                coeffs = doc["coefficients"]
                flat = dict(coeffs)
                if law_id:  # what a prediction reads: one a1
                    a1 = coeffs["a1"]
                    flat = (
                        {"a1": next(iter(a1.values())), "a2": coeffs["a2"]}
                        if (kind == "one level")
                        else {"a1": a1, "a2": coeffs["a2"]}
                    )
                ctx.store.calibrations.add(
                    cal_id,
                    f"{res['label']} on {len(doc['train'])} laboratory series ({kind})",
                    model,
                    request.model_dump(mode="json"),
                    {**doc, "coefficients": flat, "implied_slopes": res["implied_slopes"]},
                    law_id=law_id,
                    source_job_id=ctx.job_id,
                )
                if kind == "one level" or not law_id:
                    ids[m] = cal_id
                else:
                    ids[f"{m} (grouped)"] = cal_id
    result["calibration_ids"] = ids
    return result


PROCESS = Process(
    id="validate",
    title="Validate the models against the laboratory series",
    description="Calibrate the paper's law, floclab's law, Winterwerp (1998) and Kuprenas et al. "
    "(2018) jointly on the shipped FlocData laboratory series and predict the ones held out "
    "(leave one series out, leave one family out): errors of the equilibrium D16, D50, D84 and "
    "of the time series, measured and implied d ln D_eq / d ln G and d ln c. The joint "
    "calibrations are stored (GET /calibrations/{id}).",
    version="1.0.0",
    inputs_ref="floclab.engine.validation.crossval:ValidateRequest",
    execute=execute,
    store=True,
    example={"inputs": {"models": ["paper", "kuprenas"]}},
    outputs=outputs(
        ("series", "array", "laboratory series", "each with its conditions and what is stated"),
        ("compared", "array", "series compared", "ids; the runs with prior shear are not"),
        ("shown_only", "array", "series shown only", "the runs with prior shear"),
        ("measured_slopes", "object", "measured slopes", "d ln D_eq / d ln G, d ln c (95 %)"),
        ("models", "object", "per model", "calibration, schemes (rows, summary), implied slopes"),
        ("width", "object", "log-normal width", "fitted and cross-validated by series"),
        ("bridge", "object", "the laws' bridge", "given (c -> phi), fitted or not"),
        (
            "verdict",
            "array",
            "the laws against the classical models",
            "held-out D50 per family, both calibrated the same way (per group, one level, PS2)",
        ),
        ("table", "string", "the table", "as floclab validate prints it"),
        ("calibration_ids", "object", "stored calibrations", "model -> calibration id"),
        ("seconds", "number", "wall time [s]", ""),
    ),
    references=check_references,
)
