"""The paper's study as data: the campaign design, one-at-a-time sweeps, run records.

docs/analysis.md "The campaign". Three designs, all deterministic:

* :func:`campaign_request`: the campaign, ONE sweep of ``CAMPAIGN_POINTS``
  Latin-hypercube points over the paper's Table 1 (St, Co and phi sampled
  in log space, D, rho_s and W linearly; design seed :data:`DESIGN_SEED`)
  times ``CAMPAIGN_SEEDS`` seeds, t_end = 200, engine default numerics;
* :func:`oat_request`: one-at-a-time sweeps around the paper case
  (:data:`PAPER_CASE`), each input across its Table-1 range with the others
  held, which measure each exponent directly (see :func:`oat_exponents`);
* records: one dict per run as :func:`floclab.engine.analysis.observables.summarize`'s
  ``record`` plus t_char and the fit's unsettled excess, read and written as
  CSV with a ``#`` header saying which command, engine version and date
  produced them (:func:`write_records_csv`, :func:`read_records_csv`).

The runs themselves go through a service (``floclab campaign``): content
keys, reuse, resumption and the records' export are its.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from floclab.engine.dem.scene import TABLE1_RANGES

#: the St of the switch between the two branches of b (engine.laws.ST_SWITCH)
ST_SWITCH = 0.7

#: points of the campaign's Latin hypercube over Table 1
CAMPAIGN_POINTS = 300
#: seeds of every campaign point
CAMPAIGN_SEEDS = 5
#: simulated time of every campaign run (its minimum: unsettled runs go on)
CAMPAIGN_T_END = 200.0
#: cap of a campaign run continued until settled, in units of t_end
#: (docs/analysis.md "Continuation": why 3)
CAMPAIGN_SETTLE_CAP = 3.0
#: seed of the campaign's design (fixed: the campaign is one reproducible design)
DESIGN_SEED = 2020

#: the paper case the one-at-a-time sweeps vary around (Zhao et al. 2020 §3)
PAPER_CASE: dict[str, float] = {"N": 50, "D": 0.1, "St": 0.1, "Co": 5e-4, "rho_s": 1.0, "W": 0.0}

#: record columns: inputs, observables, and where the run came from
RECORD_FIELDS = (
    "St",
    "Co",
    "D",
    "phi",
    "rho_s",
    "W",
    "N",
    "seed",
    "n_f_min",
    "b",
    "t_char",
    "unsettled",
    "unsettled_excess",
    "n_f_min_se",
    "n_f_asymptote",
    "n_f_asymptote_se",
    "n_f_eq",
    "eq_rule",
    "trend",
    "tolerance",
    "b_censored",
    "t_run",
    "capped",
    "particle_steps",
    "wall_s",
    "job_id",
)
_INT_FIELDS = ("N", "seed", "particle_steps")
_BOOL_FIELDS = ("unsettled", "b_censored", "capped")
#: fitted excess N_f - N_f,min at the window's start [flocs] above which a run
#: had not settled (engine.analysis.observables: half the resolution of a count)
UNSETTLED_THRESHOLD = 0.5
_STR_FIELDS = ("job_id", "eq_rule")


def campaign_request(
    *,
    n_points: int = CAMPAIGN_POINTS,
    n_seeds: int = CAMPAIGN_SEEDS,
    t_end: float = CAMPAIGN_T_END,
    design_seed: int = DESIGN_SEED,
    base: dict[str, Any] | None = None,
    settle_cap: float | None = CAMPAIGN_SETTLE_CAP,
) -> dict[str, Any]:
    """The campaign as one sweep request (engine.sweep.SweepRequest JSON).

    The defaults are the paper's study: 300 points x 5 seeds = 1 500 runs at
    t_end = 200 with the engine's default numerics (no T_c, substeps or dt
    in the base scene, so the runs follow the engine's defaults), each run
    continued past t_end until settled up to settle_cap * t_end (None: runs
    of fixed length t_end, the campaign before continuation existed).
    """
    scene: dict[str, Any] = {"t_end": float(t_end)}
    if settle_cap is not None:
        scene["settle"] = settle_scene(t_end, settle_cap)
    scene.update(base or {})
    return {
        "base": scene,
        "lhs": {"n": int(n_points), "seed": int(design_seed)},
        "n_seeds": int(n_seeds),
    }


def settle_scene(t_end: float, cap: float = CAMPAIGN_SETTLE_CAP) -> dict[str, float]:
    """The scene's ``settle`` of a campaign run: continue until settled, up to cap * t_end."""
    if not cap >= 1.0:
        raise ValueError(f"settle cap must be at least 1 (x t_end), got {cap}")
    return {"t_max": float(cap) * float(t_end)}


