"""The processes the service runs: a registry id -> :class:`Process`.

A process is what OGC API - Processes calls a process: an id, a title and
description, a version, an input schema (a pydantic model) and an
``execute(inputs, ctx) -> outputs`` function. Workers look processes up
here by the job's ``process`` column, so everything a worker can run is in
this registry (plugins add to it: :func:`load_plugins`).

``execute`` receives the validated inputs as a plain dict (JSON from the
database) and a :class:`JobContext`; it returns a JSON-safe dict, raises to
fail the job (the message becomes the job's message), or raises
:class:`JobStopped` when ``ctx.should_stop()`` turned true.

Engine modules (analysis, laws, calibrate) are imported inside ``execute``
and input models are resolved lazily, so the registry imports fast and a
missing optional module only affects its own process.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class JobStopped(Exception):
    """Raised by a process that stopped early because ``should_stop()`` was true."""


class LimitError(ValueError):
    """A request exceeds a configured size limit (the API answers 413/422)."""

    def __init__(self, limit: str, value: float, maximum: float, detail: str = ""):
        self.limit = limit
        self.value = value
        self.maximum = maximum
        msg = f"{limit}={value} exceeds the configured maximum {maximum}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)


@dataclasses.dataclass
class JobContext:
    """What a running process may use: its job, the data folder, progress, cancellation.

    ``progress(fraction, message)`` only records the latest value; the
    worker's heartbeat thread writes it to the database every
    ``heartbeat_seconds``. ``should_stop()`` is cheap (a flag the heartbeat
    sets when the job was dismissed or the lease lost) and safe to poll
    between engine chunks.
    """

    job_id: str | None  # None for an inline (synchronous) run without a job
    data_dir: Path
    store: Any  # floclab.service.queue.JobStore
    worker_id: str = "inline"
    on_progress: Callable[[float, str | None], None] | None = None
    stop_flag: Callable[[], bool] | None = None
    lost_flag: Callable[[], bool] | None = None
    detached: bool = False
    #: laws stored together with the job's completion (see :meth:`store_law`)
    laws: list[dict] = dataclasses.field(default_factory=list)

    def progress(self, fraction: float, message: str | None = None) -> None:
        if self.on_progress is not None:
            self.on_progress(max(0.0, min(1.0, float(fraction))), message)

    def should_stop(self) -> bool:
        """Stop early: the job was dismissed or lost, or the worker is shutting down."""
        return bool(self.stop_flag and self.stop_flag())

    def cancelled(self) -> bool:
        """The job is no longer this worker's (dismissed, or its lease was lost).

        Unlike :meth:`should_stop` this is not raised by a worker shutdown: a
        process whose work is complete keeps (writes, returns) it unless the
        job is cancelled; the worker then completes the job.
        """
        return bool(self.lost_flag and self.lost_flag())

    def store_law(self, law_id: str, name: str, body: dict) -> None:
        """Store a law when the job completes, in the same transaction.

        So a job that is dismissed or lost before it completes stores
        nothing, and a re-run (same ``law_id``) does not store it twice. An
        inline run without a job stores it at once (idempotently).
        """
        law = {"id": law_id, "name": name, "body": body, "source_job_id": self.job_id}
        if self.job_id is None:
            self.store.ensure_law(law_id, name, body)
        else:
            self.laws.append(law)

    def spawn_children(self, children: list[tuple[str, dict]], outputs: dict | None = None):
        """Queue child jobs and hand this job's status over to them (sweeps).

        After this the worker does not complete the job: the store derives
        it from the children (see JobStore.spawn_children).
        """
        records = self.store.spawn_children(self.job_id, self.worker_id, children, outputs=outputs)
        self.detached = True
        return records


@dataclasses.dataclass
class Process:
    """One runnable process. ``inputs_ref`` is ``"module:Class"`` of its pydantic model."""

    id: str
    title: str
    description: str
    version: str
    inputs_ref: str
    execute: Callable[[dict, JobContext], dict]
    sync: bool = False
    _model: type[BaseModel] | None = dataclasses.field(default=None, repr=False)

    @property
    def inputs_model(self) -> type[BaseModel]:
        """The pydantic input model (imported on first use)."""
        if self._model is None:
            module, _, name = self.inputs_ref.partition(":")
            self._model = getattr(importlib.import_module(module), name)
        return self._model

    @property
    def available(self) -> bool:
        """False when the module that defines the inputs cannot be imported."""
        try:
            _ = self.inputs_model
        except (ImportError, AttributeError):
            return False
        return True

    def validate(self, inputs: dict) -> BaseModel:
        """The inputs as a model instance (pydantic ValidationError when bad)."""
        return self.inputs_model.model_validate(inputs)


PROCESSES: dict[str, Process] = {}


def register(process: Process) -> Process:
    """Add (or replace) a process in the registry."""
    PROCESSES[process.id] = process
    return process


def get_process(process_id: str) -> Process:
    """The process, or KeyError naming the known ones."""
    try:
        return PROCESSES[process_id]
    except KeyError:
        known = ", ".join(sorted(PROCESSES))
        raise KeyError(f"no process {process_id!r}; known processes: {known}") from None


def load_plugins(modules: list[str] | tuple[str, ...]) -> None:
    """Import modules that register extra processes (workers do this at start)."""
    for module in modules:
        importlib.import_module(module)


def _dump(value: Any) -> Any:
    """JSON-safe form of a result object (pydantic model, dataclass, as_dict)."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if hasattr(value, "as_dict"):
        return value.as_dict()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    return value


