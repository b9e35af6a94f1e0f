"""``calibrate``: fit a model's free coefficients to a measured floc-size series."""

from __future__ import annotations

from .base import JobContext, Process, to_json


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
)