# ------------------------------------------------------------ one at a time
#: values per input of the one-at-a-time sweeps (the paper case included)
OAT_VALUES = 6
#: a one-at-a-time run with at most this many flocs is at the box's cap
OAT_CAP_FLOCS = 2.0


def oat_values(name: str, n: int = OAT_VALUES) -> list[float]:
    """``n`` values of one input across its Table-1 range (log-spaced for St, Co, phi)."""
    lo, hi = TABLE1_RANGES[name]
    if name in ("St", "Co", "phi"):
        return [float(v) for v in np.geomspace(lo, hi, n)]
    return [float(v) for v in np.linspace(lo, hi, n)]


def oat_points(n: int = OAT_VALUES) -> list[dict[str, Any]]:
    """The one-at-a-time design: ``[{"vary": name, **scene fields}]``.

    St, Co, rho_s and W are varied with N = 50 and D = 0.1 held. phi is
    varied through N at D = 0.1 (phi = pi N D^2 / (6 Lx Ly), N rounded, so
    the phi values are those of whole particle counts). D is varied at N = 50
    held, so phi goes as D^2 with it: the D exponent at fixed phi is then
    e_D = e_D|N - 2 e_phi (:func:`oat_exponents`), which avoids the 300+
    particle runs a fixed phi needs at D = 0.04.
    """
    case = dict(PAPER_CASE)
    out = [{"vary": "paper", **case}]
    box = 2.0 * 2.0
    for name in ("St", "Co", "D", "rho_s", "W"):
        for v in oat_values(name, n):
            if math.isclose(v, case[name], rel_tol=1e-9, abs_tol=1e-12):
                continue
            out.append({"vary": name, **case, name: v})
    for phi in oat_values("phi", n):
        N = max(2, int(round(phi * 6 * box / (math.pi * case["D"] ** 2))))
        if N == case["N"]:
            continue
        out.append({"vary": "phi", **case, "N": N})
    return out


def oat_requests(
    *,
    n: int = OAT_VALUES,
    n_seeds: int = CAMPAIGN_SEEDS,
    t_end: float = CAMPAIGN_T_END,
    settle_cap: float | None = CAMPAIGN_SETTLE_CAP,
) -> dict[str, dict[str, Any]]:
    """The one-at-a-time design as sweep requests, one grid sweep per input.

    Each grid holds the input's values across its Table-1 range and the
    paper case's value (phi: the particle counts N that give it), so the
    paper case is in every sweep; a service computes it once and reuses it
    (content keys).
    """
    case = dict(PAPER_CASE)
    points = oat_points(n)
    out = {}
    for name in ("St", "Co", "D", "rho_s", "W", "phi"):
        column = "N" if name == "phi" else name
        values = sorted({float(p[column]) for p in points if p["vary"] == name} | {case[column]})
        base = {k: v for k, v in case.items() if k != column}
        grid_values: list[float] = [int(v) for v in values] if column == "N" else values
        settle = {} if settle_cap is None else {"settle": settle_scene(t_end, settle_cap)}
        out[name] = {
            "base": {**base, "t_end": float(t_end), **settle},
            "grid": {column: grid_values},
            "n_seeds": int(n_seeds),
        }
    return out


def _slope(x: np.ndarray, y: np.ndarray, n_boot: int, rng) -> tuple[dict[str, Any], np.ndarray]:
    """Least-squares slope of y on x, a 95 % bootstrap interval over runs, the boot slopes."""
    if x.size < 3 or np.ptp(x) <= 0:
        return {"value": None, "ci": None, "n_runs": int(x.size)}, np.zeros(0)
    A = np.column_stack([np.ones_like(x), x])
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    boots = []
    for _ in range(n_boot):
        idx = rng.integers(0, x.size, x.size)
        if np.ptp(x[idx]) > 0:
            boots.append(np.linalg.lstsq(A[idx], y[idx], rcond=None)[0][1])
    ci = [float(v) for v in np.percentile(boots, [2.5, 97.5])] if len(boots) >= 10 else None
    return {"value": float(coef[1]), "ci": ci, "n_runs": int(x.size)}, np.asarray(boots)


