"""What the report's pages show, without a server: figures a reader can read (no
labels on top of each other, no legend over the data, panels of one column on
one scale) and a run's scene as the engine ran it (tests/service/web/report/test_report.py
opens the pages in a browser).

The figures are built from plain data (no server): the sweep of the shipped
campaign's kind of points, and the laws the sweep page compares. Overlap is
judged on the rendered figure (matplotlib's own text extents at the PNG's
resolution), so a change of font, figure size or tick rule that makes labels
collide fails here, not in a reader's eyes.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from floclab.engine.dem.scene import Scene
from floclab.service.web.report import data, figures
from matplotlib.backends.backend_agg import FigureCanvasAgg


def _points(Co, St, t_char):
    return [
        {"St": s, "Co": c, "N": 50, "n_f_min": 20.0, "n_f_min_sem": 1.0, "t_char": t}
        for c, s, t in zip(Co, St, t_char)
    ]


#: sweeps whose t_char points span less than the N_f,min points do: the case in
#: which the report's t_char panels showed overlapping minor-tick labels
SWEEPS = {
    # a hypercube of a dozen points: t_char only where N_f,min < N/2
    "small hypercube": _points(
        Co=[
            1.6e-4,
            2.4e-4,
            5.2e-4,
            6.7e-4,
            1.1e-3,
            2.0e-3,
            3.6e-3,
            6.9e-3,
            8.1e-3,
            1.3e-2,
            1.7e-2,
            2.2e-3,
        ],
        St=[0.61, 0.026, 0.063, 0.33, 0.16, 1.67, 1.03, 0.175, 5.56, 0.0101, 3.78, 0.0542],
        t_char=[14.8, None, None, 33.7, 14.3, None, None, None, 57.1, None, None, None],
    ),  # fmt: skip
    # one decade or less on every axis
    "narrow": _points(
        Co=[4e-4, 5e-4, 7e-4, 9e-4, 1.2e-3],
        St=[0.08, 0.1, 0.13, 0.17, 0.2],
        t_char=[9.0, 10.0, 12.0, None, 15.0],
    ),
    # between one and two decades: one decade tick in view, or none
    "1.5 decades": _points(
        Co=[2.5e-4, 4e-4, 9e-4, 2e-3, 6e-3],
        St=[0.05, 0.1, 0.3, 0.8, 1.5],
        t_char=[9.0, 20.0, 45.0, None, 70.0],
    ),
    # within a factor of 1.6: no 1-2-5 tick, or one
    "very narrow": _points(
        Co=[1.2e-3, 1.4e-3, 1.6e-3, 1.9e-3],
        St=[0.1, 0.12, 0.14, 0.16],
        t_char=[11.0, 12.0, 13.0, 14.0],
    ),
    # the whole of Table 1
    "Table 1": _points(
        Co=np.geomspace(1.5e-4, 2.5e-2, 9),
        St=np.geomspace(0.01, 9.0, 9)[::-1],
        t_char=[3.0, 5.0, 8.0, 12.0, 20.0, 35.0, None, 60.0, 90.0],
    ),
}


def _drawn(fig):
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def _overlapping_tick_labels(fig):
    renderer = _drawn(fig)
    clashes = []
    for k, ax in enumerate(fig.axes):
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            boxes = [
                (t.get_text(), t.get_window_extent(renderer))
                for t in axis.get_ticklabels(which="both")
                if t.get_visible() and t.get_text()
            ]
            for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2):
                if box_a.overlaps(box_b):
                    clashes.append(f"axes {k} {name}: {a!r} on {b!r}")
    return clashes


@pytest.mark.parametrize("sweep", sorted(SWEEPS))
def test_fig4_tick_labels_do_not_overlap(sweep):
    fig = figures.equilibrium_figure(SWEEPS[sweep])
    assert _overlapping_tick_labels(fig) == []


def _log_axes_with_fewer_than_two_labels(fig):
    """Log axes of the figure's panels that show fewer than two labelled ticks."""
    _drawn(fig)
    poor = []
    for k, ax in enumerate(fig.axes):
        for name, axis, scale, (lo, hi) in (
            ("x", ax.xaxis, ax.get_xscale(), ax.get_xlim()),
            ("y", ax.yaxis, ax.get_yscale(), ax.get_ylim()),
        ):
            if scale != "log" or not axis.get_visible() or ax.get_label() == "<colorbar>":
                continue
            shown = [
                t.get_text()
                for t, loc in zip(axis.get_ticklabels(), axis.get_ticklocs())
                if t.get_text() and min(lo, hi) <= loc <= max(lo, hi)
            ]
            if len(shown) < 2:
                poor.append(f"axes {k} {name} {(lo, hi)}: {shown}")
    return poor


@pytest.mark.parametrize("sweep", sorted(SWEEPS))
def test_fig4_each_log_axis_is_labelled_at_two_ticks_at_least(sweep):
    # decades only would leave a narrow axis with one label or none
    assert _log_axes_with_fewer_than_two_labels(figures.equilibrium_figure(SWEEPS[sweep])) == []


