"""Scene: every parameter of one cellular-flow run, validated, with derived constants.

Everything is dimensionless (docs/model.md §1.1): lengths by the vortex size L, velocities
by U0, time by L/U0, masses by rho_f L^3, forces by rho_f U0^2 L^2.

A :class:`Scene` is the single input of :func:`floclab.engine.simulate`. It is a
frozen pydantic model, so the same JSON gives the same scene and the same run.
Impossible input is refused here, before any work, with the field and the
reason in the message (pydantic's ValidationError lists ``loc`` and ``msg``).

Decisions the paper leaves open (docs/model.md §12) are made here:

* ``T_c`` (contact duration) and ``substeps`` (dt = T_c / substeps) default
  to :func:`default_numerics`, the cheapest setting whose bias in N_f,min, b
  and t_char stays below the seed-to-seed standard error at every corner of
  Table 1 (`floclab bench accuracy`, docs/numerics.md). A cheap scene (the
  binary scene: its trajectory is what it measures) also resolves the
  splitting of its normal lubrication (CHEAP_LUB_DT, docs/numerics.md
  "Cheap scenes"). An explicit ``T_c``, ``substeps`` or ``dt`` overrides it.
* The approach speed ``u_in`` that sets the Hertz stiffness has a floor
  (``u_in_floor``, default: the speed a pair gains when cohesion pulls it
  across its whole range, sqrt(4 Co lambda / (3 m_e)), and never below 1e-3):
  slow, cohesion-driven contacts would otherwise get an unbounded stiffness.
* A run fails loudly when an overlap exceeds ``max_overlap`` (default 0.05 D).
* The flow has period 2 in x and y, so the box sides must be multiples of 2.

Long module: the Scene is the input schema the engine and the service
publish: its fields, their validation, the default numerics they resolve to
and the derived constants are read in one place, beside the decisions above.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

if TYPE_CHECKING:
    from floclab.engine.dem.flow import CellularFlow

# Collision-model constants of Ray, Kempe & Froehlich (2015), as used by
# Biegert, Vowinckel & Meiburg (2017).
TAU0 = 3.218
A_COEF = 1.111
A_RAY = 0.716
B_RAY = 0.830
C_RAY = 0.744

# Ranges as fractions of D (docs/model.md §1.4).
ZETA_MIN_OVER_D = 0.0015
LUB_RANGE_OVER_D = 0.1  # h
COH_RANGE_OVER_D = 0.05  # lambda = h / 2

#: The paper's Table 1 ranges (Zhao et al. 2020) of the dimensionless inputs:
#: sweeps sample them, predictions warn outside them.
TABLE1_RANGES: dict[str, tuple[float, float]] = {
    "D": (0.04, 0.1),
    "phi": (0.0042, 0.0916),
    "rho_s": (1.0, 3.0),
    "W": (0.0, 2.0),
    "St": (0.01, 9.0),
    "Co": (0.00015, 0.025),
}

#: ceiling of the default contact duration, as a fraction of D, and steps
#: per collision (docs/numerics.md: the work-precision study behind them):
#: TC_OVER_D at D >= TC_FULL_D, falling linearly to TC_OVER_D_DENSE at
#: D <= TC_DENSE_D (see tc_ceiling)
TC_OVER_D = 0.075
TC_OVER_D_DENSE = 0.04
TC_FULL_D = 0.1
TC_DENSE_D = 0.04
SUBSTEPS = 6
#: a default dt stays within this fraction of the explicit tangential
#: lubrication's stability limit (Scene.explicit_stability_limit, itself a
#: quarter of where the scheme goes unstable): for accuracy, not stability.
#: At St = 0.01 (D = 0.1, 60 seeds against the reference, paired) N_f,min
#: was 0.47 +- 0.10 flocs low at dt = 0.92 of the limit (6 steps),
#: 0.25 +- 0.13 at 0.46 (12 steps) and 0.15 +- 0.12 at 0.23 (docs/numerics.md)
LUB_ACCURACY = 0.5
#: a cheap scene (the two-particle binary scene: what it measures is one
#: trajectory, its gap and force histories) resolves the splitting of its
#: normal lubrication: its default dt keeps dt * rate_max <= CHEAP_LUB_DT,
#: rate_max = D / (4 St zeta_min) the exact lubrication step's largest
#: relaxation rate (lubrication_rate_max). A pair held at a steady gap zeta
#: feels the drag that pulls it apart weakened by sech(dt rate(zeta) / 2)
#: (the lubrication half-steps around the kick damp the velocity the drag
#: gives), an error of (dt rate)^2 / 8: at the ensemble rule the issue-25
#: pair (Co = 1e-3, D = 0.1, St = 0.1) sits at dt rate = 0.89 and ends
#: 12.8 % short of its converged gap; at CHEAP_LUB_DT (0.25 at zeta_min)
#: the force error is at most 0.8 % and the gap within 1 % (docs/numerics.md
#: "Cheap scenes", `floclab bench accuracy --pairs`)
CHEAP_LUB_DT = 0.25
#: ... up to this many particle-steps (the run to its cap t_max): beyond,
#: the scene gets the steps this budget buys (at least the ensemble rule's);
#: 2e7 is the service's default synchronous limit, a few CPU-seconds
CHEAP_PARTICLE_STEPS = 2e7
#: the peak overlap (in D) the default T_c is chosen to stay under
PEAK_OVERLAP = 0.02
#: a default dt divides this time (and so the default output intervals)
SAMPLE_QUANTUM = 0.01

FRICTION = 0.15
RESTITUTION = 0.97

#: tangential lubrication (Cox & Brenner 1967, docs/model.md §5.5.2):
#: k1 = 0.53 ln(4 zeta / D) - 0.9588, k2 = K2_SLOPE ln(4 zeta / D) - 0.2526
LUB_K1_SLOPE = 0.53
LUB_K1_INTERCEPT = 0.9588
LUB_K2_INTERCEPT = 0.2526
K2_SLOPES = {"paper": 0.13, "goldman": -2.0 / 15.0}


def lubrication_coefficients(log4: float, k2_slope: float) -> tuple[float, float]:
    """(k1, k2) of tangential lubrication at log4 = ln(4 zeta / D).

    Plain Python so that the Scene can use it without numba; forces.py
    compiles this same function into the kernel.
    """
    return LUB_K1_SLOPE * log4 - LUB_K1_INTERCEPT, k2_slope * log4 - LUB_K2_INTERCEPT


def bond_distance(D: float) -> float:
    """Centre distance below which two particles are bonded (one floc):
    D + lambda/2 (docs/model.md §6)."""
    return D + 0.5 * (COH_RANGE_OVER_D * D)


def tc_ceiling(D: float) -> float:
    """The default T_c's ceiling as a fraction of D (before the overlap rule).

    0.075 at D >= 0.1, falling linearly to 0.04 at D = 0.04 and constant
    below. Why: at the dense corner of Table 1 (D = 0.04, phi = 0.09, 430
    particles), against the reference (0.02 D, 20 steps) on 30 seeds each,
    N_f,min sat +0.23 +- 0.10 flocs high at 0.05 D (1.2 standard errors of
    a 5-seed campaign point) and +0.02 +- 0.09 at 0.04 D (0.1 of one), with
    b and t_char unbiased at both; 0.04 costs the campaign 1.15 times the
    particle-steps of 0.05 (docs/numerics.md). The study measured D = 0.1
    and D = 0.04 only: in between the ceiling is interpolated, and below
    0.04 (outside Table 1) it is not lowered further, an extrapolation it
    does not cover.
    """
    if D >= TC_FULL_D:
        return TC_OVER_D
    if D <= TC_DENSE_D:
        return TC_OVER_D_DENSE
    w = (D - TC_DENSE_D) / (TC_FULL_D - TC_DENSE_D)
    return TC_OVER_D_DENSE + w * (TC_OVER_D - TC_OVER_D_DENSE)


def default_numerics(
    D: float,
    v_contact: float,
    dt_limit: float,
    T_c: float | None = None,
    substeps: int | None = None,
    pair_rate: float = 0.0,
    steps_per_time: float = math.inf,
) -> tuple[float, int]:
    """Default contact duration T_c and steps per collision (docs/numerics.md).

    D: particle diameter; v_contact: the scene's approach-speed floor
    (Scene.approach_speed_floor, the speed cohesion alone gives a pair);
    dt_limit: the explicit stability limit (Scene.explicit_stability_limit);
    T_c, substeps: what the user gave, kept as given; pair_rate: for a
    cheap scene (the binary scene), the largest rate of its exactly split
    normal lubrication (lubrication_rate_max), which the steps then
    resolve: substeps is raised so that pair_rate dt <= CHEAP_LUB_DT, but
    not beyond steps_per_time T_c (the cheap scene's budget,
    CHEAP_PARTICLE_STEPS / (N t_max)); 0 for other scenes: their statistics
    are resolved at the ensemble rule (docs/numerics.md).

    T_c = min(a(D), PEAK_OVERLAP / (0.34 v)) D, v = max(2/pi, v_contact), with
    a(D) = tc_ceiling(D) (0.075 at D >= 0.1, down to 0.04 at D = 0.04):
    an impact at speed v peaks at an overlap of about 0.34 v T_c, the flow
    drives impacts at up to 2/pi (twice its largest speed), cohesion at up to
    v_contact, so the peak stays below PEAK_OVERLAP = 0.02 D (40 % of the
    failure bound). SUBSTEPS steps per collision, raised to ceil(T_c /
    (LUB_ACCURACY dt_limit)) where the explicit tangential lubrication needs a
    smaller dt to be accurate (inside Table 1: St below ~0.018 at D = 0.1).
    A default T_c is rounded down so that dt divides SAMPLE_QUANTUM = 0.01:
    frames then land on their nominal times and the last one on t_end.
    Why: `floclab bench accuracy` found no bias of N_f,min, b or t_char
    beyond the seed-to-seed standard error at T_c <= 0.08 D with 6 steps at
    the N = 50 corners of Table 1, and a clear one at 0.16 D (St = 9 and
    Co = 1.5e-4); the dense corner needs the lower ceiling of tc_ceiling.
    """
    tc = T_c
    if tc is None:
        v = max(2.0 / math.pi, v_contact)
        tc = min(tc_ceiling(D), PEAK_OVERLAP / (0.34 * v)) * D
    if substeps is None:
        need = (
            math.ceil(tc / (LUB_ACCURACY * dt_limit) * (1 + 1e-12))
            if math.isfinite(dt_limit)
            else 1
        )
        resolve = math.ceil(tc * pair_rate / CHEAP_LUB_DT * (1 - 1e-12))
        if math.isfinite(steps_per_time):
            resolve = min(resolve, math.floor(tc * steps_per_time))
        substeps = max(SUBSTEPS, need, resolve)
    if T_c is None:
        tc = SAMPLE_QUANTUM * substeps / math.ceil(SAMPLE_QUANTUM * substeps / tc - 1e-9)
    return tc, substeps


def lubrication_rate_max(St: float) -> float:
    """The normal lubrication's largest relaxation rate, D / (4 St zeta_min)
    (forces.lubrication_normal_rate at the smallest gap it acts at; D cancels):
    what the exact lubrication step of a pair at a steady gap must resolve
    for the pair's gap to be right (CHEAP_LUB_DT)."""
    return 1.0 / (4.0 * St * ZETA_MIN_OVER_D)


