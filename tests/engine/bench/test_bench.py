"""The isolation measure of `floclab bench engine --isolation`; `floclab bench calls`."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
from floclab.engine import Scene
from floclab.engine.bench.engine import isolated_share


def test_isolated_share_counts_particles_without_a_partner_in_range():
    scene = Scene(N=3, D=0.1)
    h = scene.lub_range
    # frame 0: particles 0 and 1 at gap h/2 (across the periodic edge), 2 far away;
    # frame 1: gap just beyond h, so all three are isolated
    frames = np.array(
        [
            [[0.02, 1.0], [2.02 - (0.1 + h / 2), 1.0], [1.0, 1.0]],
            [[0.02, 1.0], [2.02 - (0.1 + 1.01 * h), 1.0], [1.0, 1.0]],
        ]
    )
    result = SimpleNamespace(scene=scene, positions=frames)
    assert isolated_share(result) == pytest.approx((1 + 3) / 6)


def test_host_speed_probe_times_its_loop_in_cpu():
    from floclab.engine.bench import hostspeed

    short = hostspeed.probe_ms(repeat=3, iterations=100_000)
    long = hostspeed.probe_ms(repeat=3, iterations=2_000_000)
    # 20 times the work: even a core slowed two-fold between the two keeps them apart
    assert 0 < short < long / 4
    with pytest.raises(ValueError):
        hostspeed.probe_ms(repeat=0)
    assert "3 ms at start, 4 ms at the end" in hostspeed.describe(3.2, 4.4)


def test_bench_calls_measures_each_cost_against_its_alternative(capsys):
    """`floclab bench calls --quick` (docs/numerics.md): every figure measured and printed."""
    from floclab.service.cli.main import main

    assert main(["bench", "calls", "--quick", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    figures = [v for part in ("scalar_test", "sin_cos", "kernel_call") for v in out[part].values()]
    assert len(figures) == 6 and all(0 < v < 1e4 for v in figures)
    assert len(out["probe_ms"]) == 2
