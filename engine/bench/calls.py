"""``floclab bench calls``: the per-call costs that the kernels' comments rest on.

Three choices in the code are made for a cost per call that no whole-run
benchmark shows on its own; this measures each against the alternative the
code avoids (docs/numerics.md, "The figures behind the kernels' comments"):

* ``laws.evaluation.log_inputs`` tests a scalar input as a float, not with
  ``np.all`` on a 0-d array;
* ``dem.flow.sincospi`` evaluates sin and cos of pi x by polynomials in one
  flat loop instead of calling libm's ``sin`` and ``cos``;
* ``dem.runner`` calls the kernels' compiled entry points, skipping numba's
  typing of the record arguments at every call.

Each figure is the best of 7 timings (the least disturbed by other load),
printed beside the host speed probe; run it under ``cpu-run --alone``.
"""

from __future__ import annotations

import argparse
import json
import math
import timeit
from typing import Any

import numpy as np
from floclab.engine.bench import hostspeed

REPEAT = 7


def _best(stmt: str, number: int, names: dict[str, Any]) -> float:
    """Seconds a call: the best of REPEAT timings of ``number`` calls."""
    return min(timeit.repeat(stmt, number=number, repeat=REPEAT, globals=names)) / number


def scalar_test(number: int) -> dict[str, float]:
    """log_inputs' validity test of one scalar: np.all on a 0-d array, then as a float."""
    names = {"np": np, "math": math, "a": np.asarray(2.0)}
    return {
        "np_all_us": _best("np.all(np.isfinite(a)) and np.all(a > 0)", number, names) * 1e6,
        "float_us": _best("math.isfinite(float(a)) and float(a) > 0", number, names) * 1e6,
    }


def sin_cos(n: int, number: int) -> dict[str, float]:
    """sin and cos of pi x over n coordinates in a flat loop: libm against sincospi."""
    from floclab.engine.dem.flow import sincospi
    from numba import njit

    @njit
    def libm(x, s, c):
        for k in range(x.shape[0]):
            s[k] = math.sin(math.pi * x[k])
            c[k] = math.cos(math.pi * x[k])

    @njit
    def polynomial(x, s, c):
        for k in range(x.shape[0]):
            s[k], c[k] = sincospi(x[k])

    x = np.random.default_rng(0).uniform(0.0, 2.0, n)
    s, c = np.empty_like(x), np.empty_like(x)
    libm(x, s, c)
    polynomial(x, s, c)
    names = {"libm": libm, "polynomial": polynomial, "x": x, "s": s, "c": c}
    return {
        "libm_ns": _best("libm(x, s, c)", number, names) / n * 1e9,
        "sincospi_ns": _best("polynomial(x, s, c)", number, names) / n * 1e9,
    }


def kernel_call(number: int) -> dict[str, float]:
    """integrate.advance of 0 steps (N = 50): through the dispatcher, then its entry point."""
    from floclab.engine.dem import integrate as ig
    from floclab.engine.dem.runner import Run
    from floclab.engine.dem.scene import Scene

    st = Run(Scene(N=50, D=0.1, St=0.1, Co=5e-4, t_end=1.0)).st
    args = (0, st.particles, st.lists, st.step, st.pair, st.flow, st.info, st.stats)
    ig.advance(*args)
    signature = tuple(ig.advance.typeof_pyval(a) for a in args)
    compiled: Any = ig.advance.overloads[signature]  # numba's CompileResult
    entry = compiled.entry_point
    names = {"dispatcher": ig.advance, "entry": entry, "args": args}
    return {
        "dispatcher_us": _best("dispatcher(*args)", number, names) * 1e6,
        "entry_point_us": _best("entry(*args)", number, names) * 1e6,
    }


def run(quick: bool = False) -> dict[str, Any]:
    scale = 20 if quick else 1
    start = hostspeed.probe_ms()
    out: dict[str, Any] = {
        "scalar_test": scalar_test(20_000 // scale),
        "sin_cos": sin_cos(20_000, 200 // scale),
        "kernel_call": kernel_call(2_000 // scale),
    }
    out["probe_ms"] = [start, hostspeed.probe_ms()]
    return out


def format_result(out: dict[str, Any]) -> str:
    a, f, k = out["scalar_test"], out["sin_cos"], out["kernel_call"]
    return "\n".join(
        [
            f"scalar input test (laws.evaluation.log_inputs): np.all on a 0-d array "
            f"{a['np_all_us']:.2f} us a call, as a float {a['float_us']:.2f} us",
            f"sin and cos of pi x (dem.flow): libm {f['libm_ns']:.1f} ns a coordinate, "
            f"sincospi {f['sincospi_ns']:.1f} ns ({f['libm_ns'] / f['sincospi_ns']:.1f} times)",
            f"kernel call (dem.runner), advance of 0 steps at N = 50: dispatcher "
            f"{k['dispatcher_us']:.1f} us, compiled entry point {k['entry_point_us']:.1f} us "
            f"(typing: {k['dispatcher_us'] - k['entry_point_us']:.1f} us a call)",
            hostspeed.describe(*out["probe_ms"]),
        ]
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="20x fewer calls (smoke test)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of lines")


def main(args: argparse.Namespace | None = None) -> int:
    if args is None:
        parser = argparse.ArgumentParser(prog="floclab bench calls", description=__doc__)
        add_arguments(parser)
        args = parser.parse_args()
    out = run(quick=args.quick)
    print(json.dumps(out) if args.json else format_result(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
