"""Physical <-> dimensionless conversion (docs/model.md §10.2)."""

import math

import numpy as np
import pytest
from floclab.engine.calibration import units

TRAN = dict(G=50.0, rho_f=1000.0, mu=1e-3, D_p=5e-6, rho_p=2650.0, A_H=1e-20, c=0.05)


def test_hand_checked_tran_case():
    d = units.to_dimensionless(**TRAN)
    # by hand: L = (1e-3 / (1000 * 50))^0.5 = 1.414214e-4 m, U0 = 50 L / 4
    assert d["L"] == pytest.approx(1.414214e-4, rel=1e-6)
    assert d["U0"] == pytest.approx(1.767767e-3, rel=1e-6)
    assert d["T"] == pytest.approx(0.08, rel=1e-12)  # 4 / G
    assert d["D"] == pytest.approx(0.03535534, rel=1e-6)  # 5e-6 / L
    assert d["rho_s"] == pytest.approx(2.65, rel=1e-12)
    # St = U0 rho_p D_p^2 / (18 L mu) = 1.767767e-3 * 2650 * 25e-12 / (18 * 1.414214e-4 * 1e-3)
    assert d["St"] == pytest.approx(4.600694e-5, rel=1e-5)
    # Co = A_H / (16 (D_p/20) (2.5e-4 D_p)) / (rho_f U0^2 L^2) = 1e-11 N / 6.25e-11 N
    assert d["Co"] == pytest.approx(0.16, rel=1e-9)
    # phi = c / rho_p
    assert d["phi"] == pytest.approx(1.886792e-5, rel=1e-6)
    # W = (1650 * 9.80665 * 25e-12 / 18e-3) / U0 = 2.247357e-5 / 1.767767e-3
    assert d["W"] == pytest.approx(0.01271296, rel=1e-5)


def test_stokes_number_is_not_independent():
    rng = np.random.default_rng(0)
    n = 50
    d = units.to_dimensionless(
        G=rng.uniform(5, 200, n),
        rho_f=rng.uniform(990, 1030, n),
        mu=rng.uniform(8e-4, 1.5e-3, n),
        D_p=rng.uniform(1e-6, 3e-5, n),
        rho_p=rng.uniform(1500, 2700, n),
        A_H=rng.uniform(1e-21, 1e-19, n),
        c=rng.uniform(0.01, 1, n),
    )
    np.testing.assert_allclose(d["St"], d["rho_s"] * d["D"] ** 2 / 72.0, rtol=1e-12)


def test_round_trip_physical_dimensionless_physical():
    rng = np.random.default_rng(1)
    n = 200
    phys = dict(
        G=rng.uniform(5, 200, n),
        rho_f=rng.uniform(990, 1030, n),
        mu=rng.uniform(8e-4, 1.5e-3, n),
        D_p=rng.uniform(1e-6, 3e-5, n),
        rho_p=rng.uniform(1500, 2700, n),
        A_H=rng.uniform(1e-21, 1e-19, n),
        c=rng.uniform(0.01, 1, n),
    )
    for mapping in ("volume", "spacing"):
        d = units.to_dimensionless(**phys, c_to_phi=mapping)
        back = units.to_physical(
            D=d["D"],
            rho_s=d["rho_s"],
            Co=d["Co"],
            phi=d["phi"],
            W=d["W"],
            G=phys["G"],
            rho_f=phys["rho_f"],
            mu=phys["mu"],
            c_to_phi=mapping,
        )
        for key in ("D_p", "rho_p", "A_H", "c"):
            np.testing.assert_allclose(back[key], phys[key], rtol=1e-12)
        np.testing.assert_allclose(back["St"], d["St"], rtol=1e-12)
        v_s = units.settling_velocity(phys["D_p"], phys["rho_p"], phys["rho_f"], phys["mu"])
        np.testing.assert_allclose(back["v_s"], v_s, rtol=1e-12)


def test_round_trip_dimensionless_physical_dimensionless():
    flow = dict(G=35.0, rho_f=998.2, mu=1.0e-3)
    dim = dict(D=0.05, rho_s=2.5, Co=0.003, phi=2e-5)
    phys = units.to_physical(**dim, **flow)
    d = units.to_dimensionless(
        **flow, D_p=phys["D_p"], rho_p=phys["rho_p"], A_H=phys["A_H"], c=phys["c"], W=0.3
    )
    for key, value in dim.items():
        assert d[key] == pytest.approx(value, rel=1e-12)
    assert d["W"] == 0.3
    assert d["St"] == pytest.approx(2.5 * 0.05**2 / 72, rel=1e-12)


def test_spacing_mapping_by_hand():
    phi_v = 0.05 / 2650
    assert units.concentration_to_phi(0.05, 2650.0, "spacing") == pytest.approx(
        (math.pi / 6) ** (1 / 3) * phi_v ** (2 / 3), rel=1e-12
    )