def oat_exponents(
    records: Sequence[dict], *, n_boot: int = 500, seed: int = 0
) -> dict[str, dict[str, dict[str, Any]]]:
    """Exponents of N_max and |b| measured by the one-at-a-time sweeps.

    For each input, the runs of its sweep (the records whose other inputs
    equal the paper case, the paper case's own runs included) give the slope
    of ln N_max (= ln(N / n_f_min)) and of ln|b| against ln(input) (ln(W + 1)
    for W), with a 95 % bootstrap interval over runs. Runs that cannot carry
    the slope are left out and counted as ``censored``: N_max needs
    ``cap_flocs`` < n_f_min < N (a run with at most two flocs only says
    N_max >= N/2, one without aggregation only N_max <= 1), b needs b < 0.
    The D exponent is corrected to fixed phi (see :func:`oat_points`):
    e_D = e_D|N - 2 e_phi, its interval from the two bootstraps combined.
    |b| has two St branches (engine.laws.ST_SWITCH): its "St" slope uses the
    runs at St <= 0.7 and "St_high" those above.
    Returns ``{"N_max": {input: {value, ci, n_runs, censored}}, "b": {...}}``
    with the keys of engine.laws.INPUTS (W as "W1").
    """
    rng = np.random.default_rng(seed)
    case = PAPER_CASE
    cols = {k: np.array([float(r[k]) for r in records]) for k in ("St", "Co", "D", "rho_s", "W")}
    cols["N"] = np.array([float(r["N"]) for r in records])
    nmin = np.array([float(r["n_f_min"]) for r in records])
    b = np.array([float(r["b"]) for r in records])
    # a censored b (decay inside the first output interval) carries no slope
    b_ok = np.array([not r.get("b_censored") for r in records], dtype=bool)
    held = {k: np.isclose(cols[k], case[k], rtol=1e-9, atol=1e-12) for k in cols}
    out: dict[str, dict[str, dict[str, Any]]] = {"N_max": {}, "b": {}}
    boots_by: dict[tuple[str, str], np.ndarray] = {}
    for name, column in (
        ("St", "St"),
        ("Co", "Co"),
        ("D", "D"),
        ("rho_s", "rho_s"),
        ("W1", "W"),
        ("phi", "N"),
    ):
        others = np.ones(len(records), dtype=bool)
        for k in cols:
            if k != column:
                others &= held[k]
        x_raw = cols[column][others]
        x = np.log1p(x_raw) if name == "W1" else np.log(x_raw)
        n_run = cols["N"][others]
        ok_n = (nmin[others] > OAT_CAP_FLOCS) & (nmin[others] < n_run)
        ok_b = (b[others] < 0) & b_ok[others]
        y_b = np.log(np.where(b[others] < 0, -b[others], 1.0))
        for quantity, ok, y in (("N_max", ok_n, np.log(n_run / nmin[others])), ("b", ok_b, y_b)):
            if quantity == "b" and name == "St":  # b has two St branches (module laws)
                low = x_raw <= ST_SWITCH
                res, boots = _slope(x[ok & low], y[ok & low], n_boot, rng)
                res["censored"] = int((~ok & low).sum())
                high, _ = _slope(x[ok & ~low], y[ok & ~low], n_boot, rng)
                high["censored"] = int((~ok & ~low).sum())
                out["b"]["St_high"] = high
            else:
                res, boots = _slope(x[ok], y[ok], n_boot, rng)
                res["censored"] = int((~ok).sum())
            out[quantity][name] = res
            boots_by[(quantity, name)] = boots
    for quantity in ("N_max", "b"):
        d, p = out[quantity]["D"], out[quantity]["phi"]
        d["at_fixed_N"] = d["value"]
        if d["value"] is not None and p["value"] is not None:
            d["value"] = d["value"] - 2.0 * p["value"]
            bd, bp = boots_by[(quantity, "D")], boots_by[(quantity, "phi")]
            m = min(bd.size, bp.size)
            d["ci"] = (
                [float(v) for v in np.percentile(bd[:m] - 2.0 * bp[:m], [2.5, 97.5])]
                if m >= 10
                else None
            )
        else:
            d["value"], d["ci"] = None, None
    return out