def test_fig4_t_char_panels_span_the_parameters_of_the_panels_above():
    points = SWEEPS["small hypercube"]
    fig = figures.equilibrium_figure(points)
    _drawn(fig)
    panels = [ax for ax in fig.axes if ax.get_xlabel() in ("Co", "St")]  # not colour bars
    by_place = sorted(panels, key=lambda ax: (-ax.get_position().y0, ax.get_position().x0))
    top_co, top_st, bottom_co, bottom_st = by_place
    assert bottom_co.get_xlim() == pytest.approx(top_co.get_xlim())
    assert bottom_st.get_xlim() == pytest.approx(top_st.get_xlim())
    # and that span holds every point, with or without t_char
    co = [p["Co"] for p in points]
    assert top_co.get_xlim()[0] < min(co) and max(co) < top_co.get_xlim()[1]


@pytest.mark.parametrize("refit", [False, True])
def test_exponents_legend_covers_no_panel(refit):
    laws = data.shipped_laws()
    assert len(laws) == 4  # paper, one-at-a-time, hypercube, floclab
    if refit:  # a sweep's page adds its own refit, with the longest label
        laws.append(("refit of this sweep (1500 runs)", laws[2][1]))
    fig = figures.exponents_figure(laws)
    renderer = _drawn(fig)
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent(renderer)), ax.get_title()
    # and the whole legend is inside the figure's width (nothing cut off at its sides)
    inches = box.transformed(fig.dpi_scale_trans.inverted())
    assert 0 <= inches.x0 and inches.x1 <= fig.get_figwidth(), (inches, fig.get_figwidth())
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts == [label for label, _ in laws]  # every law named once, in order
    assert _overlapping_tick_labels(fig) == []


# ---------------------------------------------------------------- run's scene
def _rows(inputs):
    return {key: (value, origin) for key, value, origin in data.scene_rows(inputs)}


def test_a_run_page_shows_the_numerics_the_engine_resolved_not_none():
    inputs = {"N": 16, "t_end": 12.0, "seed": 3}
    rows, scene = _rows(inputs), Scene.model_validate(inputs)
    for key in ("N", "t_end", "seed"):
        assert rows[key] == (inputs[key], "given")
    assert rows["T_c"] == (scene.contact_time, "default for this scene")
    assert rows["substeps"] == (scene.steps_per_collision, "default for this scene")
    assert rows["dt"] == (scene.time_step, "default for this scene")
    # spheres in a layer one diameter deep (docs/model.md): phi = N pi D^2 / (6 Lx Ly)
    assert rows["phi"] == (pytest.approx(16 * np.pi * 0.1**2 / (6 * 4.0)), "default for this scene")
    assert rows["time steps"] == (scene.n_steps, "planned")
    assert rows["skin"] == (0.3, "default")
    assert all(value is not None for value, _ in rows.values())
    # every field of the scene is there, once
    assert set(rows) == set(Scene.model_fields) | {"time steps"}


def test_a_sweep_runs_null_fields_are_resolved_like_missing_ones():
    # a sweep writes each run's scene out in full, the unset fields as null
    inputs = {**Scene(N=16, t_end=12.0).model_dump(), "seed": 3}
    assert inputs["T_c"] is None and inputs["phi"] is None
    rows, scene = _rows(inputs), Scene.model_validate(inputs)
    assert rows["T_c"] == (scene.contact_time, "default for this scene")
    assert rows["phi"][1] == "default for this scene"
    assert rows["Lx"] == (2.0, "given")
    assert all(value is not None for value, _ in rows.values())


def test_a_scene_given_by_phi_shows_the_particle_count_it_gave():
    rows = _rows({"D": 0.04, "phi": 0.09, "t_end": 1.0})
    assert rows["phi"] == (0.09, "given")
    assert rows["N"] == (Scene(D=0.04, phi=0.09, t_end=1.0).n_particles, "default for this scene")
    assert 400 < rows["N"][0] < 460


def test_with_dt_given_the_steps_per_collision_are_shown_unused():
    rows = _rows({"N": 8, "t_end": 1.0, "dt": 1e-3})
    assert rows["dt"] == (1e-3, "given")
    assert rows["substeps"] == (None, "not used: dt given")
    assert rows["time steps"][0] == 1000


def test_a_finished_run_shows_what_it_did_where_todays_defaults_differ():
    inputs = {"N": 16, "t_end": 12.0}
    scene = Scene.model_validate(inputs)
    # as today's defaults ran it: the resolved values stand, the steps are the run's
    stats = {"dt": scene.time_step, "steps": scene.n_steps}
    same = {k: (v, o) for k, v, o in data.scene_rows(inputs, stats)}
    assert same["dt"] == (scene.time_step, "default for this scene")
    assert same["time steps"] == (scene.n_steps, "done")
    # run by an earlier release's defaults (T_c = 0.04 D, 10 steps: dt = 4e-4)
    older = {k: (v, o) for k, v, o in data.scene_rows(inputs, {"dt": 4e-4, "steps": 30000})}
    assert older["dt"] == (4e-4, "as the run used")
    assert older["time steps"] == (30000, "done")
    assert older["T_c"] == (scene.contact_time, "today's default (this run used another dt)")