def test_water_at_20c():
    w = units.water_properties(20.0)
    assert w["rho_f"] == pytest.approx(998.21, abs=0.02)
    assert w["mu"] == pytest.approx(1.0016e-3, rel=0.01)  # IAPWS value 1.0016 mPa s


@pytest.mark.parametrize(
    "field,value", [("G", -1.0), ("D_p", 0.0), ("c", float("nan")), ("A_H", -1e-20)]
)
def test_bad_input_names_the_field(field, value):
    kw = dict(TRAN)
    kw[field] = value
    with pytest.raises(ValueError, match=field):
        units.to_dimensionless(**kw)


def test_light_particles_need_an_explicit_w():
    kw = dict(TRAN, rho_p=900.0)
    with pytest.raises(ValueError, match="W"):
        units.to_dimensionless(**kw)
    assert units.to_dimensionless(**kw, W=0.0)["W"] == 0.0


# -------------------------------------------- plain floats: bitwise the array path
def _positive_floats(low: float, high: float):
    from hypothesis import strategies as st

    return st.floats(low, high, allow_nan=False, allow_infinity=False)


def _physical_inputs():
    from hypothesis import strategies as st

    return st.fixed_dictionaries(
        {
            "G": _positive_floats(1e-3, 1e4),
            "rho_f": _positive_floats(500.0, 2000.0),
            "mu": _positive_floats(1e-5, 1e-1),
            "D_p": _positive_floats(1e-8, 1e-3),
            "rho_p": _positive_floats(2000.0, 8000.0),  # heavier than the fluid
            "A_H": _positive_floats(1e-23, 1e-17),
            "c": _positive_floats(1e-6, 100.0),
        },
        optional={"W": _positive_floats(0.0, 10.0), "g": _positive_floats(0.1, 30.0)},
    )


def _bits(d: dict) -> dict:
    return {k: float(np.asarray(v).reshape(-1)[0]).hex() for k, v in d.items()}


def test_plain_floats_give_the_array_paths_bits():
    """to_dimensionless of floats takes _to_dimensionless_floats; its results must be
    the bits of the numpy path (here through one-element arrays, which take it)."""
    from hypothesis import given, settings

    @settings(max_examples=400, deadline=None)
    @given(_physical_inputs())
    def check(inputs):
        floats = units.to_dimensionless(**inputs)
        fast = units._to_dimensionless_floats(
            **{"W": None, "g": units.GRAVITY, "c_to_phi": "volume", **inputs}
        )
        assert fast == floats and all(type(v) is float for v in floats.values())
        arrays = units.to_dimensionless(
            **{k: np.array([v]) if k not in ("g",) else v for k, v in inputs.items()}
        )
        assert _bits(floats) == _bits(arrays)

    check()
    fast = units._to_dimensionless_floats(**TRAN, W=None, g=units.GRAVITY, c_to_phi="volume")
    assert fast is not None and _bits(fast) == _bits(units.to_dimensionless(**TRAN))


@pytest.mark.parametrize(
    "change",
    [
        {"G": 0.0},
        {"G": -1.0},
        {"mu": math.inf},
        {"D_p": math.nan},
        {"A_H": 0.0},
        {"W": -0.1},
        {"c": 5000.0},  # phi >= 1
        {"rho_p": 900.0, "W": None},  # lighter than water: W < 0
    ],
)
def test_plain_floats_refuse_what_the_array_path_refuses_with_its_message(change):
    inputs = {**TRAN, **change}
    assert units._to_dimensionless_floats(
        **{**dict(W=None, g=units.GRAVITY, c_to_phi="volume"), **inputs}
    ) is None  # fmt: skip
    # the array path raises, with the message it always gave for these floats
    with pytest.raises(ValueError, match=next(iter(change)) if "c" not in change else "phi >= 1"):
        units.to_dimensionless(**inputs)


def test_a_denominator_that_underflows_takes_the_array_path():
    """A tiny viscosity makes rho_f U0^2 L^2 underflow to 0: plain floats would raise
    ZeroDivisionError (a 500 of predict, found by the lean path's generated requests);
    the float path hands it to the array path, which gives Co = inf as it always did."""
    inputs = {**TRAN, "G": 1.0, "mu": 2.766096138097406e-198, "c": 1.0}
    assert units._to_dimensionless_floats(
        **{**dict(W=None, g=units.GRAVITY, c_to_phi="volume"), **inputs}
    ) is None  # fmt: skip
    with np.errstate(divide="ignore"):
        d = units.to_dimensionless(**inputs)
    assert math.isinf(float(d["Co"])) and math.isfinite(float(d["St"]))


def test_the_spacing_mapping_of_floats_takes_the_array_path():
    d = units.to_dimensionless(**TRAN, c_to_phi="spacing")
    assert units._to_dimensionless_floats(
        **TRAN, W=None, g=units.GRAVITY, c_to_phi="spacing"
    ) is None  # fmt: skip
    assert d["phi"] == pytest.approx((math.pi / 6) ** (1 / 3) * (0.05 / 2650) ** (2 / 3))
