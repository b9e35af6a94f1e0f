"""The floclab engine: scene, DEM integrator, flocs, analysis and laws.

    from floclab.engine import Scene, simulate
    result = simulate(Scene(N=50, D=0.1, St=0.1, Co=5e-4))

Names are imported lazily so that using the laws alone does not load numba.
"""

from __future__ import annotations

import importlib

#: the package version, defined here only (pyproject.toml reads it)
__version__ = "0.2.0"

_EXPORTS = {
    "Scene": "floclab.engine.dem.scene",
    "Result": "floclab.engine.dem.result",
    "SimulationError": "floclab.engine.dem.errors",
    "simulate": "floclab.engine.analysis.continuation",
    "label_flocs": "floclab.engine.dem.flocs",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'floclab.engine' has no attribute {name!r}")
