"""`floclab export`: GSD and LAMMPS dump files read back with each format's own reader."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from floclab.engine.dem.result import Result
from floclab.engine.dem.scene import Scene
from floclab.engine.io.export import default_output, export


@pytest.fixture()
def result() -> Result:
    """A hand-made run (shapes as simulate() returns them) in a non-square box."""
    scene = Scene(N=30, D=0.08, Lx=4.0, t_end=2.0)
    rng = np.random.default_rng(7)
    frames, n = scene.n_samples + 1, scene.n_particles
    labels = rng.integers(0, 5, size=(frames, n)).astype(np.int32)
    return Result(
        scene=scene,
        t=np.arange(frames) * scene.steps_per_sample * scene.time_step,
        positions=rng.random((frames, n, 2)) * [scene.Lx, scene.Ly],
        velocities=rng.normal(size=(frames, n, 2)),
        omega=rng.normal(size=(frames, n)),
        labels=labels,
        n_f=np.array([np.unique(row).size for row in labels], np.int32),
    )


def test_gsd_reads_back_with_gsd_hoomd(tmp_path, result):
    gsd_hoomd = pytest.importorskip("gsd.hoomd")
    path = export(result, tmp_path / "run.gsd", "gsd")
    scene = result.scene
    with gsd_hoomd.open(str(path), mode="r") as traj:
        assert len(traj) == result.n_frames
        for k, frame in enumerate(traj):
            assert frame.configuration.dimensions == 2
            np.testing.assert_allclose(frame.configuration.box, [4.0, 2.0, 0, 0, 0, 0])
            assert frame.configuration.step == k * scene.steps_per_sample
            assert frame.particles.N == 30 and frame.particles.types == ["P"]
            np.testing.assert_allclose(frame.particles.diameter, 0.08, rtol=1e-7)
            # HOOMD's box is centred on the origin: the shift is undone exactly
            pos = frame.particles.position
            assert np.all(np.abs(pos[:, 0]) <= 2.0) and np.all(np.abs(pos[:, 1]) <= 1.0)
            np.testing.assert_allclose(
                pos[:, :2] + frame.log["floclab/origin"], result.positions[k], rtol=1e-6
            )
            assert np.all(pos[:, 2] == 0)
            np.testing.assert_allclose(
                frame.particles.velocity[:, :2], result.velocities[k], rtol=1e-6
            )
            np.testing.assert_array_equal(frame.log["particles/floc_label"], result.labels[k])
            np.testing.assert_allclose(frame.log["particles/omega"], result.omega[k])
            assert frame.log["floclab/time"][0] == pytest.approx(result.t[k])
            assert frame.log["floclab/n_f"][0] == result.n_f[k]


def test_lammps_dump_reads_back_with_mdanalysis(tmp_path, result):
    mda = pytest.importorskip("MDAnalysis")
    path = export(result, tmp_path / "run.lammpstrj", "lammps-dump")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the topology guesser: no atom names in a dump
        universe = mda.Universe(
            str(path),
            format="LAMMPSDUMP",
            topology_format="LAMMPSDUMP",
            additional_columns=["floc", "omegaz"],
            dt=result.scene.time_step,  # TIMESTEP is the integration step
        )
    traj = universe.trajectory
    assert universe.atoms.n_atoms == 30 and traj.n_frames == result.n_frames
    for ts in traj:
        k = ts.frame
        np.testing.assert_allclose(ts.positions[:, :2], result.positions[k], rtol=1e-6)
        np.testing.assert_allclose(ts.velocities[:, :2], result.velocities[k], rtol=1e-6)
        np.testing.assert_allclose(ts.dimensions, [4.0, 2.0, 1.0, 90, 90, 90])
        np.testing.assert_array_equal(ts.data["floc"], result.labels[k])
        np.testing.assert_allclose(ts.data["omegaz"], result.omega[k], rtol=1e-12)
        assert ts.data["step"] == k * result.scene.steps_per_sample
        assert ts.time == pytest.approx(result.t[k], rel=1e-9)


def test_unknown_format_and_default_names(tmp_path, result):
    with pytest.raises(ValueError, match="unknown format 'xyz'"):
        export(result, tmp_path / "x", "xyz")
    assert default_output(tmp_path / "run.h5md", "gsd").name == "run.gsd"
    assert default_output(tmp_path / "run.h5md", "lammps-dump").name == "run.lammpstrj"


def test_an_export_that_fails_keeps_what_the_file_held(tmp_path, result, monkeypatch):
    """Through the one atomic writer: a failed export leaves the old file and no temporary."""
    import floclab.engine.io.export as export_module

    target = tmp_path / "run.lammpstrj"
    export(result, target, "lammps-dump")
    before = target.read_bytes()

    def half_then_fail(res, path):
        path.write_text("ITEM: TIMESTEP\n")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export_module, "write_lammps_dump", half_then_fail)
    with pytest.raises(OSError):
        export(result, target, "lammps-dump")
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.lammpstrj"]


def test_the_command_line_s_result_files_go_through_the_atomic_writer():
    """Every writer of a result file names engine.io.atomic (docs: its module docstring)."""
    import inspect

    from floclab.engine.campaign import design
    from floclab.engine.cli import run, validate
    from floclab.engine.io import export as export_module
    from floclab.engine.validation import campaign_width

    for module in (design, run, validate, export_module, campaign_width):
        source = inspect.getsource(module)
        assert "floclab.engine.io.atomic import" in source, module.__name__
        assert ".write_text(" not in source.replace("# ", ""), module.__name__