def approach_speed_floor(D: float, Co: float, rho_s: float, u_in_floor: float | None) -> float:
    """:attr:`Scene.approach_speed_floor` of a scene with these fields."""
    if u_in_floor is not None:
        return u_in_floor
    effective_mass = math.pi * D**3 * rho_s / 6 / 2
    coh = math.sqrt(4 * Co * (COH_RANGE_OVER_D * D) / (3 * effective_mass))
    return max(coh, 1e-3)


def explicit_stability_limit(lubrication: bool, lub_k2: str, St: float) -> float:
    """:attr:`Scene.explicit_stability_limit` of a scene with these fields."""
    if not lubrication:
        return math.inf
    k1, k2 = lubrication_coefficients(math.log(4 * ZETA_MIN_OVER_D), K2_SLOPES[lub_k2])
    k1, k2 = abs(k1), abs(k2)
    rate = max(k1, 2.5 * k2, 0.5 * (k1 + 2.5 * k2)) / St
    return 0.5 / rate


@functools.lru_cache(maxsize=1024)
def _scene_numerics(
    D: float,
    Co: float,
    rho_s: float,
    u_in_floor: float | None,
    lubrication: bool,
    lub_k2: str,
    St: float,
    T_c: float | None,
    substeps: int | None,
    pair_rate: float = 0.0,
    steps_per_time: float = math.inf,
) -> tuple[float, int]:
    """:func:`default_numerics` of a scene from the fields it depends on, cached:
    validating a scene, checking its limits, its cost and its content key read
    the time step a dozen times. (The frozen model cannot keep it itself:
    ``model_copy(update=...)`` would carry a stale value along.)"""
    floor = approach_speed_floor(D, Co, rho_s, u_in_floor)
    limit = explicit_stability_limit(lubrication, lub_k2, St)
    return default_numerics(D, floor, limit, T_c, substeps, pair_rate, steps_per_time)