# ------------------------------------------------------------------ records
def record_of(summary: dict, *, job_id: str | None = None, wall_s: float | None = None) -> dict:
    """The per-run record of a run summary (engine.analysis.summarize output).

    summarize's ``record`` (inputs, N, seed, n_f_min, b, the equilibrium
    estimate n_f_eq with its rule eq_rule, and the estimate's
    diagnostics: n_f_min_se, n_f_asymptote(_se), trend, tolerance,
    b_censored, t_run, capped) plus t_char (None: undefined), unsettled (the
    settling test failed), the fit's excess at the window start [flocs], the
    particle-steps of the run, the wall time and job id. Raises KeyError when
    the summary has no fit (a run too short to fit).
    """
    rec = dict(summary["record"])
    cont = summary.get("continuation") or {}
    if cont.get("particle_steps") is not None:
        rec["particle_steps"] = int(cont["particle_steps"])
    rec["t_char"] = summary.get("t_char")
    excess = float((summary.get("fit") or {}).get("unsettled", 0.0))
    rec["unsettled_excess"] = excess
    rec["unsettled"] = (
        not bool(summary["settled"]) if "settled" in summary else excess > UNSETTLED_THRESHOLD
    )
    rec["wall_s"] = wall_s
    rec["job_id"] = job_id
    return rec


def records_csv_text(records: Iterable[dict], *, header: dict[str, str] | None = None) -> str:
    """Records as CSV text (columns RECORD_FIELDS) after ``# key: value`` lines.

    Empty cells are None; a bool (unsettled) is written as 1 or 0.
    """
    buf = io.StringIO()
    for key, value in (header or {}).items():
        buf.write(f"# {key}: {value}\n")
    writer = csv.DictWriter(
        buf, fieldnames=RECORD_FIELDS, extrasaction="ignore", lineterminator="\n"
    )
    writer.writeheader()
    for rec in records:
        writer.writerow({k: _cell(rec.get(k)) for k in RECORD_FIELDS})
    return buf.getvalue()


def write_records_csv(
    path: str | Path, records: Sequence[dict], *, header: dict[str, str] | None = None
) -> int:
    """Write :func:`records_csv_text` to ``path``; returns the number of records."""
    from floclab.engine.io.atomic import write_text

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, records_csv_text(records, header=header))
    return len(records)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def read_records_csv(path: str | Path) -> tuple[list[dict], dict[str, str]]:
    """Records and the ``#`` header of a CSV from :func:`write_records_csv`."""
    header: dict[str, str] = {}
    lines = []
    with open(path, newline="") as fh:
        for line in fh:
            if line.startswith("#"):
                key, _, value = line[1:].strip().partition(":")
                header[key.strip()] = value.strip()
            else:
                lines.append(line)
    records = []
    for i, row in enumerate(csv.DictReader(lines)):
        rec: dict[str, Any] = {}
        for key, value in row.items():
            if value == "" or value is None:
                rec[key] = None
            elif key in _STR_FIELDS:
                rec[key] = value
            elif key in _INT_FIELDS:
                rec[key] = int(value)
            elif key in _BOOL_FIELDS:
                rec[key] = _flag(value)
            else:
                try:
                    rec[key] = float(value)
                except ValueError:
                    raise ValueError(
                        f"{path}: row {i + 1}: {key}={value!r} is not a number"
                    ) from None
        records.append(rec)
    return records, header


def _flag(value: str) -> bool:
    text = value.strip().lower()
    if text in ("true", "false"):
        return text == "true"
    return float(text) != 0.0


def provenance(command: str) -> dict[str, str]:
    """The header of a records file: command, engine version, UTC date."""
    from floclab.engine import __version__

    return {
        "command": command,
        "engine_version": __version__,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