# ------------------------------------------------------------------- limits
def check_limits(process_id: str, inputs: BaseModel, settings) -> None:
    """Refuse requests larger than the configured limits, before queueing.

    Raises :class:`LimitError` with the limit's name, the requested value and
    the maximum.
    """
    if process_id == "simulate":
        _check_scene(inputs, settings)
    elif process_id == "sweep":
        for name, values in (inputs.grid or {}).items():
            for i, value in enumerate(values):
                if not math.isfinite(value):  # e.g. 1e400 in the JSON is inf
                    raise ValueError(f"grid.{name}[{i}]: must be a finite number, got {value}")
        runs = inputs.n_runs()
        if runs > settings.max_sweep_runs:
            raise LimitError("max_sweep_runs", runs, settings.max_sweep_runs, "runs in the sweep")
        from floclab.engine.sweep import expand

        for scene in expand(inputs):
            _check_scene(scene, settings)
    elif process_id == "fit-law":
        if len(inputs.job_ids) > settings.max_sweep_runs:
            raise LimitError(
                "max_sweep_runs", len(inputs.job_ids), settings.max_sweep_runs, "jobs to fit"
            )


#: Bytes one particle takes in one output frame of engine.runner's arrays:
#: position and velocity (2 float64 each), omega (float64) and the int32 floc
#: label are 44 B; rounded up to 48 for the per-frame observables.
TRAJECTORY_BYTES_PER_PARTICLE_FRAME = 48


def trajectory_bytes(scene) -> int:
    """Memory the engine preallocates for a scene's output frames (about)."""
    return (scene.n_samples + 1) * scene.n_particles * TRAJECTORY_BYTES_PER_PARTICLE_FRAME


def _check_scene(scene, settings) -> None:
    if scene.n_particles > settings.max_particles:
        raise LimitError("max_particles", scene.n_particles, settings.max_particles)
    if scene.n_steps > settings.max_steps:
        raise LimitError(
            "max_steps",
            scene.n_steps,
            settings.max_steps,
            f"t_end={scene.t_end} at dt={scene.time_step:.3g}",
        )
    size = trajectory_bytes(scene)
    if size > settings.max_trajectory_bytes:
        raise LimitError(
            "max_trajectory_bytes",
            size,
            settings.max_trajectory_bytes,
            f"{scene.n_samples + 1} frames of {scene.n_particles} particles at "
            f"{TRAJECTORY_BYTES_PER_PARTICLE_FRAME} B; raise output_interval "
            f"(now {scene.sample_interval:g})",
        )