#: default cap of a continued run, in units of its t_end (docs/analysis.md "Continuation")
SETTLE_CAP_FACTOR = 3.0
#: default interval of the settling checks, in units of t_end
SETTLE_EVERY_FACTOR = 0.125


class Settle(BaseModel):
    """Continue a run past t_end until its N_f(t) has settled (docs/analysis.md).

    The run goes to the scene's t_end (its minimum length), then is tested
    (engine.analysis.observables: the settling test on its last three
    quarters) and, while unsettled, continued from its last state in steps of
    ``every`` until it settles or reaches ``t_max``, the cap (a run that
    reaches it unsettled is flagged ``capped``). With ``precision`` the test
    also asks the window mean's standard error to be at most that share of
    N_f,min. A short t_end with a precision is the "stop once settled and
    precise" lever: t_end is then the minimum length.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    t_max: float | None = Field(
        None, gt=0, le=1e7, description="cap of the run's length (default 3 t_end)"
    )
    every: float | None = Field(
        None, gt=0, le=1e7, description="interval between settling checks (default t_end/8)"
    )
    precision: float | None = Field(
        None, gt=0, lt=1, description="also require se(N_f,min) <= precision * N_f,min"
    )


class Scene(BaseModel):
    """One run of the cellular-flow model.

    Give either ``N`` or ``phi`` (pseudo volume fraction
    phi = pi N D^2 / (6 Lx Ly)); the other is derived. ``kind='binary'`` is the
    two-particle validation scene of docs/model.md §7.2 (N is then 2 and the
    particles start at the stagnation point (1, 1) with gap lambda / 2).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: Literal["ensemble", "binary"] = "ensemble"
    D: float = Field(0.1, ge=1e-4, description="primary particle diameter (in L)")
    N: int | None = Field(None, ge=1, le=2**31 - 1, description="number of particles (or give phi)")
    phi: float | None = Field(None, gt=0, lt=1, description="pseudo volume fraction")
    rho_s: float = Field(1.0, ge=1e-3, le=1e3, description="particle/fluid density ratio")
    W: float = Field(0.0, ge=0, le=1e3, description="settling velocity v_s/U0")
    St: float = Field(0.1, ge=1e-6, le=1e15, description="Stokes number (1e12: no drag)")
    Co: float = Field(5e-4, ge=0, le=1e3, description="cohesive number (max cohesive force)")
    Lx: float = Field(2.0, gt=0, le=1000, description="box length in x (multiple of 2)")
    Ly: float = Field(2.0, gt=0, le=1000, description="box length in y (multiple of 2)")
    t_end: float = Field(200.0, gt=0, le=1e7, description="simulated time")
    seed: int = Field(
        0, ge=0, le=2**63 - 1, description="seed of the random initial placement (int64)"
    )
    settle: Settle | None = Field(
        None,
        description="continue past t_end until N_f(t) has settled, up to a cap (default: "
        "a run of fixed length t_end)",
    )

    # model switches
    contact: bool = True
    friction: bool = True
    lubrication: bool = True
    cohesion: bool = True
    lub_k2: Literal["paper", "goldman"] = Field(
        "paper", description="k2 slope: paper +0.13 or Goldman, Cox & Brenner -2/15"
    )

    # numerics
    T_c: float | None = Field(
        None,
        ge=1e-9,
        le=100,
        description="contact duration (default: default_numerics, docs/numerics.md)",
    )
    substeps: int | None = Field(
        None, ge=4, le=10_000, description="time steps per T_c (default: default_numerics)"
    )
    dt: float | None = Field(None, ge=1e-13, description="time step (default T_c/substeps)")
    output_interval: float | None = Field(
        None, gt=0, le=1e7, description="sampling interval (default 0.5; 0.01 for binary)"
    )
    skin: float = Field(0.3, gt=0, le=5, description="Verlet skin in units of D")
    max_overlap: float = Field(
        0.05, gt=0, lt=0.5, description="failure bound on overlaps, in D (with contact on)"
    )
    u_in_floor: float | None = Field(None, ge=1e-6, le=1e3, description="floor of u_in")

    @field_validator("*", mode="before")
    @classmethod
    def _finite(cls, value, info):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{info.field_name} must be a finite number, got {value}")
        return value

    @model_validator(mode="after")
    def _check(self) -> Scene:
        for side, name, period in zip((self.Lx, self.Ly), ("Lx", "Ly"), self.flow.period):
            periods = side / period
            if abs(periods - round(periods)) > 1e-9 or round(periods) < 1:
                raise ValueError(
                    f"{name}={side}: the flow has period {period:g}, so the box "
                    f"side must be a positive multiple of {period:g}"
                )
        if self.D >= min(self.Lx, self.Ly) / 3:
            raise ValueError(
                f"D={self.D} must be below a third of the shorter box side "
                f"({min(self.Lx, self.Ly)}) for minimum-image pairs to be unique"
            )
        if self.kind == "binary":
            if self.N not in (None, 2) or self.phi is not None:
                raise ValueError("the binary scene has exactly N=2 particles; omit N and phi")
        elif (self.N is None) == (self.phi is None):
            raise ValueError("give exactly one of N or phi")
        n = self.n_particles
        if n < 1:
            raise ValueError(f"phi={self.phi} gives fewer than one particle")
        # Exclusion disks of diameter D + lambda/2 must fit: random sequential
        # addition of disks jams near area fraction 0.547; refuse well before.
        excl = math.pi * n * bond_distance(self.D) ** 2 / 4
        if excl / (self.Lx * self.Ly) > 0.45:
            raise ValueError(
                f"N={n} particles of D={self.D} cannot be placed without overlap in "
                f"a {self.Lx}x{self.Ly} box (area fraction {excl / (self.Lx * self.Ly):.2f}"
                " > 0.45)"
            )
        if self.list_cutoff >= min(self.Lx, self.Ly) / 2:
            raise ValueError(
                f"skin={self.skin}: the neighbour-list cutoff D + range + skin D = "
                f"{self.list_cutoff:.3g} must stay below half the box side"
            )
        if self.time_step > self.contact_time / 4:
            raise ValueError(
                f"dt={self.time_step} must resolve T_c={self.contact_time} in >= 4 steps"
            )
        if self.sample_interval < self.time_step:
            raise ValueError("output_interval must be at least one time step")
        limit = self.explicit_stability_limit
        if self.time_step > limit:
            raise ValueError(
                f"dt={self.time_step:.3g} exceeds the stability limit {limit:.3g} of the "
                "explicit tangential lubrication at St="
                f"{self.St}; lower dt (or T_c)"
            )
        if self.n_steps > 2_000_000_000:
            raise ValueError("t_end/dt exceeds 2e9 steps")
        if self.settle is not None and self.settle.t_max is not None:
            if self.settle.t_max < self.t_end:
                raise ValueError(
                    f"settle.t_max={self.settle.t_max} must be at least t_end={self.t_end}"
                )
        return self

    # ----------------------------------------------------------------- derived
    @property
    def flow(self) -> CellularFlow:
        """The carrier flow's record (docs/model.md §2)."""
        # imported here: flow.py compiles kernels (numba), which validating
        # a scene or using the laws alone must not load
        from floclab.engine.dem.flow import CellularFlow

        return CellularFlow()

    @property
    def bond_distance(self) -> float:
        return bond_distance(self.D)

    @property
    def n_particles(self) -> int:
        if self.kind == "binary":
            return 2
        if self.N is not None:
            return self.N
        assert self.phi is not None  # the validator requires N or phi
        return int(round(6 * self.phi * self.Lx * self.Ly / (math.pi * self.D**2)))

    @property
    def volume_fraction(self) -> float:
        """phi = pi N D^2 / (6 Lx Ly), for the actual (integer) N."""
        return math.pi * self.n_particles * self.D**2 / (6 * self.Lx * self.Ly)

    @property
    def radius(self) -> float:
        return self.D / 2

    @property
    def mass(self) -> float:
        return math.pi * self.D**3 * self.rho_s / 6

    @property
    def inertia(self) -> float:
        return self.mass * self.D**2 / 10

    @property
    def zeta_min(self) -> float:
        return ZETA_MIN_OVER_D * self.D

    @property
    def lub_range(self) -> float:
        return LUB_RANGE_OVER_D * self.D

    @property
    def coh_range(self) -> float:
        return COH_RANGE_OVER_D * self.D

    @property
    def contact_time(self) -> float:
        """T_c: the given one, or the default of :func:`default_numerics`."""
        return self._numerics()[0]

    @property
    def steps_per_collision(self) -> int:
        """substeps: the given one, or the default of :func:`default_numerics`."""
        return self._numerics()[1]

    def _numerics(self) -> tuple[float, int]:
        cheap = self.is_cheap and self.lubrication
        return _scene_numerics(
            self.D,
            self.Co,
            self.rho_s,
            self.u_in_floor,
            self.lubrication,
            self.lub_k2,
            self.St,
            self.T_c,
            self.substeps,
            lubrication_rate_max(self.St) if cheap else 0.0,
            CHEAP_PARTICLE_STEPS / (self.n_particles * self.t_max) if cheap else math.inf,
        )

    @property
    def is_cheap(self) -> bool:
        """Whether the scene's defaults also resolve its trajectory, not only its
        statistics (docs/numerics.md "Cheap scenes"): the binary scene, two
        particles whose gap and force histories are what it measures."""
        return self.kind == "binary"

    @property
    def time_step(self) -> float:
        if self.dt is not None:
            return self.dt
        contact_time, substeps = self._numerics()
        return contact_time / substeps

    @property
    def sample_interval(self) -> float:
        if self.output_interval is not None:
            return self.output_interval
        return 0.01 if self.kind == "binary" else 0.5

    @property
    def steps_per_sample(self) -> int:
        # never sample more coarsely than the run is long
        interval = min(self.sample_interval, self.t_end)
        return max(1, int(round(interval / self.time_step)))

    @property
    def n_samples(self) -> int:
        """Output frames after t = 0 (the initial frame is extra)."""
        return max(1, int(math.floor(self.t_end / (self.steps_per_sample * self.time_step) + 1e-9)))

    @property
    def n_steps(self) -> int:
        return self.n_samples * self.steps_per_sample

    def frames_until(self, t: float) -> int:
        """Output frames (t = 0 included) of a run of this scene continued to time t."""
        return 1 + max(1, int(math.floor(t / (self.steps_per_sample * self.time_step) + 1e-9)))

    @property
    def t_max(self) -> float:
        """The longest this run can go: settle's cap (default 3 t_end), else t_end."""
        if self.settle is None:
            return self.t_end
        if self.settle.t_max is not None:
            return self.settle.t_max
        return SETTLE_CAP_FACTOR * self.t_end

    @property
    def settle_every(self) -> float:
        """Interval of the settling checks (settle.every, default t_end/8)."""
        if self.settle is not None and self.settle.every is not None:
            return self.settle.every
        return SETTLE_EVERY_FACTOR * self.t_end

    @property
    def max_samples(self) -> int:
        """Output frames after t = 0 at the cap t_max (n_samples without settle)."""
        return self.frames_until(self.t_max) - 1

    @property
    def max_steps(self) -> int:
        """Time steps at the cap t_max (n_steps without settle)."""
        return self.max_samples * self.steps_per_sample

    def pair_term_ranges(self) -> dict[str, float]:
        """Range (largest surface gap, as a fraction of D) of each enabled pair term."""
        ranges = {
            "contact": (self.contact, ZETA_MIN_OVER_D),
            "lubrication": (self.lubrication, LUB_RANGE_OVER_D),
            "cohesion": (self.uses_cohesion, COH_RANGE_OVER_D),
        }
        return {name: r for name, (on, r) in ranges.items() if on}

    @property
    def interaction_range(self) -> float:
        """Largest surface gap at which an enabled pair term acts (0 if none)."""
        return max(self.pair_term_ranges().values(), default=0.0) * self.D

    @property
    def list_cutoff(self) -> float:
        """Verlet-list cutoff (centre distance): D + r + skin D, where r is the
        interaction range, but at least lambda/2 so that the list also holds
        every bonded pair (docs/model.md §6, §11.4)."""
        reach = max([*self.pair_term_ranges().values(), 0.5 * COH_RANGE_OVER_D])
        return self.D * (1.0 + reach + self.skin)

    @property
    def pair_capacity(self) -> int:
        """An upper bound on the half-list length.

        Centres are never closer than D (1 - max_overlap) (a closer pair ends
        the run), so at most (2 r / a + 1)^2 centres lie within r = list
        cutoff of any centre (area argument with disks of radius a/2); each
        pair is stored once.
        """
        n = self.n_particles
        if not self.contact:
            # without contacts particles may pile up: room for 64 partners
            # each (or all pairs); beyond that the run fails with a message
            return min(n * (n - 1) // 2, 64 * n) + 16
        a = self.D * (1.0 - self.max_overlap)
        per = (2.0 * self.list_cutoff / a + 1.0) ** 2
        return int(math.ceil(n * per / 2)) + 16

    @property
    def uses_cohesion(self) -> bool:
        return self.cohesion and self.Co > 0

    @property
    def effective_mass(self) -> float:
        return self.mass / 2

    @property
    def explicit_stability_limit(self) -> float:
        """Largest stable dt of the explicit tangential lubrication.

        The tangential relative velocity relaxes at rate |k1|/St and the
        rotation at 2.5 |k2|/St (both largest at zeta_min); explicit kicks are
        stable below dt = 2/rate, we keep a factor 4 margin (dt < 0.5/rate).
        """
        return explicit_stability_limit(self.lubrication, self.lub_k2, self.St)

    def contact_coefficients(self) -> dict[str, float]:
        """Hertz/tangential constants (Ray et al. 2015, Biegert et al. 2017).

        k_n = kn_coef / sqrt(u_in); d_n, k_t, d_t are constants.
        """
        m_e = self.effective_mass
        eta = math.log(RESTITUTION) ** 2
        a2t2 = A_COEF**2 * TAU0**2
        lam = (-C_RAY * eta / 2 + math.sqrt(C_RAY**2 * eta**2 / 4 + a2t2 * eta)) / a2t2
        T_c = self.contact_time
        tstar = T_c / TAU0 * math.sqrt(1 - A_RAY * lam - B_RAY * lam**2)
        d_n = 2 * lam * m_e / tstar
        kn_coef = m_e / math.sqrt(tstar**5)
        k_t = 2.0 / 7.0 * m_e * (math.pi / T_c) ** 2
        xi = -math.log(RESTITUTION) / math.sqrt(math.pi**2 + math.log(RESTITUTION) ** 2)
        d_t = 2 * xi * math.sqrt(2.0 / 7.0 * m_e * k_t)
        return {"kn_coef": kn_coef, "d_n": d_n, "k_t": k_t, "d_t": d_t, "tstar": tstar}

    @property
    def approach_speed_floor(self) -> float:
        return approach_speed_floor(self.D, self.Co, self.rho_s, self.u_in_floor)

    def derived(self) -> dict[str, float]:
        """Derived quantities, for reports and the trajectory file."""
        return {
            "N": self.n_particles,
            "phi": self.volume_fraction,
            "mass": self.mass,
            "inertia": self.inertia,
            "zeta_min": self.zeta_min,
            "lub_range": self.lub_range,
            "coh_range": self.coh_range,
            "T_c": self.contact_time,
            "dt": self.time_step,
            "n_steps": self.n_steps,
            "sample_interval": self.steps_per_sample * self.time_step,
            "u_in_floor": self.approach_speed_floor,
            **self.contact_coefficients(),
        }
