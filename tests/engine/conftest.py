"""Shared helpers: synthetic N_f(t) series and hand-built Result objects.

The ``summary`` fixture (a synthetic run and its summary) serves both the figures' tests
(tests/engine/plots) and the analyze command's (tests/engine/cli).
"""

from __future__ import annotations

import numpy as np
import pytest
from floclab.engine.analysis import observables
from floclab.engine.dem.result import Result
from floclab.engine.dem.scene import Scene


def synthetic_nf(t, n_int, n_min, b, noise, rng, n_particles):
    """Integer N_f(t) = (n_int - n_min) e^(b t) + n_min + Gaussian noise, N_f(0) = n_int."""
    y = (n_int - n_min) * np.exp(b * t) + n_min + rng.normal(0.0, noise, t.size)
    y = np.clip(np.rint(y), 1, n_particles).astype(np.int32)
    y[0] = n_int
    return y


def labels_for(n_f, n_particles, rng):
    """(F, N) labels with exactly n_f[k] flocs in frame k (random partition)."""
    labels = np.empty((len(n_f), n_particles), dtype=np.int32)
    for k, m in enumerate(n_f):
        lab = np.concatenate([np.arange(m), rng.integers(0, m, n_particles - m)])
        rng.shuffle(lab)
        # renumber by each floc's lowest particle index, as the engine does
        _, first = np.unique(lab, return_index=True)
        order = np.argsort(first)
        remap = np.empty(m, dtype=np.int32)
        remap[order] = np.arange(m)
        labels[k] = remap[lab]
    return labels


def make_result(n_f, t, scene: Scene, rng, gap=None) -> Result:
    n = scene.n_particles
    f = len(t)
    return Result(
        scene=scene,
        t=np.asarray(t, dtype=float),
        positions=rng.uniform(0, 2, (f, n, 2)),
        velocities=np.zeros((f, n, 2)),
        omega=np.zeros((f, n)),
        labels=labels_for(n_f, n, rng),
        n_f=np.asarray(n_f, dtype=np.int32),
        gap=gap,
    )


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def helpers():
    """The helpers above, as a fixture (test modules do not import conftest)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        synthetic_nf=synthetic_nf, labels_for=labels_for, make_result=make_result
    )


@pytest.fixture
def summary():
    """A synthetic 100-particle run (N_f from 100 to 20, b = -0.1) and its summary."""
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 200.0 + 1e-9, 0.5)
    n_f = synthetic_nf(t, 100, 20, -0.1, 1.0, rng, 100)
    res = make_result(n_f, t, Scene(N=100, D=0.1, St=0.5, Co=0.005), rng)
    return res, observables.summarize(res)