# ----------------------------------------------------------------- simulate
def _simulate(inputs: dict, ctx: JobContext) -> dict:
    """Run one scene, write its H5MD trajectory, summarize it."""
    from floclab.engine import simulate
    from floclab.engine.scene import Scene

    from . import storage

    scene = Scene.model_validate(inputs)

    def progress(fraction: float, t: float) -> None:
        ctx.progress(fraction, f"t = {t:.4g} of {scene.t_end:g}")

    result = simulate(scene, progress=progress, should_stop=ctx.should_stop)
    if not result.completed:
        raise JobStopped(f"stopped at t = {float(result.t[-1]):.4g}")
    if ctx.cancelled():  # dismissed or lost: nobody will read the trajectory
        raise JobStopped("the run completed but the job is no longer this worker's")
    # complete: written even when the worker is shutting down (run_one completes it)
    storage.write_trajectory(result, ctx.data_dir, ctx.job_id)
    return {
        "summary": _summary(result),
        "trajectory": storage.trajectory_relpath(ctx.job_id),
        "n_frames": result.n_frames,
        "n_particles": result.n_particles,
        "stats": _dump(dict(result.stats)),
    }


def _summary(result) -> dict:
    """analysis.summarize of the run; a run too short to fit keeps its bare N_f(t).

    The trajectory of such a run is still valid, so the job succeeds and the
    summary says why there is no fit.
    """
    from floclab.engine.analysis import summarize

    try:
        return summarize(result)
    except ValueError as exc:
        return {
            "t": [float(x) for x in result.t],
            "n_f": [int(x) for x in result.n_f],
            "n_particles": result.n_particles,
            "error": f"no fit: {exc}",
        }


# -------------------------------------------------------------------- sweep
def _sweep(inputs: dict, ctx: JobContext) -> dict:
    """Expand the sweep and queue one simulate child per scene.

    The parent is then released (no worker waits on it); the store derives
    its progress and status from the children.
    """
    from floclab.engine.sweep import SweepRequest, expand

    request = SweepRequest.model_validate(inputs)
    scenes = expand(request)
    children = [("simulate", s.model_dump(mode="json")) for s in scenes]
    ctx.spawn_children(children, outputs={"n_runs": len(children)})
    return {"n_runs": len(children)}


# ------------------------------------------------------------------ fit-law
#: fit-law law ids are uuid5(LAW_NAMESPACE, job id): a re-run stores the same law
LAW_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "https://floclab/laws")


def fit_law_id(job_id: str) -> str:
    """The id of the law a fit-law job stores (deterministic in the job id)."""
    return str(uuid.uuid5(LAW_NAMESPACE, job_id))


class FitOptions(BaseModel):
    """The options of the fit (engine.laws.refit_law), bounded."""

    model_config = ConfigDict(extra="forbid")

    n_boot: int = Field(200, ge=0, le=10_000, description="bootstrap resamples of the runs")
    seed: int = Field(0, ge=0, le=2**63 - 1, description="seed of the bootstrap")


class FitLawRequest(BaseModel):
    """Refit the flocculation law from finished runs."""

    model_config = ConfigDict(extra="forbid")

    job_ids: list[str] = Field(..., min_length=1, description="sweep or simulate job ids")
    name: str | None = Field(None, description="name of the fitted law")
    options: FitOptions = Field(default_factory=FitOptions, description="passed to refit_law")


def gather_runs(store, job_ids: list[str]) -> list[dict]:
    """Per-run records {job_id, scene, summary} of the successful simulate runs.

    A sweep id contributes its successful children. Unknown ids or jobs that
    are not finished raise ValueError naming them.
    """
    runs, problems = [], []
    for job_id in job_ids:
        job = store.get(job_id)
        if job is None:
            problems.append(f"{job_id}: no such job")
            continue
        if job.process == "sweep":
            if job.status != "successful":
                problems.append(f"{job_id}: sweep is {job.status}")
                continue
            members = [c for c in store.children(job_id) if c.status == "successful"]
        elif job.process == "simulate":
            if job.status != "successful":
                problems.append(f"{job_id}: simulate job is {job.status}")
                continue
            members = [job]
        else:
            problems.append(f"{job_id}: a {job.process} job has no runs")
            continue
        for member in members:
            runs.append(
                {
                    "job_id": member.id,
                    "scene": member.inputs,
                    "summary": (member.outputs or {}).get("summary", {}),
                }
            )
    if problems:
        raise ValueError("cannot fit the law: " + "; ".join(problems))
    return runs


