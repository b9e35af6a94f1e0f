"""PNG plots of a finished run, drawn once from its trajectory and then served from disk.

The drawing is the analysis engine's (:mod:`floclab.engine.plots`); this
module only decides where the file goes and writes it atomically, so two
requests racing for the same plot both get a complete file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def cached_png(name: str, trajectory: Path, out: Path) -> Path:
    """The plot ``name`` ('nf' or 'sizes') of the run in ``trajectory``, at ``out``."""
    if out.is_file():
        return out
    from floclab.engine.h5md import read_result

    result = read_result(trajectory)
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".png", dir=out.parent)
    os.close(fd)
    try:
        _draw(name, result, Path(tmp))
        os.replace(tmp, out)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return out


def _draw(name: str, result, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from floclab.engine import plots

    if name == "nf":
        plots.plot_nf(result, path)
    else:
        plots.plot_sizes(result, path)
