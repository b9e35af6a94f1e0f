"""The processes through the worker's own code path (run_one) on a real store, in-process.

Runs jobs in the test process to keep it fast; test_workers.py covers the
worker processes themselves.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from floclab.engine.campaign.sweep import SweepRequest
from floclab.engine.dem.scene import Scene
from floclab.engine.laws import FittedLaw, b_coefficient, n_max
from floclab.service.executors.runner import run_one
from floclab.service.processes import (
    PROCESSES,
    FitLawRequest,
    LimitError,
    check_limits,
    execute_inline,
    gather_runs,
)
from floclab.service.settings import Settings
from floclab.service.store import db
from floclab.service.store.jobs import JobStore


@pytest.fixture()
def settings(tmp_path):
    settings = Settings(data_dir=tmp_path, workers=0, heartbeat_seconds=0.1)
    db.migrate(settings.database_url)
    return settings


@pytest.fixture()
def store(settings):
    store = JobStore.from_settings(settings)
    yield store
    store.close()


def run_next(store, settings, shutdown=None) -> tuple[str, object]:
    job = store.claim("test-worker")
    assert job is not None
    outcome = run_one(store, job, "test-worker", settings, shutdown)
    return outcome, store.get(job.id)


def test_every_process_has_an_importable_input_model():
    assert set(PROCESSES) >= {"simulate", "sweep", "fit-law", "calibrate", "predict"}
    for process in PROCESSES.values():
        assert process.available, process.id
        assert "properties" in process.inputs_model.model_json_schema()
    assert PROCESSES["predict"].inline and not PROCESSES["simulate"].inline


def test_what_each_process_declares_it_needs():
    """The executors, the lean path and the OpenAPI document read these declarations."""
    builtin = ("simulate", "sweep", "fit-law", "calibrate", "predict", "validate")
    needs = {pid: PROCESSES[pid].needs_store() for pid in builtin}
    assert needs == {
        "simulate": False,
        "sweep": True,
        "fit-law": True,
        "calibrate": True,  # stores its calibration
        "predict": True,
        "validate": True,  # stores its joint calibrations
    }
    predict = PROCESSES["predict"]
    assert not predict.needs_store({"law": "paper", "calibration": "lab-paper"})
    assert predict.needs_store({"law": "paper", "calibration": "some-stored-id"})
    assert predict.needs_store({"law": "a-stored-law"})
    assert [pid for pid, p in PROCESSES.items() if p.heavy_inputs] == ["sweep"]
    for process in PROCESSES.values():
        if process.example is not None:
            process.validate(process.example["inputs"])  # a valid request
    assert all(PROCESSES[pid].example for pid in needs)


def test_a_process_that_looks_up_references_must_declare_the_store():
    from floclab.service.processes import Process

    with pytest.raises(ValueError, match="read the store"):
        Process("x", "x", "", "1", "m:C", lambda i, c: {}, references=lambda i, s: None)


def test_simulate_writes_the_trajectory(store, settings, tmp_path):
    from floclab.engine.io.h5md import read_result

    store.submit("simulate", {"N": 6, "t_end": 1.5})
    outcome, job = run_next(store, settings)
    assert outcome == "successful", job.message
    result = read_result(tmp_path / job.outputs["trajectory"])
    assert result.n_particles == 6 and result.n_frames == 4
    assert job.outputs["summary"]["record"]["N"] == 6
    assert job.outputs["stats"]["steps"] > 0


def test_simulate_too_short_to_fit_still_succeeds(store, settings):
    store.submit("simulate", {"N": 4, "t_end": 0.5})
    outcome, job = run_next(store, settings)
    assert outcome == "successful"
    assert job.outputs["summary"]["error"].startswith("no fit")


def test_shutdown_releases_a_running_simulation(store, settings, tmp_path):
    shutdown = threading.Event()
    shutdown.set()  # the worker is asked to stop at the first chunk
    store.submit("simulate", {"N": 6, "t_end": 50.0})
    outcome, job = run_next(store, settings, shutdown)
    assert outcome == "released"
    assert job.status == "accepted" and job.attempts == 0
    assert not (tmp_path / "trajectories").exists() or not list(
        (tmp_path / "trajectories").iterdir()
    )


def test_a_simulation_finished_as_the_worker_shuts_down_is_completed(
    store, settings, tmp_path, monkeypatch
):
    import floclab.engine as engine

    shutdown = threading.Event()
    real = engine.simulate

    def simulate_then_shutdown(*args, **kwargs):
        result = real(*args, **kwargs)
        shutdown.set()  # the shutdown arrives after the engine's last chunk
        return result

    monkeypatch.setattr(engine, "simulate", simulate_then_shutdown)
    store.submit("simulate", {"N": 6, "t_end": 1.5})
    outcome, job = run_next(store, settings, shutdown)
    assert outcome == "successful" and job.status == "successful", job.message
    assert (tmp_path / job.outputs["trajectory"]).is_file()


def test_outputs_returned_during_shutdown_are_kept_but_dismissal_wins(store, settings):
    from floclab.service.processes import Process, register

    shutdown = threading.Event()

    def finish_then_shutdown(inputs, ctx):
        shutdown.set()
        if inputs.get("dismiss"):
            ctx.store.dismiss(ctx.job_id)
            deadline = time.monotonic() + 10
            while not ctx.cancelled() and time.monotonic() < deadline:  # the heartbeat sees it
                time.sleep(0.02)
        return {"done": True}

    register(
        Process(
            id="test-finish",
            title="",
            description="",
            version="0",
            inputs_ref="floclab.service.processes:FitLawRequest",
            execute=finish_then_shutdown,
        )
    )
    try:
        store.submit("test-finish", {})
        outcome, job = run_next(store, settings, shutdown)
        assert outcome == "successful" and job.outputs == {"done": True}
        shutdown.clear()
        store.submit("test-finish", {"dismiss": True})
        outcome, job = run_next(store, settings, shutdown)
        assert outcome == "stopped" and job.status == "dismissed" and job.outputs is None
    finally:
        PROCESSES.pop("test-finish")


def test_sweep_detaches_and_children_complete_it(store, settings):
    parent, _ = store.submit("sweep", {"base": {"N": 5, "t_end": 1.0}, "n_seeds": 2})
    outcome, job = run_next(store, settings)
    assert outcome == "detached" and job.status == "running" and job.worker_id is None
    assert [c.inputs["seed"] for c in store.children(parent.id)] == [0, 1]
    assert [run_next(store, settings)[0] for _ in range(2)] == ["successful"] * 2
    done = store.get(parent.id)
    assert done.status == "successful" and done.outputs["n_runs"] == 2


def _synthetic_runs(store, n=24, seed=1):
    """Finished simulate jobs whose records follow the paper's law (plus 5 % noise)."""
    rng = np.random.default_rng(seed)
    ids = []
    for i in range(n):
        rec = {
            "St": float(np.exp(rng.uniform(np.log(0.02), np.log(5)))),
            "Co": float(np.exp(rng.uniform(np.log(3e-4), np.log(2e-2)))),
            "D": float(rng.uniform(0.05, 0.1)),
            "phi": float(np.exp(rng.uniform(np.log(0.01), np.log(0.08)))),
            "rho_s": float(rng.uniform(1, 3)),
            "W": float(rng.uniform(0, 2)),
            "N": 400,
        }
        nm = float(n_max(rec["St"], rec["Co"], rec["D"], rec["phi"], rec["rho_s"], rec["W"]))
        nm = min(nm, 300.0)
        rec["n_f_min"] = 400 / nm * float(np.exp(rng.normal(0, 0.05)))
        rec["b"] = float(
            b_coefficient(rec["St"], rec["Co"], rec["D"], rec["phi"], rec["rho_s"], rec["W"])
        ) * float(np.exp(rng.normal(0, 0.05)))
        job, _ = store.submit("simulate", {"i": i})
        store.claim("w")
        store.complete(job.id, "w", {"summary": {"record": rec}})
        ids.append(job.id)
    return ids


