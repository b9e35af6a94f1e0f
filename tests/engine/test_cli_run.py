"""`floclab run` as a user meets it: a real subprocess, files on disk."""

import json
import subprocess
import sys

import h5py
import numpy as np

CLI = [sys.executable, "-m", "floclab.service.cli"]


def test_run_writes_trajectory_and_summary(tmp_path):
    scene = {"kind": "binary", "Co": 2e-3, "t_end": 1.0, "output_interval": 0.05}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    proc = subprocess.run(
        CLI + ["run", "scene.json", "--out", "run.h5", "--summary", "s.json"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "100.0%" in proc.stderr  # the progress bar reached the end
    summary = json.loads((tmp_path / "s.json").read_text())
    for key in ("n_f", "t", "n_f_min", "b", "t_char", "gap"):
        assert key in summary
    assert len(summary["t"]) == len(summary["n_f"]) == len(summary["gap"]) == 21
    assert abs(summary["gap"][0] - 0.1 / 40) < 1e-12  # starts at lambda / 2
    assert summary["b"] <= 0
    with h5py.File(tmp_path / "run.h5") as f:
        pos = f["particles/trajectory/position/value"][()]
        assert pos.shape == (21, 2, 3)
        assert np.all(pos[..., 2] == 0)


def test_run_refuses_a_bad_scene_naming_the_field(tmp_path):
    (tmp_path / "bad.json").write_text(json.dumps({"N": 10, "D": -1, "St": 0.1}))
    proc = subprocess.run(
        CLI + ["run", "bad.json", "--out", "x.h5"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "D:" in proc.stderr and "greater than 0" in proc.stderr
    assert not (tmp_path / "x.h5").exists()


def test_run_reports_a_numerical_failure(tmp_path):
    # a tight overlap bound that a fast collision must exceed: a clean failure
    scene = {"kind": "binary", "Co": 0.025, "t_end": 2.0, "max_overlap": 0.0005}
    (tmp_path / "s.json").write_text(json.dumps(scene))
    proc = subprocess.run(
        CLI + ["run", "s.json", "--quiet"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert "simulation failed" in proc.stderr and "particles [0, 1]" in proc.stderr
