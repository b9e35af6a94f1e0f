"""``predict``: evaluate a flocculation law (the paper's or a stored one); may run inline."""

from __future__ import annotations

from .base import JobContext, Process, to_json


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
    return to_json(laws.predict(request, law=law))


PROCESS = Process(
    id="predict",
    title="Predict floc size",
    description="Evaluate a flocculation law for given conditions (physical or "
    "dimensionless); fast, may run synchronously.",
    version="1.0.0",
    inputs_ref="floclab.engine.laws:PredictRequest",
    execute=execute,
    sync=True,
)
