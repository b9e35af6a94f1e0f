"""How fast this core is right now: a fixed pure-Python loop, timed in CPU.

The benchmarks print it next to their figures because on a shared virtual
machine the same core runs the same code up to twice as slowly from one
minute to the next (a busy neighbour on the physical core, the hypervisor's
scheduling), without any steal time showing (the probe's range on this
machine: docs/numerics.md, "The figures behind the kernels' comments"). A figure is
comparable with another taken at a similar probe; a before/after ratio
measured in one run (alternated) needs no correction.
"""

from __future__ import annotations

import statistics
import time

#: additions in one probe, and probes whose median is reported
PROBE_ITERATIONS = 2_000_000
PROBE_REPEAT = 5


def _loop(n: int) -> int:
    s = 0
    for i in range(n):
        s += i
    return s


def probe_ms(repeat: int = PROBE_REPEAT, iterations: int = PROBE_ITERATIONS) -> float:
    """Median CPU milliseconds of ``repeat`` runs of the fixed loop."""
    if repeat < 1 or iterations < 1:
        raise ValueError("repeat and iterations must be at least 1")
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        _loop(iterations)
        times.append((time.process_time() - t0) * 1e3)
    return statistics.median(times)


def describe(start_ms: float, end_ms: float) -> str:
    """The benchmarks' footer line: the probe before and after their runs."""
    return (
        f"host speed probe ({PROBE_ITERATIONS // 1_000_000} M Python additions, CPU, "
        f"median of {PROBE_REPEAT}; lower is faster): {start_ms:.0f} ms at start, "
        f"{end_ms:.0f} ms at the end"
    )