def test_fit_law_stores_the_law(store, settings):
    ids = _synthetic_runs(store)
    fit, _ = store.submit(
        "fit-law", {"job_ids": ids, "name": "synthetic", "options": {"n_boot": 20}}
    )
    outcome, job = run_next(store, settings)
    assert outcome == "successful", job.message
    law = store.laws.get(job.outputs["law_id"])
    assert law["name"] == "synthetic" and law["source_job_id"] == fit.id
    fitted = FittedLaw.model_validate(law["body"])
    assert fitted.id == law["id"] and fitted.n_records == 24
    # predict with the stored law by its id
    out = execute_inline(
        "predict",
        {
            "dimensionless": {"St": 0.1, "Co": 1e-3, "D": 0.1, "phi": 0.03, "rho_s": 1.5},
            "law": law["id"],
        },
        data_dir=settings.data_dir,
        store=store,
    )
    assert out["law"] == law["id"] and out["N_max"] > 1


def _laws_of(store, job_id):
    return [law for law in store.laws.list() if law["source_job_id"] == job_id]


def test_fit_law_rerun_stores_its_law_once_with_an_id_from_the_job(store, settings):
    from floclab.service.processes import JobContext, fit_law_id, get_process

    ids = _synthetic_runs(store)
    fit, _ = store.submit("fit-law", {"job_ids": ids, "options": {"n_boot": 5}})
    first = store.claim("doomed", lease_seconds=0.05)
    # the first worker fits the law, then dies before it completes the job
    ctx = JobContext(job_id=fit.id, data_dir=settings.data_dir, store=store, worker_id="doomed")
    get_process("fit-law").execute(first.inputs, ctx)
    time.sleep(0.1)
    assert [j.id for j in store.requeue_expired()] == [fit.id]
    outcome, job = run_next(store, settings)
    assert outcome == "successful", job.message
    laws = _laws_of(store, fit.id)
    assert [law["id"] for law in laws] == [fit_law_id(fit.id)] == [job.outputs["law_id"]]
    assert laws[0]["body"]["id"] == fit_law_id(fit.id)