def test_inputs_the_scene_no_longer_accepts_are_shown_as_stored():
    assert data.scene_rows({"N": -3, "colour": "red"}) == [
        ("N", -3, "as stored"),
        ("colour", "red", "as stored"),
    ]


# ------------------------------------------------------------ law deviation
def _campaign_records():
    from floclab.engine.campaign import design
    from floclab.engine.io import shipped

    records, _ = design.read_records_csv(shipped.data_path(shipped.RECORDS))
    return records


def _records_near_the_paper_case(law, n=22):
    """A small sweep's kind of records: St and Co close to the paper case, each run
    within 25 % of the law (N_max 5-8, |b| about 0.1: every axis under a decade)."""
    from floclab.engine import laws

    rng = np.random.default_rng(1)
    St, Co = rng.uniform(0.08, 0.12, n), rng.uniform(4e-4, 6e-4, n)
    fixed = {"D": 0.1, "phi": 50 * np.pi * 0.1**2 / 24, "rho_s": 1.0, "W": 0.0}
    args = [St, Co, *(np.full(n, fixed[k]) for k in ("D", "phi", "rho_s", "W"))]
    n_max = laws.n_max(*args, N=np.full(n, 50.0), law=law)
    b = laws.b_coefficient(*args, law=law)
    off_n, off_b = rng.uniform(0.8, 1.25, n), rng.uniform(0.8, 1.25, n)
    return [
        {"St": s, "Co": c, "N": 50, "n_f_min": 50 / (m * f), "b": bb * g, **fixed}
        for s, c, m, bb, f, g in zip(St, Co, n_max, b, off_n, off_b)
    ]


@pytest.mark.parametrize("subset", ["the campaign", "near the paper case"])
def test_the_law_deviation_figure_is_readable(subset):
    from floclab.engine import laws
    from floclab.engine.plots import figures as engine_figures

    law = laws.paper_law().model_copy(update={"id": "da341fde-bde7-52a4-9851-4dd628df29ac"})
    records = _campaign_records() if subset == "the campaign" else _records_near_the_paper_case(law)
    fig = engine_figures.law_deviation_figure(law, records)
    assert _overlapping_tick_labels(fig) == []
    assert _log_axes_with_fewer_than_two_labels(fig) == []
    # a refit's law is named as the pages name it, by its id's first 8 characters
    assert [ax.get_ylabel().split(":")[0] for ax in fig.axes] == ["law da341fde"] * 2


# ------------------------------------------------------------ calibration
def test_a_laws_own_calibration_is_fitted_as_the_shipped_defaults_were():
    # the page calibrates a refit's law the way `floclab calibrate --lab-data`
    # fitted the stored defaults: for the paper's law it must give the default back
    from floclab.engine.io import shipped

    mine = data.lab_calibration(data._paper_body())
    (stored,) = [c["result"] for c in shipped.calibrations() if c["id"] == "lab-paper"]
    assert mine["success"]
    for name in ("a1", "a2"):
        assert mine["coefficients"][name] == pytest.approx(stored["coefficients"][name], rel=1e-6)
    assert mine["residual_rms_um"] == pytest.approx(stored["residual_rms_um"], rel=1e-6)


def test_a_law_that_cannot_be_calibrated_leaves_the_defaults_drawn(caplog):
    # a fit-law job whose law this release cannot read (an older schema's body):
    # the figure still has the four stored defaults, and the log says why
    from types import SimpleNamespace

    from floclab.engine.io import shipped

    stored = {c["id"]: c for c in shipped.calibrations()}
    store = SimpleNamespace(calibrations=SimpleNamespace(get=stored.get))
    job = SimpleNamespace(process="fit-law", outputs={"law": {"id": "old", "n_max": {}}})
    with caplog.at_level("WARNING"):
        results = data.calibrated_laws(store, job)
    assert [r["label"] for r in results] == [name for _, name in data.LAB_CALIBRATIONS]
    assert "this fit's law not calibrated" in caplog.text


# ------------------------------------------------------------ figure cache
def test_a_figures_stale_files_are_its_own_only(tmp_path):
    from floclab.service.web.report import pages

    current = pages._cache_file(tmp_path, "deviation", "no refit")
    names = [
        current.name,
        "report-deviation-0123456789abcdef.png",  # drawn from an earlier refit
        "report-deviation.png",  # a release before the stamp
        "report-deviation-extra-0123456789abcdef.png",  # another figure's name
        "report-exponents-0123456789abcdef.png",
        ".report-deviation-0123456789abcdef.png.tmp",  # a write in progress
    ]
    for name in names:
        (tmp_path / name).write_bytes(b"png")
    stale = sorted(p.name for p in pages._stale_files(tmp_path, "deviation", current))
    assert stale == ["report-deviation-0123456789abcdef.png", "report-deviation.png"]
    # what a figure is drawn from names its file: another refit, another file
    assert pages._cache_file(tmp_path, "deviation", "a refit") != current
    assert pages._cache_file(tmp_path, "deviation", "no refit") == current
