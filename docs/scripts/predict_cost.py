"""predict's cost per call in process: floclab's law and the paper's (docs/analysis.md
"Where it still fails", the cost of a prediction).

Run under ``/work/tools/cpu-run --alone``: the median over 15 repeats of 200 calls of
each request, with the host speed probe (floclab.engine.bench.hostspeed) before and after.
"""

from __future__ import annotations

import json
import statistics
import timeit

from floclab.engine import laws
from floclab.engine.bench.hostspeed import probe_ms

CASE = {"St": 0.1, "Co": 5e-4, "D": 0.1, "phi": 0.0654, "rho_s": 1.0, "W": 0.0, "N": 50}
README = {"physical": {"G": 35, "D_p": 7e-6, "c": 0.05, "rho_p": 2500}, "n_f": 2.5}
REQUESTS = {
    "paper case, dimensionless, floclab's law (in range)": {
        "dimensionless": CASE,
        "law": "floclab",
        "calibration": "none",
    },
    "README example, floclab's law (extrapolated)": {
        **README,
        "t": [0, 600, 3600],
        "law": "floclab",
    },
    "README example, paper's law": {**README, "t": [0, 600, 3600]},
}


def main() -> None:
    for request in REQUESTS.values():
        laws.predict(request)  # the surrogate's factor, the calibrations, imports
    out: dict = {"probe_ms_before": probe_ms()}
    for name, request in REQUESTS.items():
        timer = timeit.Timer(lambda r=request: laws.predict(r))
        per_call = [timer.timeit(200) / 200 * 1e3 for _ in range(15)]
        out[name] = {"median_ms": statistics.median(per_call), "min_ms": min(per_call)}
    out["probe_ms_after"] = probe_ms()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
