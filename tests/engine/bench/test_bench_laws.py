"""`floclab bench laws` (floclab.engine.bench.laws)."""

import numpy as np
import pytest
from floclab.engine import laws
from floclab.engine.calibration import fit as calibration_fit


def test_bench_laws_reports_what_it_computed():
    """`floclab bench laws` times the law and the calibration it names (it prints the
    throughput; no timing is asserted here): its figures are those of the direct calls."""
    from floclab.engine.bench import laws as bench_laws

    rep = bench_laws.run(points=2000, repeat=2, model="paper", seed=3)
    law = rep["law"]
    direct = laws.predict_physical_arrays(n_f=2.0, a1=500.0, a2=35.0, **bench_laws._inputs(2000, 3))
    assert law["points"] == 2000
    assert law["median_D_f_eq_um"] == pytest.approx(np.median(direct["D_f_eq_um"]), rel=1e-12)
    assert law["points_per_s"] == pytest.approx(law["points"] / law["wall_s"])
    (cal,) = rep["calibration"]
    ref = calibration_fit.calibrate({"model": "paper", "use_lab_data": True})
    assert cal["model"] == "paper"
    assert cal["coefficients"] == pytest.approx(ref["coefficients"], rel=1e-9)
    assert cal["residual_rms_um"] == pytest.approx(ref["residual_rms_um"], rel=1e-9)
    with pytest.raises(ValueError, match="points must be >= 1"):
        bench_laws.run(points=0)