def _fit_law(inputs: dict, ctx: JobContext) -> dict:
    from floclab.engine import laws

    request = FitLawRequest.model_validate(inputs)
    runs = gather_runs(ctx.store, request.job_ids)
    records = [run["summary"]["record"] for run in runs if "record" in run["summary"]]
    skipped = [run["job_id"] for run in runs if "record" not in run["summary"]]
    if not records:
        raise ValueError("cannot fit the law: none of the runs has a fitted N_f(t) record")
    if ctx.should_stop():
        raise JobStopped("stopped before the fit")
    ctx.progress(0.1, f"fitting {len(records)} runs")
    name = request.name or f"refit of {len(records)} runs"
    law_id = fit_law_id(ctx.job_id) if ctx.job_id is not None else str(uuid.uuid4())
    options = {
        "description": name,
        **request.options.model_dump(exclude_unset=True),
        "law_id": law_id,
    }
    body = _dump(laws.refit_law(records, **options))
    if ctx.cancelled():  # dismissed or lost during the fit: store nothing
        raise JobStopped("the fit finished but the job is no longer this worker's")
    ctx.store_law(law_id, name, body)  # stored when (and only if) the job completes
    return {
        "law_id": law_id,
        "name": name,
        "n_runs": len(records),
        "skipped_runs": skipped,
        "law": body,
    }


# ---------------------------------------------------------------- calibrate
def _calibrate(inputs: dict, ctx: JobContext) -> dict:
    from floclab.engine import calibrate

    request = calibrate.CalibrationRequest.model_validate(inputs)
    return _dump(calibrate.calibrate(request))


# ------------------------------------------------------------------ predict
def _predict(inputs: dict, ctx: JobContext) -> dict:
    from floclab.engine import laws

    request = laws.PredictRequest.model_validate(inputs)
    law = None
    if request.law != "paper" and ctx.store is not None:
        stored = ctx.store.get_law(request.law)
        if stored is None:
            known = ", ".join(item["id"] for item in ctx.store.list_laws()) or "none"
            raise ValueError(f"law: no law with id {request.law!r}; known laws: {known}")
        law = laws.FittedLaw.model_validate(stored["body"])
    return _dump(laws.predict(request, law=law))


def execute_inline(process_id: str, inputs: dict, *, data_dir: Path, store=None) -> dict:
    """Run a (sync) process in the calling thread, without a job (e.g. predict)."""
    ctx = JobContext(job_id=None, data_dir=Path(data_dir), store=store)
    return get_process(process_id).execute(inputs, ctx)


register(
    Process(
        id="simulate",
        title="Simulate one scene",
        description="Run the cellular-flow DEM for one scene; outputs N_f(t), its fits "
        "and an H5MD trajectory.",
        version="1.0.0",
        inputs_ref="floclab.engine.scene:Scene",
        execute=_simulate,
    )
)
register(
    Process(
        id="sweep",
        title="Parameter sweep",
        description="A grid or Latin hypercube over scene parameters times seeds; one child "
        "simulate job per run; progress and status aggregate the children.",
        version="1.0.0",
        inputs_ref="floclab.engine.sweep:SweepRequest",
        execute=_sweep,
    )
)
register(
    Process(
        id="fit-law",
        title="Refit the flocculation law",
        description="Fit the paper's law (N_max and b power laws) to finished sweeps or runs "
        "and store it as a law.",
        version="1.0.0",
        inputs_ref="floclab.service.processes:FitLawRequest",
        execute=_fit_law,
    )
)
register(
    Process(
        id="calibrate",
        title="Calibrate a model on a measured series",
        description="Fit the free coefficients of Winterwerp, Kuprenas or the paper's law "
        "to a measured floc-size series.",
        version="1.0.0",
        inputs_ref="floclab.engine.calibrate:CalibrationRequest",
        execute=_calibrate,
    )
)
register(
    Process(
        id="predict",
        title="Predict floc size",
        description="Evaluate a flocculation law for given conditions (physical or "
        "dimensionless); fast, may run synchronously.",
        version="1.0.0",
        inputs_ref="floclab.engine.laws:PredictRequest",
        execute=_predict,
        sync=True,
    )
)
