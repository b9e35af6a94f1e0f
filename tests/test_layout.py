"""The layout holds to its rules (tests/import_graph.py measures them, from the source).

* no import circle between modules, at module level or inside functions;
* no import from a room to a higher one (tests/import_graph.LAYERS: the engine
  never imports the service; the store never imports the web app ...);
* no private name (``_name``) of one module used in another;
* no measured time in a comment or docstring (import_graph.timing_figures): the
  figures live in docs/ beside the command that measures them;
* a module over :data:`LONG` lines says why at its top: its docstring has a
  paragraph starting "Long module:";
* the tests mirror the rooms: every subpackage of engine/ and service/ (a folder
  with an ``__init__.py``, at any depth) has its folder under tests/ holding at
  least one test module (``tests/service/web/api`` for ``service/web/api``).

:data:`KNOWN` lists what main holds against a rule today, each with whose room
it is in; the test fails on anything new, and on an entry that has gone (so
the list stays what main holds).
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests import import_graph

ROOT = Path(__file__).resolve().parent.parent
LONG = 500

#: exceptions on main, by rule: the measure's own wording -> why it stands
KNOWN: dict[str, dict[str, str]] = {
    "circles": {},
    "upward": {},
    "private": {},
    "timings": {},
    "long": {},
}

STRUCTURE = import_graph.measure(ROOT)


def _new(rule: str, found: list[str]) -> list[str]:
    return sorted(set(found) - set(KNOWN[rule]))


def _circles() -> list[str]:
    return [" <-> ".join(c) for c in STRUCTURE.circles(lazy=True)]


def _upward() -> list[str]:
    return [f"{i.source} -> {i.target}" for i in STRUCTURE.upward()]


def _private() -> list[str]:
    return [f"{s} imports {t}" for s, t, _ in STRUCTURE.private_uses]


def _timings() -> list[str]:
    return [f"{module}:{line}" for module, line, _ in STRUCTURE.timings]


def test_no_import_circle():
    assert _new("circles", _circles()) == []


def test_no_import_back_up_a_layer():
    assert _new("upward", _upward()) == []


def test_no_private_name_used_outside_its_module():
    assert _new("private", _private()) == []


def test_no_measured_time_in_a_comment_or_docstring():
    found = [f"{m}:{line} ... {excerpt} ..." for m, line, excerpt in STRUCTURE.timings]
    assert sorted(set(_timings()) - set(KNOWN["timings"])) == [], found


def test_every_known_exception_still_holds():
    """An exception main no longer needs is removed from KNOWN, so nothing can hide behind it."""
    found = {
        "circles": _circles(),
        "upward": _upward(),
        "private": _private(),
        "timings": _timings(),
        "long": _unexplained(),
    }
    stale = {rule: sorted(set(KNOWN[rule]) - set(found[rule])) for rule in KNOWN}
    assert {rule: names for rule, names in stale.items() if names} == {}


def test_the_timing_rule_tells_a_measurement_from_a_setting():
    """What import_graph.timing_figures flags and keeps (texts of main's comments at 8a02833)."""
    flagged = [
        "np.all costs ~5 us a call",
        "libm's sin and cos cost ~8 ns a call",
        "was 4x slower (22 vs 5.5 ns a particle, measured)",
        "the skip made the whole step 6 % faster",
        "measured here, the loop took 60-70 ms of CPU",
        "Uses executemany (about 2-5 s for 100 000).",
        "sleeps of up to 100 ms (the p99 of 50 concurrent submissions)",
        "a reference run of the paper case 5 CPU-s. Measured: ...",
    ]
    kept = [
        "busy_timeout=30 s (writers queue instead of failing)",
        "start t0 = 60 s at D0 = 20 um",
        "restarts wait 1, 2, 4 ... 30 s so",
        "a run that completes fewer than 50 requests is made again, longer (up to 30 s)",
        "c 10-1000 mg/l, water at 20 C, t 0-3600 s",
        "measured: docs/numerics.md, the figures",
    ]
    assert [t for t in flagged if not import_graph.timing_figures(t)] == []
    assert [t for t in kept if import_graph.timing_figures(t)] == []


def _unexplained() -> list[str]:
    unexplained = []
    for module, lines in STRUCTURE.modules.items():
        if lines <= LONG:
            continue
        path = ROOT / (module.replace(".", "/") + ".py")
        if not path.exists():
            path = ROOT / module.replace(".", "/") / "__init__.py"
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        if not any(p.startswith("Long module:") for p in doc.split("\n\n")):
            unexplained.append(module)
    return unexplained


def test_a_long_module_says_why_at_its_top():
    unexplained = _new("long", _unexplained())
    assert unexplained == [], f"over {LONG} lines without 'Long module:' at the top"


def test_the_measure_sees_what_it_should():
    """The rules above read a measure that finds the modules and their imports."""
    assert "engine.dem.runner" in STRUCTURE.modules and "service.web.app" in STRUCTURE.modules
    assert any(
        i.source == "service.web.app" and i.target.startswith("service.store")
        for i in STRUCTURE.imports
    )


def test_the_engine_speaks_no_http():
    """The service's command line (service/cli/client.py) is the only HTTP client."""
    clients = {"httpx", "requests", "urllib.request", "http.client", "aiohttp"}
    found = []
    for path in sorted((ROOT / "engine").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            found += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names if n in clients]
    assert found == []


def rooms_without_tests(root: Path) -> list[str]:
    """The subpackages of engine/ and service/ whose mirror under tests/ holds no test module."""
    missing = []
    for package in ("engine", "service"):
        for init in sorted((root / package).rglob("__init__.py")):
            room = init.parent.relative_to(root)
            if room == Path(package):
                continue
            if not any((root / "tests" / room).glob("test_*.py")):
                missing.append(room.as_posix())
    return missing


def test_the_tests_mirror_the_rooms():
    assert rooms_without_tests(ROOT) == [], "a room of the package without tests/<room>/test_*.py"


def test_the_mirror_check_names_a_room_that_lost_its_tests(tmp_path):
    """On a small tree: a nested room, a room with only a helper module, a room without a folder."""
    for folder in ("engine", "engine/dem", "engine/plots", "service", "service/web/api"):
        (tmp_path / folder).mkdir(parents=True, exist_ok=True)
        (tmp_path / folder / "__init__.py").write_text("")
    (tmp_path / "service/web/__init__.py").write_text("")
    for test in ("engine/dem/test_runner.py", "service/web/test_app.py", "engine/plots/helpers.py"):
        (tmp_path / "tests" / test).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "tests" / test).write_text("")
    assert rooms_without_tests(tmp_path) == ["engine/plots", "service/web/api"]
    (tmp_path / "tests/engine/plots/test_figures.py").write_text("")
    assert rooms_without_tests(tmp_path) == ["service/web/api"]