def test_fit_law_of_a_dismissed_job_stores_no_law(store, settings):
    ids = _synthetic_runs(store, n=8)
    fit, _ = store.submit("fit-law", {"job_ids": ids, "options": {"n_boot": 5}})
    job = store.claim("test-worker")
    store.dismiss(fit.id)  # before its heartbeat could tell the worker
    assert run_one(store, job, "test-worker", settings) == "stopped"
    assert store.get(fit.id).status == "dismissed"
    assert _laws_of(store, fit.id) == []


def test_fit_law_refuses_unfinished_or_unknown_jobs(store):
    queued, _ = store.submit("simulate", {"N": 3})
    with pytest.raises(ValueError) as err:
        gather_runs(store, [queued.id, "nope"])
    assert "simulate job is accepted" in str(err.value) and "nope: no such job" in str(err.value)


def test_predict_inline_and_unknown_law(store, settings):
    body = {"physical": {"G": 50, "D_p": 5e-6, "rho_p": 2650, "c": 0.05}, "t": [0, 60, 600]}
    out = execute_inline("predict", body, data_dir=settings.data_dir, store=store)
    assert len(out["D_f_um"]) == 3 and out["law"] == "paper"
    with pytest.raises(ValueError, match="no law with id 'ghost'"):
        execute_inline("predict", {**body, "law": "ghost"}, data_dir=settings.data_dir, store=store)


def test_calibrate_on_the_lab_series(store, settings):
    store.submit("calibrate", {"model": "winterwerp", "use_lab_data": True})
    outcome, job = run_next(store, settings)
    assert outcome == "successful", job.message
    assert set(job.outputs["coefficients"]) == {"k_A", "k_B"}


def test_bad_inputs_fail_the_job_with_the_reason(store, settings):
    store.submit("simulate", {"N": 3, "D": -1})
    outcome, job = run_next(store, settings)
    assert outcome == "failed" and "ValidationError" in job.message and "D" in job.message


def test_check_limits(settings):
    small = Settings(
        data_dir=settings.data_dir, max_particles=50, max_steps=10_000, max_sweep_runs=4
    )
    check_limits("simulate", Scene(N=50, t_end=1.0), small)
    with pytest.raises(LimitError) as err:
        check_limits("simulate", Scene(N=51, t_end=1.0), small)
    assert (err.value.limit, err.value.value, err.value.maximum) == ("max_particles", 51, 50)
    with pytest.raises(LimitError) as err:
        check_limits("simulate", Scene(N=5, t_end=10.0, dt=4e-4), small)
    # t_end / dt steps: 10 / 4e-4 = 25 000
    assert err.value.limit == "max_steps" and err.value.value == round(10.0 / 4e-4)
    sweep = SweepRequest(base={"N": 5, "t_end": 1.0}, grid={"Co": [1e-3, 2e-3, 3e-3]}, n_seeds=2)
    with pytest.raises(LimitError) as err:
        check_limits("sweep", sweep, small)
    assert err.value.limit == "max_sweep_runs" and err.value.value == 6
    big_scene = SweepRequest(base={"N": 60, "t_end": 1.0}, grid={"Co": [1e-3]})
    with pytest.raises(LimitError, match="max_particles"):
        check_limits("sweep", big_scene, small)
    check_limits("fit-law", FitLawRequest(job_ids=["a"]), small)


def test_output_frames_are_limited_by_the_default_settings(settings):
    # the reviewer's case: 5e6 frames of 2000 particles, about 480 GB of arrays
    huge = Scene(N=2000, Lx=20, Ly=20, t_end=2000, output_interval=0.0004, dt=4e-4)
    default = Settings(data_dir=settings.data_dir)
    assert default.max_trajectory_bytes == 2_000_000_000
    with pytest.raises(LimitError) as err:
        check_limits("simulate", huge, default)
    assert err.value.limit == "max_trajectory_bytes"
    assert (
        err.value.value == (huge.n_samples + 1) * 2000 * 48 and err.value.maximum == 2_000_000_000
    )
    sweep = SweepRequest(base={"N": 2000, "Lx": 20, "Ly": 20, "t_end": 2000}, grid={"Co": [1e-3]})
    check_limits("sweep", sweep, default)  # the default sampling (0.5) is small
    fine = SweepRequest(
        base={"N": 10, "t_end": 1.0, "output_interval": 0.0004, "dt": 4e-4}, grid={"Co": [1e-3]}
    )
    with pytest.raises(LimitError, match="max_trajectory_bytes"):
        check_limits(
            "sweep", fine, Settings(data_dir=settings.data_dir, max_trajectory_bytes=10_000)
        )


def test_outputs_are_made_json_safe(store, settings):
    from floclab.service.processes import PROCESSES, Process, register

    register(
        Process(
            id="test-numpy",
            title="",
            description="",
            version="0",
            inputs_ref="floclab.service.processes:FitLawRequest",
            execute=lambda inputs, ctx: {
                "n": np.int64(3),
                "x": np.arange(2) / 2,
                "bad": float("nan"),
            },
        )
    )
    register(
        Process(
            id="test-object",
            title="",
            description="",
            version="0",
            inputs_ref="floclab.service.processes:FitLawRequest",
            execute=lambda inputs, ctx: {"obj": object()},
        )
    )
    try:
        store.submit("test-numpy", {})
        outcome, job = run_next(store, settings)
        assert outcome == "successful" and job.outputs == {"n": 3, "x": [0.0, 0.5], "bad": None}
        store.submit("test-object", {})
        outcome, job = run_next(store, settings)
        assert outcome == "failed" and "not JSON" in job.message
    finally:
        PROCESSES.pop("test-numpy")
        PROCESSES.pop("test-object")
